# Two commands for a fresh machine: `make demo` and `make test`.
PYTHON_VERSION := $(shell cat .python-version)
PY310 ?= $(shell command -v python$(PYTHON_VERSION) 2>/dev/null || ls -d $$HOME/.pyenv/versions/$(PYTHON_VERSION).*/bin/python 2>/dev/null | tail -n 1)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test lint setup

$(PY):
	@test -n "$(PY310)" || { echo "Python $(PYTHON_VERSION) not found: install CPython $(PYTHON_VERSION) (openfhe's wheels need it) or set PY310=/path/to/python3.10"; exit 1; }
	$(PY310) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

$(STAMP): $(PY) pyproject.toml
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/ciphernav demo

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests bench
	$(VENV)/bin/lint-imports

test: $(STAMP) lint
	$(PY) -m pytest -q
