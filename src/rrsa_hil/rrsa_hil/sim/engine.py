"""The in-process engine: every block of the installation stepped in one process at 4 kHz.

It wires the same core objects the node graph wires, in the same order. The schedule of
step k (time k/fs), which the graph implements message for message:

HIL mode (road -> quarter car -> compensator/PID -> bench -> load cell -> quarter car)::

    1. road_profile   publishes zr[k], w[k]                      (w held over [k, k+1))
    2. quarter_car    publishes theta_ref[k] from its state x_q[k]  (no feedthrough)
    3. bench_plant    publishes theta_out[k], F_lc[k] from its state x_b[k]  (no feedthrough)
    4. compensator    i[k] = controller(theta_ref[k], theta_out[k])  (PID has feedthrough)
    5. bench_plant    x_b[k+1] = plant(x_b[k], i[k])
    6. quarter_car    F[k] = -F_lc[k] tau_bench / tau_qc;  x_q[k+1] = qc(x_q[k], zr[k], w[k], F[k])
    7. power_monitor  powers of step k from the RRSA force and speed of step k

Vehicle mode (road -> quarter car <-> RRSA controller + RRSA machine)::

    1. road_profile    zr[k], w[k]
    2. quarter_car     publishes its state of step k (deflection, zs', zs' - zu')
    3. rrsa_controller F[k] = machine(strategy(state[k]))
    4. quarter_car     x_q[k+1] = qc(x_q[k], zr[k], w[k], F[k])
    5. power_monitor   powers of step k

A parameter change scheduled for step k acts on the computation of step k (the graph applies
a change received during step k-1 before it computes step k).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rrsa_bench_sim.bench import BenchPlant
from rrsa_bench_sim.interlock import Interlock, Trip
from rrsa_bench_sim.rrsa_electric import RrsaMachine
from rrsa_compensator.controller import KollmorgenController
from rrsa_compensator.strategies import strategy_force, strategy_gains
from rrsa_hil.config.run import RunConfig
from rrsa_hil.sim.metrics import compute_metrics, trip_json
from rrsa_msgs_py import contract as C
from rrsa_qcm.quarter_car import QuarterCar
from rrsa_qcm.road import RoadProfile

COMMON_SIGNALS = (
    'zr',
    'w',
    'zs',
    'vs',
    'zu',
    'vu',
    'acc_s',
    'acc_u',
    'tyre_force',
    'v_rel',
    'force',
    'p_mech',
    'p_elec',
    'p_loss',
    'rrsa_current',
)
HIL_SIGNALS = (
    'theta_ref',
    'omega_ref',
    'theta_out',
    'omega_out',
    'load_cell',
    'rrsa_force',
    'koll_current',
    'koll_request',
    'theta_target',
    'damping',
)
VEHICLE_SIGNALS = ('force_cmd',)
#: The HIL loop's signals through every node (road, quarter car, bench, compensator, power monitor)
#: that the graph's bag must hold equal to the engine's (tests and tools compare these to 1e-9).
LOOP_SIGNALS_HIL = (
    'theta_ref',
    'theta_out',
    'load_cell',
    'koll_current',
    'acc_s',
    'acc_u',
    'tyre_force',
    'rrsa_current',
    'p_mech',
    'zr',
    'zs',
    'zu',
)
#: Beyond these the run has left the physical range (suspension travel, m; current, A).
DIVERGENCE_DEFLECTION = 0.5


@dataclass(frozen=True)
class ParamChange:
    """Set ``node.parameter`` to ``value`` from step ``step`` on."""

    step: int
    name: str
    value: Any


@dataclass
class RunResult:
    """Signals (name -> array of shape (steps,), or (batch, steps) for a batch), metrics, steps run."""

    config: RunConfig
    signals: dict[str, np.ndarray]
    metrics: dict[str, Any] | list[dict[str, Any]]
    steps: int
    diverged: bool
    wall_time: float
    changes: list[ParamChange] = field(default_factory=list)
    #: The bench interlock trip that ended the run early (HIL), or None.
    trip: Trip | None = None

    @property
    def t(self) -> np.ndarray:
        return np.arange(self.steps) / self.config.fs


Progress = Callable[[int, int], None]


def _alloc(names: Sequence[str], n: int, batch: int | None) -> dict[str, np.ndarray]:
    shape = (n,) if batch is None else (batch, n)
    return {k: np.full(shape, np.nan) for k in names}


def _apply_change(cfg: RunConfig, ch: ParamChange, bench: BenchPlant | None, ctrl: KollmorgenController | None) -> RunConfig:
    node, _, name = ch.name.partition('.')
    if node == C.NODE_BENCH_PLANT and bench is not None:
        new = bench.params.replace(**{name: ch.value})
        bench.set_params(new)
        return dataclasses.replace(cfg, bench=new)
    if node == C.NODE_COMPENSATOR and ctrl is not None:
        newc = ctrl.params.replace(**{name: ch.value})
        ctrl.set_params(newc)
        return dataclasses.replace(cfg, controller=newc)
    if node == C.NODE_RRSA_CONTROLLER:
        return dataclasses.replace(cfg, strategy=cfg.strategy.replace(**{name: ch.value}))
    msg = f'parameter {ch.name} cannot change while running'
    raise ValueError(msg)


def run_hil(cfg: RunConfig, changes: Sequence[ParamChange] = (), progress: Progress | None = None) -> RunResult:
    """Run the HIL loop for ``cfg.n_steps`` steps (stops early on divergence, and on an interlock trip
    at the step that tripped: that step is the run's last, as in the graph)."""
    n, dt = cfg.n_steps, 1.0 / cfg.fs
    road = RoadProfile(cfg.road, n, cfg.fs)
    qc = QuarterCar(cfg.quarter_car, dt)
    bench = BenchPlant(cfg.bench, dt)
    ctrl = KollmorgenController(cfg.controller, None, dt)
    # What the graph's compensator takes from /bench/damping: the value of step 0, then each change.
    ctrl.observe_damping(cfg.bench.damping)
    machine = RrsaMachine(cfg.rrsa)
    interlock = Interlock(cfg.bench, dt)
    trip = None
    sig = _alloc(COMMON_SIGNALS + HIL_SIGNALS, n, None)
    pending = sorted(changes, key=lambda c: c.step)
    ratio = cfg.bench.tau_bench / cfg.quarter_car.tau_qc
    tau_qc = cfg.quarter_car.tau_qc
    zr_all, w_all = road.signal.z, road.signal.zdot
    t0 = time.perf_counter()
    diverged = False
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
            diverged = True
            break
        if progress is not None and k % C.STEP_HZ == 0:
            progress(k, n)
    steps = k + 1
    sig = {key: v[:steps] for key, v in sig.items()}
    sig['zr'], sig['w'] = zr_all[:steps].copy(), w_all[:steps].copy()
    # The RRSA on the bench, seen from the suspension: force on the sprung mass and its speed.
    f_eq = -sig['rrsa_force'] * ratio
    v_eq = sig['omega_out'] * tau_qc
    pw = machine.power(f_eq, v_eq)
    sig['p_mech'], sig['p_elec'], sig['p_loss'] = pw.p_mech, pw.p_elec, pw.p_loss
    wall = time.perf_counter() - t0
    metrics = compute_metrics(
        sig,
        'hil',
        cfg.fs,
        cfg.quarter_car.static_load,
        cfg.controller.current_limit,
        diverged,
        cfg.comfort_weighting,
        cfg.n_steps,
        None if trip is None else trip_json(trip.cause, trip.step, trip.time),
    )
    return RunResult(cfg, sig, metrics, steps, diverged, wall, list(changes), trip)


def run_vehicle(
    cfg: RunConfig,
    c: Any = None,
    c_s: Any = None,
    seeds: Any = None,
    changes: Sequence[ParamChange] = (),
    progress: Progress | None = None,
) -> RunResult:
    """Run vehicle mode.

    ``c``, ``c_s`` and ``seeds`` (road seeds), given as arrays, broadcast together into a
    batch of configurations stepped as one array each (shape (batch,)); signals then have
    shape (batch, steps) and ``metrics`` is a list, one per configuration.
    """
    n, dt = cfg.n_steps, 1.0 / cfg.fs
    qc = QuarterCar(cfg.quarter_car, dt)
    machine = RrsaMachine(cfg.rrsa)
    batch = None
    if c is None and c_s is None and seeds is None:
        road = RoadProfile(cfg.road, n, cfg.fs)
        zr_all, w_all = road.signal.z, road.signal.zdot
    else:
        c_arr, cs_arr, seed_arr = np.broadcast_arrays(
            np.asarray(cfg.strategy.c if c is None else c, dtype=float),
            np.asarray(cfg.strategy.c_s if c_s is None else c_s, dtype=float),
            np.asarray(cfg.road.seed if seeds is None else seeds, dtype=int),
        )
        batch = c_arr.size
        c, c_s = c_arr.ravel().copy(), cs_arr.ravel().copy()
        roads: dict[int, RoadProfile] = {}
        for sd in np.unique(seed_arr):
            roads[int(sd)] = RoadProfile(cfg.road.replace(seed=int(sd)), n, cfg.fs)
        zr_b = np.stack([roads[int(sd)].signal.z for sd in seed_arr.ravel()])
        w_b = np.stack([roads[int(sd)].signal.zdot for sd in seed_arr.ravel()])
        # Step-major copies for the loop (one contiguous row per step).
        zr_all, w_all = np.ascontiguousarray(zr_b.T), np.ascontiguousarray(w_b.T)
        qc.reset([np.zeros(batch) for _ in range(5)])
    sig = _alloc(COMMON_SIGNALS + VEHICLE_SIGNALS, n, batch)
    pending = sorted(changes, key=lambda ch: ch.step)
    gains = strategy_gains(cfg.strategy, c, c_s)
    ideal = cfg.rrsa.model == 'ideal'
    t0 = time.perf_counter()
    diverged = False
    a_rel = 0.0
    k = 0
    s_f, s_fc, s_acs, s_acu, s_ft, s_vr = (
        sig['force'],
        sig['force_cmd'],
        sig['acc_s'],
        sig['acc_u'],
        sig['tyre_force'],
        sig['v_rel'],
    )
    s_zs, s_vs, s_zu, s_vu = sig['zs'], sig['vs'], sig['zu'], sig['vu']
    for k in range(n):
        while pending and pending[0].step <= k:
            cfg = _apply_change(cfg, pending.pop(0), None, None)
            gains = strategy_gains(cfg.strategy, c, c_s)
        zr, w = zr_all[k], w_all[k]
        x = qc.x
        v_rel = x[1] - x[3]
        f_cmd = strategy_force(gains, x[0] - x[2], x[1], v_rel)
        # The machine's inertia sees the relative acceleration of the previous step (one
        # sample of lag, 250 us): the force of this step must be known before the step.
        force = f_cmd if ideal else machine.delivered_force(f_cmd, v_rel, a_rel)
        q = qc.step(zr, w, force)
        a_rel = q.acc_s - q.acc_u
        s_fc[..., k] = f_cmd
        s_f[..., k] = force
        s_acs[..., k] = q.acc_s
        s_acu[..., k] = q.acc_u
        s_ft[..., k] = q.tyre_force
        s_vr[..., k] = q.v_rel
        s_zs[..., k] = q.zs
        s_vs[..., k] = q.vs
        s_zu[..., k] = q.zu
        s_vu[..., k] = q.vu
        if not np.all(np.abs(q.deflection) < DIVERGENCE_DEFLECTION):
            diverged = True
            break
        if progress is not None and k % C.STEP_HZ == 0:
            progress(k, n)
    steps = k + 1
    sig = {key: v[..., :steps] for key, v in sig.items()}
    if batch is None:
        sig['zr'], sig['w'] = zr_all[:steps].copy(), w_all[:steps].copy()
    else:
        sig['zr'], sig['w'] = zr_b[:, :steps], w_b[:, :steps]
    pw = machine.power(sig['force'], sig['v_rel'])
    sig['p_mech'], sig['p_elec'], sig['p_loss'] = pw.p_mech, pw.p_elec, pw.p_loss
    sig['rrsa_current'] = machine.current_for_force(sig['force'])
    wall = time.perf_counter() - t0
    fz0 = cfg.quarter_car.static_load
    if batch is None:
        metrics: Any = compute_metrics(sig, 'vehicle', cfg.fs, fz0, None, diverged, cfg.comfort_weighting, n)
    else:
        metrics = [
            compute_metrics(
                {key: v[j] for key, v in sig.items()}, 'vehicle', cfg.fs, fz0, None, diverged, cfg.comfort_weighting, n
            )
            for j in range(batch)
        ]
    return RunResult(cfg, sig, metrics, steps, diverged, wall, list(changes))


def run(cfg: RunConfig, changes: Sequence[ParamChange] = (), progress: Progress | None = None) -> RunResult:
    """Run the configuration in its mode."""
    if cfg.mode == 'hil':
        return run_hil(cfg, changes, progress)
    return run_vehicle(cfg, changes=changes, progress=progress)


def realtime_factor(result: RunResult) -> float:
    """Simulated seconds per wall-clock second."""
    return (result.steps / result.config.fs) / max(result.wall_time, 1e-9) if result.wall_time else math.inf
