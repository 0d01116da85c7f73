#!/usr/bin/env bash
# The main job: run the full node graph on a scenario (default iso_b_70: ISO-B 70 km/h, HIL,
# inverse compensation), record a bag, print the metrics JSON as the last line of stdout.
#   scripts/run_graph.sh [SCENARIO] [--set node.param=VALUE ...] [--duration S] [--seed N] [--out DIR]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
if [ ! -x .venv/bin/python ] || [ ! -f install/setup.bash ]; then bash scripts/setup.sh >&2; fi
if command -v ros2 >/dev/null 2>&1 && [ -z "${RRSA_NO_ROS2CLI:-}" ]; then
  # A real Jazzy install: `ros2 run` finds the packages through the workspace's ament index.
  set +u
  # shellcheck disable=SC1091
  source install/setup.bash
  set -u
fi
exec .venv/bin/python -m rrsa_hil.launch "$@"
