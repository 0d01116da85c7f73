"""Compile the numba kernels into their on-disk cache: ``python -m rrsa_hil.sim.warm`` (scripts/setup.sh).

numba compiles a kernel on its first call for each set of argument types and, with ``cache=True``,
writes the machine code beside its source (rrsa_msgs_py.jit); every later process loads it. This
module makes those first calls once, at setup, with the types the engine and the nodes use.
"""

from __future__ import annotations

import sys
import time
from typing import Any

import numpy as np

from rrsa_bench_sim.bench import BenchPlant
from rrsa_bench_sim.interlock import Interlock
from rrsa_bench_sim.rrsa_electric import RrsaMachine
from rrsa_compensator.controller import KollmorgenController
from rrsa_compensator.strategies import strategy_force
from rrsa_hil.config.scenario import load
from rrsa_hil.sim.engine import ParamChange, run, run_vehicle
from rrsa_qcm.quarter_car import QuarterCar


def warm() -> list[str]:
    """Compile (or load from numba's on-disk cache) every kernel with the argument types the engine and
    the nodes call it with: short engine runs of each mode and the nodes' per-step calls. Run by
    ``scripts/setup.sh`` (``python -m rrsa_hil.sim.warm``), so that no run compiles. Returns what ran."""
    done = []
    hil: dict[str, dict[str, Any]] = {
        'inverse': {},
        'model_following+filters+noise': {
            'compensator.kind': 'model_following',
            'bench_plant.encoder_filter_order': 2,
            'bench_plant.load_cell_filter_order': 2,
            'bench_plant.load_cell_noise': 1.0,
            'bench_plant.position_noise': 1e-5,
        },
        'adaptive': {'compensator.kind': 'adaptive', 'compensator.ats_window': 0.005, 'compensator.ats_update': 0.001},
        'delay': {'compensator.delay_steps': 2},
    }
    for name, ov in hil.items():
        run(load('iso_b_70', {'duration': 0.01, **ov}), progress=lambda k, n: None)
        done.append(f'hil {name}')
    run(load('iso_b_70', {'duration': 0.01, 'compensator.kind': 'scheduled'}), [ParamChange(10, 'bench_plant.damping', 500.0)])
    done.append('hil scheduled with a change')
    veh = load('vehicle_iso_b_70', {'duration': 0.01})
    run(veh)
    run_vehicle(load('vehicle_iso_b_70', {'duration': 0.01, 'power_monitor.model': 'loss_map'}), c=np.array([1.0, 2.0]))
    done.append('vehicle single and batch')
    # The nodes' per-step calls, on the cores' own methods.
    hc = load('iso_b_70', {'compensator.kind': 'adaptive'})
    qc = QuarterCar(hc.quarter_car)
    bench = BenchPlant(hc.bench.replace(load_cell_filter_order=2))
    ctrl = KollmorgenController(hc.controller)
    inter = Interlock(hc.bench, 1.0 / hc.fs)
    machine = RrsaMachine(veh.rrsa)
    b = bench.output()
    c = ctrl.step(float(qc.theta_ref), b.theta_out)
    inter.check(0, c.current, c.current_request, 0.0, b.theta_out, b.load_cell)
    bench.advance(c.current)
    q = qc.step(0.0, 0.0, 1.0)
    machine.delivered_force(1.0, 0.1, 0.0)
    strategy_force((0.0, -1.0, -1.0), 0.0, float(q.vs), 0.1)
    batch = QuarterCar(hc.quarter_car)
    batch.reset([np.zeros(2)] * 5)
    batch.step(np.zeros(2), np.zeros(2), np.zeros(2))
    done.append('node steps')
    return done


if __name__ == '__main__':
    t0 = time.perf_counter()
    what = warm()
    sys.stderr.write(f'[setup] numba kernels ready ({", ".join(what)}) in {time.perf_counter() - t0:.1f} s\n')
