#!/usr/bin/env bash
# The main job: run the full node graph on a scenario (default iso_b_70: ISO-B 70 km/h, HIL,
# inverse compensation), record a bag, print the metrics JSON as the last line of stdout.
#   scripts/run_graph.sh [SCENARIO|FILE.yaml] [--set node.param=VALUE ...] [--duration S] [--seed N] [--out DIR] [--live [PORT]]
#                        [--compose [loop|all]] [--executor waitset|events] [--rate FACTOR] [--params FILE]
# --compose: the loop nodes in one process (all: the recorder too); --rate 1.0: paced to real time (README "Running the graph").
# --live: also serve the run on a Foxglove WebSocket (ws://localhost:PORT, default 8765; README "Watch a run live").
# Across hosts (README "A graph across hosts"): --nodes NAME[,NAME...] runs only those nodes here, --peers ADDR[,ADDR...]
# discovers those hosts too (ROS_STATIC_PEERS), --discovery subnet the whole LAN, --domain N the ROS domain (the same on each host).
# --bench udp://HOST:PORT: the real bench in the loop (bench_io, a managed node, in bench_plant's place); --bench emulator starts
# rrsa bench-emulator here at --rate (1.0 = 4 kHz), --lockstep-check its deterministic mode (docs/bench-in-the-loop.md).
# Relative paths (a scenario file, --out) are taken from the directory it is called from.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if [ ! -x "$ROOT/.venv/bin/python" ] || [ ! -f "$ROOT/install/setup.bash" ]; then bash "$ROOT/scripts/setup.sh" >&2; fi
if command -v ros2 >/dev/null 2>&1 && [ -z "${RRSA_NO_ROS2CLI:-}" ]; then
  # A real Jazzy install: `ros2 run` finds the packages through the workspace's ament index.
  set +u
  # shellcheck disable=SC1091
  source "$ROOT/install/setup.bash"
  set -u
fi
# -P: the calling directory is not put on sys.path (a stray module there must not shadow ours).
exec "$ROOT/.venv/bin/python" -P -m rrsa_hil.graph.cli "$@"
