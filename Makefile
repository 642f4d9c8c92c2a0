# Two entry points for a fresh machine (see README):
#   make run   - create .venv, install everything, run the main job
#   make test  - create .venv, install everything (with test tools), run the test suite
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
ARGS ?=

.PHONY: run test venv bench

$(BIN)/python:
	$(PY) -m venv $(VENV)

venv: $(BIN)/python
	$(BIN)/pip install -q --disable-pip-version-check -r requirements-test.txt
	$(BIN)/pip install -q --disable-pip-version-check --no-deps .

run: venv
	$(BIN)/ipid_run $(ARGS)

test: venv
	$(BIN)/python -m pytest -q -p no:cacheprovider test

bench: venv
	$(BIN)/python bench/bench_table.py
