# Two entry points for a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
RUNS ?= runs
REPORT ?= reports/out/paper-2014

.PHONY: demo test test-fast bench install install-dev clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

install: $(BIN)/python
	$(BIN)/pip install -q -e .

install-dev: $(BIN)/python
	$(BIN)/pip install -q -e '.[dev]'

demo: install
	$(BIN)/bench run procedures/paper-2014.yaml --sim --runs $(RUNS) --name demo-paper-2014 --replace
	$(BIN)/bench report $(RUNS)/demo-paper-2014 -o $(REPORT) --overwrite
	@echo "Report written: $(REPORT)/report.html"

test: install-dev
	$(BIN)/python -m pytest

test-fast: install-dev
	$(BIN)/python -m pytest -m "not slow"

bench: install-dev
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) $(RUNS) reports/out .pytest_cache
