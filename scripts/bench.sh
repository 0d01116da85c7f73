#!/usr/bin/env bash
# Speed figures as one JSON object on stdout (targets in README; no pass/fail).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh >&2
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
exec .venv/bin/python scripts/bench.py "$@"
