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

# PyFlyt goes in after its runtime (the pyflyt extra) without its own dependencies: its metadata
# pins numpy<2 and would downgrade ours, but it runs on numpy 2 (see pyproject.toml).
PYFLYT := pyflyt==0.29.0

$(STAMP): $(PY) pyproject.toml
	$(PY) -m pip install --quiet -e ".[dev,pyflyt,fleet]"
	$(PY) -m pip install --quiet --no-deps $(PYFLYT)
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/ciphernav demo

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests bench
	$(VENV)/bin/lint-imports
	$(VENV)/bin/mypy

test: $(STAMP) lint
	$(PY) -m pytest -q

# Peers (not part of `make test`): Orion in its own CPython 3.11 environment, measured side by
# side with ours on the same networks and frames; ours / Orion lands in $(BENCH_OUT)/bench.json.
PY311 ?= $(shell command -v python3.11 2>/dev/null || ls -d $$HOME/.pyenv/versions/3.11.*/bin/python 2>/dev/null | tail -n 1)
ORION := bench/peers/orion
BENCH_MODELS ?= src/ciphernav/assets
PEER_NETWORKS ?= fhe_student
BENCH_OUT ?= runs/bench
ORION_ARGS ?=
BENCH_ARGS ?=
# held-out frames each network is exported with (Orion runs them all, its first --warmup not counted)
PEER_FRAMES ?= 4
BENCH_ROUNDS ?= 2
ROUNDS = $(shell seq 1 $(BENCH_ROUNDS))
comma := ,
empty :=
space := $(empty) $(empty)

.PHONY: bench-peers
bench-peers: $(STAMP)
	@test -n "$(PY311)" || { echo "Python 3.11 not found (orion-fhe ships cp311 wheels only): set PY311=/path/to/python3.11"; exit 1; }
	test -x $(ORION)/.venv/bin/python || $(PY311) -m venv $(ORION)/.venv
	$(ORION)/.venv/bin/pip install --quiet -r $(ORION)/requirements.txt
	mkdir -p $(BENCH_OUT)/peers
	for n in $(PEER_NETWORKS); do $(PY) bench/peers/export_weights.py --models-dir $(BENCH_MODELS) --name $$n --frames $(PEER_FRAMES) --out $(BENCH_OUT)/peers/$$n.npz || exit 1; done
	for r in $(ROUNDS); do \
	  $(ORION)/.venv/bin/python $(ORION)/run_orion.py --npz $(foreach n,$(PEER_NETWORKS),$(BENCH_OUT)/peers/$(n).npz) --out $(BENCH_OUT)/peers/orion_$$r.json $(ORION_ARGS) && \
	  $(PY) bench/bench.py --models-dir $(BENCH_MODELS) --encrypted $(subst $(space),$(comma),$(PEER_NETWORKS)) --peer $(BENCH_OUT)/peers/orion_$$r.json $(BENCH_ARGS) --out $(BENCH_OUT)/peers/bench_$$r.json || exit 1; \
	done
	$(PY) bench/bench.py $(foreach r,$(ROUNDS),--combine $(BENCH_OUT)/peers/bench_$(r).json) --out $(BENCH_OUT)/bench.json
