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
if [ "$quick" = 0 ] && ! command -v chromium >/dev/null 2>&1; then
  # The manual's pages are rendered in a headless browser (test/test_docs_site.py): Debian's chromium.
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "[test] installing chromium (headless browser for the docs-site test)" >&2
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; } >/dev/null 2>&1 \
      || echo "[test] could not install chromium: the docs-site render test will fail" >&2
  else
    echo "[test] chromium not found: install it (apt-get install chromium) for the docs-site render test" >&2
  fi
fi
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
elif [ "$#" -gt 0 ] || [ "$workers" = 0 ]; then
  .venv/bin/python -m pytest -q "${parallel[@]}" "$@"
else
  # The whole suite: everything side by side, then the tests that hold the wall clock to a bound
  # (marker serial) one at a time on the idle machine. Both parts must pass.
  rc=0
  .venv/bin/python -m pytest -q "${parallel[@]}" -m "not serial" || rc=$?
  echo "[test] the serial part (tests that measure the wall clock), one at a time" >&2
  .venv/bin/python -m pytest -q -p no:xdist -m serial || rc=$?
  exit "$rc"
fi
