#!/usr/bin/env bash
# The test command: set up everything, then run the whole suite.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
export PATH="$(pwd)/.venv/bin:$PATH"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export MPLBACKEND=Agg
.venv/bin/ruff check src test scripts
.venv/bin/mypy
.venv/bin/python -m pytest -q "$@"
