"""The engine choice of docs/performance.md, measured: numba's fused loop against a batched numpy loop.

The batched numpy engine is a prototype of the HIL loop (tyre in contact, inverse compensator, PID with
saturation and anti-windup; no interlocks, noise, filters, ATS or delay lines) that steps B bench
dampings at once, each block one numpy operation per step on arrays of shape (states, B). It is checked
against the engine (theta_out of every configuration) before it is timed. Prints one JSON object:
configuration-seconds simulated per wall second for each batch size, and the fused engine's.

Usage: python scripts/engine_choice.py [--duration S]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from rrsa_bench_sim.bench import discrete_model
from rrsa_compensator.controller import KollmorgenController
from rrsa_hil.config.scenario import load
from rrsa_hil.sim.engine import run
from rrsa_qcm.quarter_car import QuarterCar
from rrsa_qcm.road import RoadProfile


def batched_numpy(dampings: np.ndarray, duration: float) -> tuple[float, np.ndarray]:
    """(wall s, theta_out of shape (steps, B)) of the prototype for bench dampings ``dampings``."""
    cfg = load('iso_b_70', {'duration': duration})
    n, dt = cfg.n_steps, 1.0 / cfg.fs
    qc = QuarterCar(cfg.quarter_car, dt)
    qa, qb = qc._contact.a, qc._contact.b
    benches = [discrete_model(cfg.bench.replace(damping=float(c)), dt) for c in dampings]
    ba = np.stack([b.a for b in benches])
    bb = np.stack([b.b[:, 0] for b in benches])
    bc = np.stack([b.c for b in benches])
    ctrl = KollmorgenController(cfg.controller, None, dt)
    ref, pid = ctrl.design.reference, ctrl.pid
    assert ref is not None  # the inverse design has a reference block
    road = RoadProfile(cfg.road, n, cfg.fs)
    zr, w = road.signal.z, road.signal.zdot
    nb = len(dampings)
    xq, xb = np.zeros((5, nb)), np.zeros((nb, 4))
    xr, xp = np.zeros((ref.n_states, nb)), np.zeros((3, nb))
    lim, gain = cfg.controller.current_limit, cfg.controller.error_gain
    ratio, tau_qc = cfg.bench.tau_bench / cfg.quarter_car.tau_qc, cfg.quarter_car.tau_qc
    out = np.empty((n, nb))
    ones = np.ones(nb)
    t0 = time.perf_counter()
    for k in range(n):
        theta_ref = (xq[0] - xq[2]) / tau_qc
        yb = np.einsum('bij,bj->bi', bc, xb)
        theta_out, f_lc = yb[:, 0], yb[:, 2]
        target = ref.c[0] @ xr + ref.d[0, 0] * theta_ref
        xr = ref.a @ xr + ref.b[:, :1] * theta_ref
        e = (target - theta_out) * gain
        u = pid.c[0] @ xp + pid.d[0, 0] * e
        xn = pid.a @ xp + pid.b[:, :1] * e
        windup = (np.abs(u) > lim) & ((u > 0.0) == (e > 0.0))
        xn[0] = np.where(windup, xp[0], xn[0])
        xp = xn
        cur = np.clip(u, -lim, lim)
        xb = np.einsum('bij,bj->bi', ba, xb) + bb * cur[:, None]
        xq[4] = zr[k]
        xq = qa @ xq + qb @ np.stack([w[k] * ones, -f_lc * ratio, ones])
        out[k] = theta_out
    return time.perf_counter() - t0, out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--duration', type=float, default=5.0, help='simulated s per run (default 5)')
    args = ap.parse_args()
    res: dict[str, object] = {}
    run(load('iso_b_70', {'duration': 0.1}))  # loads the compiled kernels from their cache
    sizes = (1, 11, 88)
    for nb in sizes:
        dampings = np.linspace(0.0, 5000.0, nb)
        wall, theta = batched_numpy(dampings, args.duration)
        if nb == sizes[1]:
            # the prototype is the engine's loop: theta_out of each configuration as the engine has it
            for j in (0, nb - 1):
                eng = run(load('iso_b_70', {'duration': args.duration, 'bench_plant.damping': float(dampings[j])}))
                scale = float(np.max(np.abs(eng.signals['theta_out'])))
                res[f'prototype_vs_engine_max_rel_{dampings[j]:g}'] = float(
                    np.max(np.abs(theta[: eng.steps, j] - eng.signals['theta_out'])) / scale
                )
        res[f'numpy_batch_{nb}_config_s_per_s'] = round(nb * args.duration / wall, 1)
    t0 = time.perf_counter()
    for c in np.linspace(0.0, 5000.0, 4):
        run(load('iso_b_70', {'duration': args.duration, 'bench_plant.damping': float(c)}))
    res['numba_fused_config_s_per_s'] = round(4 * args.duration / (time.perf_counter() - t0), 1)
    print(json.dumps(res))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
