# Builds its own virtual environment; `make run` does the main job, `make test` runs the tests.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

$(BIN)/sts-reach: pyproject.toml setup.py
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip 'setuptools>=77'
	$(BIN)/python -m pip install --quiet --no-build-isolation -e '.[test]'  # editable: no kernels to build (setup.py)
	$(BIN)/sts-reach compile > /dev/null  # numba's cache, so that no process of the first run compiles
	touch $@

.PHONY: install run test
install: $(BIN)/sts-reach

run: install  # exit statuses 4, 6 and 7 are the analysis' answers (sts-reach --help), not failures
	$(BIN)/sts-reach run || [ $$? -ge 4 ]

test: install  # -n 2: both cores; --dist loadgroup: the tests of a file's module fixtures on one worker (built once),
	# every other test to whichever worker is free, heaviest first (tests/conftest.py; --no-loadscope-reorder keeps that order)
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup --no-loadscope-reorder
