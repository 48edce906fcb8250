# SpikePingpong: every target creates .venv on first use and installs the package into it.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
export MUJOCO_GL ?= egl

.PHONY: demo test bench lint clean

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "error: $(PYTHON) not found; install Python 3.11 or run 'make PYTHON=/path/to/python3.11'"; exit 1; }
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)  ## the main job: a simulated session on bundled defaults
	$(VENV)/bin/spikepingpong demo

test: $(STAMP)  ## the whole test suite (slow end-to-end checks included)
	$(PY) -m pytest

bench: $(STAMP)  ## every benchmark, each printing ours beside the reference figure
	$(VENV)/bin/spikepingpong bench all

lint: $(STAMP)  ## ruff on everything, mypy on the pure layers
	$(VENV)/bin/ruff check src tests
	$(VENV)/bin/mypy

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
