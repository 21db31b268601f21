# Two entry points for a fresh machine: `make bench` and `make test`.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# The CPU build on this machine's wheel cache; elsewhere an ordinary PyPI torch of that version.
TORCH_SPEC ?= torch==2.13.0

.PHONY: setup bench test lint typecheck benchmark clean

$(BIN)/glk-bench: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install "$(TORCH_SPEC)"
	$(BIN)/pip install -e ".[dev]"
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

clean:
	rm -rf $(VENV) results
