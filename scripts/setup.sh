#!/usr/bin/env bash
# Idempotent setup: .venv with pinned dependencies, editable packages (rrsa CLI in .venv/bin),
# a colcon build of the ament_python workspace into install/ (what `ros2 run` starts), and the numba
# kernels' compile cache.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
ROOT=$(pwd)
PY=${RRSA_PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv with $($PY --version)" >&2
  "$PY" -m venv .venv
fi
want=$(cat requirements.txt src/*/setup.py src/*/package.xml src/*/setup.cfg | sha256sum | cut -d' ' -f1)
have=$(cat .venv/.rrsa-setup-stamp 2>/dev/null || true)
if [ "$want" != "$have" ]; then
  echo "[setup] installing pinned dependencies" >&2
  .venv/bin/python -m pip install -q --disable-pip-version-check -r requirements.txt
  for p in rrsa_msgs_py rrsa_qcm rrsa_bench_sim rrsa_compensator rrsa_hil; do
    .venv/bin/python -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e "src/$p"
  done
  rm -rf build install log
fi
if [ ! -f install/setup.bash ] || [ "$want" != "$have" ]; then
  echo "[setup] colcon build" >&2
  # The venv's colcon so that the installed executables run on the venv's Python.
  .venv/bin/colcon --log-base log build --symlink-install --base-paths src \
    --event-handlers console_direct- >/dev/null 2>log-colcon.txt || { cat log-colcon.txt >&2; exit 1; }
  rm -f log-colcon.txt
fi
# Compile the engine's numba kernels into their on-disk cache now (seconds when it is current), so that
# no run, node or timed benchmark compiles (docs/performance.md).
MPLBACKEND=Agg .venv/bin/python -m rrsa_hil.sim.warm
echo "$want" > .venv/.rrsa-setup-stamp
case ":$PATH:" in
  *":$ROOT/.venv/bin:"*) ;;
  *) echo "[setup] the rrsa command is $ROOT/.venv/bin/rrsa: put it on your PATH with  export PATH=\"$ROOT/.venv/bin:\$PATH\"" >&2 ;;
esac

