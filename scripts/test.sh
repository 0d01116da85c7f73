#!/usr/bin/env bash
# The test command: set up everything, then run the whole suite (ruff, layers, mypy, pytest).
#   scripts/test.sh [PYTEST ARGS...]          e.g. scripts/test.sh test/qcm -k road
#   scripts/test.sh --quick [PYTEST ARGS...]  under 2 minutes: ruff, layers, the tests that start no
#                                             ROS graph and are not slow, and one graph smoke run (mypy: --mypy)
# pytest runs on RRSA_TEST_WORKERS pytest-xdist workers (default 3 on this 2-core machine: graph tests
# wait on their node processes as much as they compute), a module per worker (test/conftest.py);
# RRSA_TEST_WORKERS=0 runs it in this one process (e.g. with -s or --pdb).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
quick=0
mypy=1
if [ "${1:-}" = "--quick" ]; then
  quick=1
  mypy=0
  shift
  if [ "${1:-}" = "--mypy" ]; then
    mypy=1
    shift
  fi
fi
bash scripts/setup.sh
export PATH="$(pwd)/.venv/bin:$PATH"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export MPLBACKEND=Agg
echo "[test] ruff check, ruff format --check, import layers$([ "$mypy" = 1 ] && echo ', mypy')" >&2
.venv/bin/ruff check src test scripts
.venv/bin/ruff format --check src test scripts
.venv/bin/python scripts/check_layers.py
if [ "$mypy" = 1 ]; then
  .venv/bin/mypy
fi
workers=${RRSA_TEST_WORKERS:-3}
parallel=()
if [ "$workers" != 0 ]; then
  parallel=(-n "$workers" --dist loadgroup --no-loadscope-reorder)
fi
if [ "$quick" = 1 ]; then
  # The unit tests, and one short process-per-node graph run whose bag equals the engine (marker smoke).
  .venv/bin/python -m pytest -q "${parallel[@]}" -m "(not ros and not slow) or smoke" "$@"
else
  .venv/bin/python -m pytest -q "${parallel[@]}" "$@"
fi
