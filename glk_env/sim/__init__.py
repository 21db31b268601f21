"""Simulator adapters: the code that reads a simulator's live objects.

`glk_env.sim.highway_env` (a package, one file per job) is the only place of the project
(glk_env, agents, experiments, benchmarks) that touches highway-env's insides; everything
else calls its small functions (`tests/test_highway_boundary.py` checks the rule,
`docs/scene_source.md` states it).
"""
