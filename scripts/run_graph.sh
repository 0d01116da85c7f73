#!/usr/bin/env bash
# The main job: run the full node graph on a scenario (default iso_b_70: ISO-B 70 km/h, HIL,
# inverse compensation), record a bag, print the metrics JSON as the last line of stdout.
#   scripts/run_graph.sh [SCENARIO] [--set node.param=VALUE ...] [--duration S] [--seed N] [--out DIR]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
if [ ! -x .venv/bin/python ] || [ ! -f install/setup.bash ]; then bash scripts/setup.sh >&2; fi
exec .venv/bin/python -m rrsa_hil.launch "$@"
