# Set-up and main jobs. Both targets work on a fresh machine: they create .venv when it
# is missing and install the package with what the target needs.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-test
BASE_STAMP := $(VENV)/.installed
LINT_STAMP := $(VENV)/.installed-lint
BENCH_STAMP := $(VENV)/.installed-bench
RELEASE_STAMP := $(VENV)/.installed-release
DOCS_STAMP := $(VENV)/.installed-docs
DIST_CHECK := build/dist-check
OUT ?=
# The modules mypy keeps free of errors (make lint, .pre-commit-config.yaml): all of them.
TYPED := mwip mwip.errors mwip._validate mwip._files mwip._numba_cache mwip._version mwip._gym \
	mwip.plant mwip.control mwip.sim mwip.analysis mwip.mujoco mwip.identify mwip.codegen \
	mwip.viz mwip.studies mwip.firmware mwip.envs mwip.app mwip.cli
LINTED := src tests benchmarks examples docs/conf.py docs/_ext
MYPY = $(BIN)/mypy -m mwip $(addprefix -p ,$(filter-out mwip,$(TYPED)))

.PHONY: test reproduce drive benchmark bench lint typecheck docs dist clean

# pip prints what it collects and installs (no --quiet): a first install downloads numpy,
# scipy, numba, matplotlib and the test tools and takes a few minutes.
$(BIN)/python:
	@echo "== creating $(VENV) with $(PYTHON)"
	$(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	@echo "== installing mwip[test] into $(VENV) (editable; a first install takes a few minutes)"
	$(BIN)/python -m pip install --progress-bar on -e '.[test]'
	touch $(STAMP)

# An install with the test tools (make test) already holds everything the main jobs need.
$(BASE_STAMP): $(BIN)/python pyproject.toml
	@if [ -f $(STAMP) ] && [ $(STAMP) -nt pyproject.toml ]; then \
		echo "== mwip is installed in $(VENV) (with the test tools)"; \
	else \
		echo "== installing mwip into $(VENV) (editable)"; \
		$(BIN)/python -m pip install --progress-bar on -e . ; \
	fi
	touch $(BASE_STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q

reproduce: $(BASE_STAMP)
	$(BIN)/mwip reproduce $(if $(OUT),--out $(OUT),)

drive: $(BASE_STAMP)
	$(BIN)/mwip drive $(if $(DRIVE_OUT),--out $(DRIVE_OUT),)

# Every balance controller compared (docs/benchmark.md); BENCH_SMALL=1: CI's small version.
benchmark: $(BASE_STAMP)
	$(BIN)/mwip benchmark $(if $(BENCH_SMALL),--small,) $(if $(BENCH_OUT),--out $(BENCH_OUT),)

$(BENCH_STAMP): $(STAMP) pyproject.toml
	@echo "== installing mwip[bench] (python-control, Gymnasium's MuJoCo environments)"
	$(BIN)/python -m pip install --progress-bar on -e '.[test,bench]'
	touch $(BENCH_STAMP)

bench: $(BENCH_STAMP)
	$(BIN)/python benchmarks/bench_sim.py
	$(BIN)/python benchmarks/bench_loop.py
	$(BIN)/python benchmarks/bench_simd.py
	$(BIN)/python benchmarks/bench_envs.py

$(LINT_STAMP): $(STAMP) pyproject.toml
	@echo "== installing the checkers of mwip[lint] (ruff, mypy, codespell) into $(VENV)"
	$(BIN)/python -m pip install --progress-bar on -e '.[test,lint]'
	touch $(LINT_STAMP)

# The checks of .pre-commit-config.yaml, on the whole tree.
lint: $(LINT_STAMP)
	$(BIN)/ruff check $(LINTED)
	$(BIN)/ruff format --check $(LINTED)
	$(BIN)/codespell $(LINTED) docs README.md scenarios pyproject.toml
	$(MYPY)

# mypy alone (the pre-commit hook).
typecheck: $(LINT_STAMP)
	$(MYPY)

$(DOCS_STAMP): $(STAMP) pyproject.toml
	@echo "== installing the manual's tools of mwip[docs] (Sphinx, numpydoc, MyST, furo) into $(VENV)"
	$(BIN)/python -m pip install --progress-bar on -e '.[test,docs]'
	touch $(DOCS_STAMP)

# The manual: docs/_build/html/index.html. Warnings are errors; the examples run.
docs: $(DOCS_STAMP)
	$(BIN)/python -m sphinx -b html -W --keep-going -j 2 docs docs/_build/html

$(RELEASE_STAMP): $(STAMP) pyproject.toml
	@echo "== installing the release tools of mwip[release] (build, twine) into $(VENV)"
	$(BIN)/python -m pip install --progress-bar on -e '.[test,release]'
	touch $(RELEASE_STAMP)

# The release check: build the sdist and the wheel, check their metadata, and install
# each into a fresh environment (not the development one) for a smoke test.
dist: $(RELEASE_STAMP)
	rm -rf dist $(DIST_CHECK)
	$(BIN)/python -m build --outdir dist .
	$(BIN)/twine check --strict dist/*
	@for pkg in dist/*.whl dist/*.tar.gz; do \
		echo "== installing $$pkg into a fresh environment"; \
		rm -rf $(DIST_CHECK) && $(PYTHON) -m venv $(DIST_CHECK) || exit 1; \
		$(DIST_CHECK)/bin/python -m pip install --quiet "$$pkg" || exit 1; \
		(cd $(DIST_CHECK) && bin/mwip --version && bin/python -c "import mwip" && \
		 bin/mwip simulate --case case2 --controller dscndo --duration 1 --csv run.csv && \
		 test -s run.csv) || exit 1; \
	done
	rm -rf $(DIST_CHECK)

clean:
	rm -rf $(VENV) build dist *.egg-info src/*.egg-info .pytest_cache docs/_build docs/reference/api \
		docs/reference/cli.rst docs/reference/schema.rst
