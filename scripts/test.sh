#!/usr/bin/env bash
# The test command: set up everything, then run the whole suite.
#   scripts/test.sh [PYTEST ARGS...]     e.g. scripts/test.sh -m "not ros"  (the quick part)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
export PATH="$(pwd)/.venv/bin:$PATH"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export MPLBACKEND=Agg
echo "[test] ruff check, ruff format --check, import layers, mypy" >&2
.venv/bin/ruff check src test scripts
.venv/bin/ruff format --check src test scripts
.venv/bin/python scripts/check_layers.py
.venv/bin/mypy
.venv/bin/python -m pytest -q "$@"
