# Fresh machine: `make test` or `make demo` creates .venv, installs (once), then runs.
VENV   ?= .venv
PYTHON ?= python3
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip install --disable-pip-version-check -q -c constraints.txt
# pytest workers: 2 matches the 2-core CI machine; override with `make test PYTEST_WORKERS=0`.
PYTEST_WORKERS ?= 2

.PHONY: install install-test test demo clean

$(PY):
	$(PYTHON) -m venv $(VENV)

# Stamps make a second run install nothing; they are redone when the dependency files change.
$(VENV)/.installed: pyproject.toml constraints.txt | $(PY)
	$(PIP) -e .
	@touch $@

$(VENV)/.installed-test: pyproject.toml constraints.txt $(VENV)/.installed
	$(PIP) -e ".[test]"
	@touch $@

install: $(VENV)/.installed
install-test: $(VENV)/.installed-test

test: $(VENV)/.installed-test
	$(PY) -m pytest -q -n $(PYTEST_WORKERS) --durations=15 tests

demo: $(VENV)/.installed
	$(VENV)/bin/nvsmask3d demo

clean:
	rm -rf $(VENV) build *.egg-info
