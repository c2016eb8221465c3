# Two commands set everything up on a fresh machine:
#   make run   - venv + install + gateway daemon on the embedded default (simulated arm, virtual CAN, Zenoh on loopback)
#   make test  - venv + install + the whole test suite (what .ci/run calls)
# and one for developers, before every commit:
#   make check - ruff (lint, format), mypy, import contracts, the fast tests
PYTHON ?= python3.11
VENV   ?= .venv
RUN_ARGS ?=
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.installed
# the compiled kernels: any change to a C source rebuilds them
C_SOURCES = $(wildcard estimator/*.c drivers/*.c)

.PHONY: run test check venv bench clean

$(STAMP): pyproject.toml $(C_SOURCES)
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "error: $(PYTHON) not found (Python 3.11 is required)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,dev]'
	@touch $(STAMP)

venv: $(STAMP)

run: $(STAMP)
	$(VENV)/bin/proprio run $(RUN_ARGS)

test: $(STAMP)
	$(PY) tools/run_tests.py

check: $(STAMP)
	$(PY) tools/check.py

clean:
	rm -rf $(VENV) build *.egg-info
	find estimator drivers -name '*.so' -delete
