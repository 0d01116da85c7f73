"""The fused loop (rrsa_hil.sim.fused) against the cores' per-step methods, the calls the graph's nodes make.

The reference below is the engine's loop as it was before it was compiled: one Python call per block per
step, on the core objects' public methods (QuarterCar.step, BenchPlant.output/advance,
KollmorgenController.step, Interlock.check). Both now run the same compiled kernels, so the signals are
bit-identical in every mode (the graph's own equality to 1e-9 is test/hil/graph/test_graph.py).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from rrsa_bench_sim.bench import BenchPlant
from rrsa_bench_sim.interlock import Interlock
from rrsa_compensator.controller import KollmorgenController
from rrsa_hil.config.run import RunConfig
from rrsa_hil.config.scenario import load
from rrsa_hil.sim.engine import COMMON_SIGNALS, DIVERGENCE_DEFLECTION, HIL_SIGNALS, ParamChange, _alloc, _apply_change, run
from rrsa_qcm.quarter_car import QuarterCar
from rrsa_qcm.road import RoadProfile


def _per_step(cfg: RunConfig, changes: Sequence[ParamChange] = ()) -> tuple[dict[str, np.ndarray], int]:
    """Run the HIL loop for ``cfg.n_steps`` steps (stops early on divergence, and on an interlock trip
    at the step that tripped: that step is the run's last, as in the graph)."""
    n, dt = cfg.n_steps, 1.0 / cfg.fs
    road = RoadProfile(cfg.road, n, cfg.fs)
    qc = QuarterCar(cfg.quarter_car, dt)
    bench = BenchPlant(cfg.bench, dt)
    ctrl = KollmorgenController(cfg.controller, None, dt)
    # What the graph's compensator takes from /bench/damping: the value of step 0, then each change.
    ctrl.observe_damping(cfg.bench.damping)
    interlock = Interlock(cfg.bench, dt)
    trip = None
    sig = _alloc(COMMON_SIGNALS + HIL_SIGNALS, n, None)
    pending = sorted(changes, key=lambda c: c.step)
    ratio = cfg.bench.tau_bench / cfg.quarter_car.tau_qc
    tau_qc = cfg.quarter_car.tau_qc
    zr_all, w_all = road.signal.z, road.signal.zdot
    k = 0
    # Local names for the hot loop.
    s_theta_ref, s_theta_out, s_lc, s_i = sig['theta_ref'], sig['theta_out'], sig['load_cell'], sig['koll_current']
    s_req, s_tgt, s_omr, s_omo, s_fr = (
        sig['koll_request'],
        sig['theta_target'],
        sig['omega_ref'],
        sig['omega_out'],
        sig['rrsa_force'],
    )
    s_f, s_acs, s_acu, s_ft, s_vr = sig['force'], sig['acc_s'], sig['acc_u'], sig['tyre_force'], sig['v_rel']
    s_zs, s_vs, s_zu, s_vu, s_ir, s_damp = sig['zs'], sig['vs'], sig['zu'], sig['vu'], sig['rrsa_current'], sig['damping']
    for k in range(n):
        while pending and pending[0].step <= k:
            cfg = _apply_change(cfg, pending.pop(0), bench, ctrl)
            interlock.params = bench.params  # the interlock's thresholds are bench_plant parameters
            ctrl.observe_damping(bench.params.damping)
        zr, w = float(zr_all[k]), float(w_all[k])
        theta_ref = qc.theta_ref
        b = bench.output()
        c = ctrl.step(theta_ref, b.theta_out)
        trip = interlock.check(k, c.current, c.current_request, theta_ref, b.theta_out, b.load_cell)
        bench.advance(c.current)
        force = -b.load_cell * ratio
        q = qc.step(zr, w, force)
        s_theta_ref[k] = theta_ref
        s_omr[k] = (q.vs - q.vu) / tau_qc
        s_theta_out[k] = b.theta_out
        s_omo[k] = b.omega_out
        s_lc[k] = b.load_cell
        s_fr[k] = b.rrsa_force
        s_i[k] = c.current
        s_req[k] = c.current_request
        s_tgt[k] = c.target
        s_f[k] = force
        s_acs[k] = q.acc_s
        s_acu[k] = q.acc_u
        s_ft[k] = q.tyre_force
        s_vr[k] = q.v_rel
        s_zs[k] = q.zs
        s_vs[k] = q.vs
        s_zu[k] = q.zu
        s_vu[k] = q.vu
        s_ir[k] = b.rrsa_current
        s_damp[k] = bench.params.damping
        if trip is not None:
            break
        if not abs(q.deflection) < DIVERGENCE_DEFLECTION:
            break  # left the physical range
    steps = k + 1
    return {key: v[:steps] for key, v in sig.items()}, steps


CASES = {
    'inverse': ({'duration': 0.5}, []),
    'model following, sensor filters and noise': (
        {
            'duration': 0.5,
            'compensator.kind': 'model_following',
            'bench_plant.encoder_filter_order': 2,
            'bench_plant.load_cell_filter_order': 2,
            'bench_plant.load_cell_noise': 250.0,
            'bench_plant.position_noise': 0.0015,
        },
        [],
    ),
    'scheduled, two damping changes': (
        {'duration': 0.75, 'compensator.kind': 'scheduled', 'bench_plant.damping': 0.0},
        [ParamChange(1000, 'bench_plant.damping', 2000.0), ParamChange(2000, 'bench_plant.damping', 3000.0)],
    ),
    'adaptive on model following': (
        {
            'duration': 1.5,
            'compensator.kind': 'adaptive',
            'compensator.base_design': 'model_following',
            'bench_plant.damping': 3000.0,
        },
        [],
    ),
    'transport delay': ({'duration': 0.5, 'compensator.delay_steps': 7}, []),
    'uncompensated to its tracking trip': ({'duration': 10.0, 'compensator.kind': 'none', 'bench_plant.damping': 2000.0}, []),
}


@pytest.mark.parametrize('name', list(CASES))
def test_the_fused_loop_equals_the_cores_stepped_one_call_at_a_time_bit_for_bit(name: str) -> None:
    overrides, changes = CASES[name]
    want, steps = _per_step(load('iso_b_70', overrides), changes)
    got = run(load('iso_b_70', overrides), changes)
    assert got.steps == steps
    for key, v in want.items():
        if key in ('p_mech', 'p_elec', 'p_loss', 'zr', 'w'):
            continue  # computed after the loop, from the signals compared here
        np.testing.assert_array_equal(got.signals[key], v, err_msg=key)
