# Set-up and main jobs. Both targets work on a fresh machine: they create .venv when it
# is missing and install the package with what the target needs.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-test
BASE_STAMP := $(VENV)/.installed
OUT ?=

.PHONY: test reproduce bench lint clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

$(BASE_STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e .
	touch $(BASE_STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q

reproduce: $(BASE_STAMP)
	$(BIN)/mwip reproduce $(if $(OUT),--out $(OUT),)

bench: $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[bench]'
	$(BIN)/python benchmarks/bench_sim.py
	$(BIN)/python benchmarks/bench_envs.py

lint: $(STAMP)
	$(BIN)/python -m pip install --quiet ruff
	$(BIN)/ruff check src tests benchmarks examples
	$(BIN)/ruff format --check src tests benchmarks examples

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info .pytest_cache
