# Two commands set everything up on a fresh clone: `make demo` (the main job) and `make test`.
# Each creates .venv on first use.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# Torch is installed first, pinned, so that pip never resolves an unpinned torch on its own.
# On this project's CPU machines pip takes the CPU wheel of this release from local disk;
# elsewhere pip takes the same release from PyPI (CUDA build on Linux). Override freely:
#   make setup TORCH_SPEC="torch==2.5.1 --index-url https://download.pytorch.org/whl/cu121"
TORCH_SPEC ?= torch==2.13.0
# The suite runs on this many pytest-xdist workers (two fill a 2-core machine);
# TEST_WORKERS=0 runs it in one process. loadgroup keeps the tests that share a
# module-scoped fixture on one worker (conftest.py).
TEST_WORKERS ?= 2

.PHONY: setup test test-all coverage lint format docs demo bench clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet $(TORCH_SPEC)
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $@

setup: $(VENV)/.installed

# The fast suite: every module, in process where a subprocess is not the point (pytest's
# default -m 'not slow and not e2e', pyproject.toml).
test: setup
	$(PY) -m pytest -n $(TEST_WORKERS) --dist loadgroup

# Everything: the fast suite, the e2e checks (run.py subprocesses, signals, kill -9 and
# resume, tracking servers, launcher workers, submitit jobs, preset sweeps) and the slow
# learning checks. What CI runs.
test-all: setup
	$(PY) -m pytest -n $(TEST_WORKERS) --dist loadgroup -m ""

# The fast suite under coverage.py, then which modules it leaves unexercised (needs pytest-cov).
coverage: setup
	$(PY) -m pytest -n $(TEST_WORKERS) --dist loadgroup -q --cov=lwh --cov=analysis --cov=experiments \
		--cov=hydra_plugins --cov-report=
	$(PY) tests/module_coverage.py

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

# The user's guide (mkdocs.yml): into site/; strict, so a broken link or API reference fails.
docs: setup
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict

format: setup
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

# LwH + SenAvo-Pri for 3e6 steps (3.0 min on an AMD EPYC family 25 core, 10.8 min on a family
# 23 one); says its budget and expected duration, shows the ETA as it trains, prints the final
# success, the run directory and the MLflow UI command.
demo: setup
	$(PY) -m lwh.demo

bench: setup
	$(PY) benchmarks/env_throughput.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache site
