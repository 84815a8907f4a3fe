# tsc-pipeline developer entry points. Each target creates .venv when it is missing.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
DATA ?= data

export DO_NOT_TRACK ?= 1
export PREFECT_SERVER_ANALYTICS_ENABLED ?= false
export PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS ?= 120

.PHONY: venv demo test test-fast lint bench clean-demo

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --upgrade pip
	$(VENV)/bin/pip install -e '.[dev]'

venv: $(PY)

# Synthetic recordings for three tasks, then a full run on them (under ~3 min on 2 cores).
demo: $(PY)
	$(PY) -m flows.cli demo --data $(DATA)

# The whole suite, slow (Prefect end-to-end) tests included, on one worker per core (pytest-xdist;
# at most 4: each worker starts its own Prefect test server and holds its own fixtures).
# Every test keeps to its own temporary folders, so the order and the split do not matter.
test: $(PY)
	$(PY) -m pytest -q -n auto --maxprocesses=4

# Without the slow end-to-end tests.
test-fast: $(PY)
	$(PY) -m pytest -q -m "not slow"

lint: $(PY)
	$(VENV)/bin/ruff check .

bench: $(PY)
	@set -e; found=0; for b in benchmarks/*.py; do \
	  [ -e "$$b" ] || continue; found=1; echo "== $$b"; $(PY) "$$b"; done; \
	  [ $$found -eq 1 ] || { echo "no benchmarks in benchmarks/"; exit 1; }

clean-demo:
	rm -rf $(DATA)
