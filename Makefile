# Two commands set everything up on a fresh machine:
#   make run   - venv + install + gateway daemon on the embedded default (simulated arm, virtual CAN, Zenoh on loopback)
#   make test  - venv + install + the whole test suite
PYTHON ?= python3.11
VENV   ?= .venv
RUN_ARGS ?=
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.installed

.PHONY: run test venv bench clean

$(STAMP): pyproject.toml estimator/_kernels.c
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "error: $(PYTHON) not found (Python 3.11 is required)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	@touch $(STAMP)

venv: $(STAMP)

run: $(STAMP)
	$(VENV)/bin/proprio run $(RUN_ARGS)

test: $(STAMP)
	$(PY) tools/run_tests.py

clean:
	rm -rf $(VENV) build *.egg-info estimator/_kernels*.so
