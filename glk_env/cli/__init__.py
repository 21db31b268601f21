"""Console scripts (`glk-bench`, `glk-synth`): thin argument parsing over library functions."""
