# Two commands for a fresh machine: `make reproduce` and `make test`.
SHELL := /bin/bash
PY    := .venv/bin/python
STAMP := .venv/.installed
# The installer: uv (from PyPI) resolves the same versions as pip (checked: the same
# `pip freeze`): a fresh set-up 41-48 s against pip's 64-68 s; pip is the fallback.
# --compile-bytecode as pip does: with PYTHONDONTWRITEBYTECODE set, nothing else writes
# the .pyc files and every test process would compile numpy, scipy, pandas... from source.
UV    := .venv/bin/uv
# Same path as sim/mitsuba_env.py:LLVM_LIBRARY (tests/test_house.py checks they agree).
LLVM  := /usr/lib/x86_64-linux-gnu/libLLVM.so.19.1
export DRJIT_LIBLLVM_PATH ?= $(LLVM)

.PHONY: setup reproduce test test-fast test-costs bench lint clean regen-regression

setup: $(STAMP)

# Dr.Jit's LLVM backend: LLVM 15 and 16 abort the process at the first render; 19 works.
$(STAMP): pyproject.toml
	@if [ ! -e $(LLVM) ] && command -v apt-get >/dev/null; then \
	  echo "installing libllvm19 (Dr.Jit LLVM backend)"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19; \
	fi
	@test -x $(PY) || python3 -m venv .venv
	($(PY) -m pip install -q uv && \
	 $(UV) pip install -q --python $(PY) --compile-bytecode -e ".[dev]") \
	  || $(PY) -m pip install -q -e ".[dev]"
	$(PY) -c "$$COMPILE_KERNELS"
	@touch $(STAMP)

# An install step: numba's kernels compiled once, into its cache (NUMBA_CACHE_DIR, else the
# __pycache__ beside the sources), so that the first `make reproduce` loads them (~0.5 s)
# instead of compiling them (~10 s of CPU before its workers start): ~21 s on 2 cores, the
# largest two in a helper process (experiments.trial_pool.compile_kernels). One of them is
# the parallel triangulation kernel (calib.triangulate, >= PARALLEL_MIN pairs), which each
# test process of a fresh clone's `make test` otherwise compiled (~6 s of CPU,
# benchmarks/SUITE.md); the last call loads it (or compiles it where no helper could run).
export COMPILE_KERNELS := from calib.numba_cache import ensure_numba_cache; \
  ensure_numba_cache(); from experiments.trial_pool import compile_kernels; compile_kernels(); \
  import numpy as np; from calib.model import TABLE1 as C; \
  from calib.triangulate import PARALLEL_MIN as N, triangulate; \
  triangulate(*C, np.full(N, C[0].u0_px), np.full(N, C[1].u0_px), on_invalid="nan")

reproduce: setup
	.venv/bin/linescan reproduce --reports reports

# Two test processes (pytest-xdist), the longest tests first, the tests sharing a module's
# fixture in one process (tests/scheduling.py): the suite's CPU time is spread over the 2
# cores it is sized for. `make test TEST_WORKERS=0` runs it in this process alone.
TEST_WORKERS ?= 2
PYTEST := $(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadgroup --no-loadscope-reorder

test: setup
	$(PYTEST)

test-fast: setup
	$(PYTEST) -m "not slow"

# Refresh tests/costs.json (the order of the work above) from one run of the whole suite.
test-costs: setup
	rm -rf build/test-costs && mkdir -p build/test-costs
	LINESCAN_TEST_COSTS_OUT=build/test-costs/run $(PYTEST)
	$(PY) -m tests.scheduling build/test-costs/run

bench: setup
	$(PY) benchmarks/run_all.py

lint: setup
	.venv/bin/ruff check .

regen-regression: setup
	$(PY) -m tests.regression.regenerate

clean:
	rm -rf .venv build *.egg-info .pytest_cache
