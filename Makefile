# monoavoid: `make demo` and `make test` work from a fresh clone (they create .venv and install what they need).
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl

.PHONY: install test test-all lint demo benchmark tianshou-comparison clean

install: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch first, pinned: an unpinned torch would pull a multi-GB CUDA build.
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[test,lint]'
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q

# The slow tests include the Ray backend's: the optional extra is installed for them (make test stays lean).
test-all: $(STAMP) $(VENV)/.ray-installed
	$(PY) -m pytest -q -m ''

$(VENV)/.ray-installed: $(STAMP)
	$(PY) -m pip install -q -e '.[ray]'
	touch $@

# The package's own code: ruff (lint) and mypy (types; the package ships py.typed).
lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks
	$(VENV)/bin/mypy src/monoavoid

demo: $(STAMP)
	$(VENV)/bin/monoavoid demo

benchmark: $(STAMP)
	$(VENV)/bin/monoavoid benchmark --json out/benchmark.json

# tianshou beside our own Rainbow (benchmarks/tianshou_comparison.py); its own venv keeps tianshou's
# dependencies (numba, pandas, h5py, ...) out of the package's.
TS_VENV := .venv-tianshou
$(TS_VENV)/.installed: pyproject.toml
	test -x $(TS_VENV)/bin/python || $(PYTHON) -m venv $(TS_VENV)
	$(TS_VENV)/bin/python -m pip install -q --upgrade pip
	$(TS_VENV)/bin/python -m pip install -q torch==2.13.0
	$(TS_VENV)/bin/python -m pip install -q tianshou==2.1.0 -e .
	touch $@

tianshou-comparison: $(TS_VENV)/.installed
	$(TS_VENV)/bin/python benchmarks/tianshou_comparison.py --json out/tianshou_comparison.json

clean:
	rm -rf out .pytest_cache
