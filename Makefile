# Two entry points for a fresh machine: `make bench` and `make test`.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# The CPU build on this machine's wheel cache; elsewhere an ordinary PyPI torch of that version.
TORCH_SPEC ?= torch==2.13.0
# The exact versions the suite passed with (pyproject.toml keeps ranges for library users).
CONSTRAINTS ?= requirements/constraints.txt
# `make test-latest`: the newest versions pyproject.toml allows, in a venv of their own.
LATEST_VENV ?= .venv-latest
LATEST_BIN := $(LATEST_VENV)/bin

.PHONY: setup bench test lint typecheck benchmark test-latest lock clean clean-jit

$(BIN)/glk-bench: pyproject.toml $(CONSTRAINTS)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install "$(TORCH_SPEC)"
	$(BIN)/pip install -c $(CONSTRAINTS) -e ".[dev]"
	touch $@

setup: $(BIN)/glk-bench

bench: setup
	$(BIN)/glk-bench --out results/default

test: setup
	$(BIN)/python -m pytest -n 2 tests

lint: setup
	$(BIN)/ruff check glk_env agents experiments benchmarks tests

typecheck: setup
	$(BIN)/mypy glk_env agents

benchmark: setup
	$(BIN)/python benchmarks/run.py --json results/benchmark.json

# Drift check: every dependency at the newest release pyproject.toml allows (torch stays at
# TORCH_SPEC: a newer torch is a multi-GB CUDA download and none of our numbers depend on it).
test-latest:
	rm -rf $(LATEST_VENV)
	$(PYTHON) -m venv $(LATEST_VENV)
	$(LATEST_BIN)/pip install --upgrade pip
	$(LATEST_BIN)/pip install "$(TORCH_SPEC)"
	echo "$(TORCH_SPEC)" > $(LATEST_VENV)/torch-pin.txt
	$(LATEST_BIN)/pip install --upgrade --upgrade-strategy eager -c $(LATEST_VENV)/torch-pin.txt -e ".[dev]"
	$(LATEST_BIN)/pip freeze --exclude-editable | grep -iE '^(numpy|scipy|numba|pandas|gymnasium|highway.env|stable.baselines3|torch)=' || true
	$(LATEST_BIN)/python -m pytest -n 2 tests

# After a green `make test-latest`: write its versions into the lock (review the diff).
lock:
	test -x $(LATEST_BIN)/pip || { echo "run make test-latest first"; exit 1; }
	{ sed -n '/^#/p' $(CONSTRAINTS); $(LATEST_BIN)/pip freeze --exclude-editable | grep -v '^glk-env' | sed -E 's/^(torch==[^+]*)\+.*/\1/'; } > $(CONSTRAINTS).new
	mv $(CONSTRAINTS).new $(CONSTRAINTS)

# numba's cache (cache=True) keys a kernel on its own file only: after editing a kernel that
# others inline (glk_env/geometry/kernels.py), drop every cached compilation.
clean-jit:
	find glk_env -name '*.nbi' -delete -o -name '*.nbc' -delete

clean: clean-jit
	rm -rf $(VENV) $(LATEST_VENV) results
