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
from rrsa_compensator.controller import NO_BLOCK, KollmorgenController
from rrsa_compensator.strategies import strategy_gains
from rrsa_hil.config.run import RunConfig
from rrsa_hil.sim import fused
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


#: bench_plant parameters whose change mid-run alters the sensor-noise draws of a step.
NOISE_PARAMS = ('load_cell_noise', 'position_noise')


def _block(blk: Any) -> tuple[bool, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(present, A, B, C, D, state) of a DiscreteLti or None, for the fused loop."""
    if blk is None:
        z = NO_BLOCK
        return (False, z[0], z[1], z[2], z[3], z[4])
    return (True, blk.a, blk.b, blk.c, blk.d, blk.state)


def _noise(bench: BenchPlant, steps: int) -> tuple[np.ndarray, float, float]:
    """The bench's uniform [0, 1) draws for ``steps`` steps (position, then load cell, each when its
    amplitude is above 0: the order BenchPlant.output draws them in) and the two amplitudes."""
    p = bench.params
    m = int(p.position_noise > 0.0) + int(p.load_cell_noise > 0.0)
    draws = bench._rng.random(steps * m).reshape(steps, m) if m else np.zeros((steps, 0))
    return draws, float(p.position_noise), float(p.load_cell_noise)


def run_hil(cfg: RunConfig, changes: Sequence[ParamChange] = (), progress: Progress | None = None) -> RunResult:
    """Run the HIL loop for ``cfg.n_steps`` steps (stops early on divergence, and on an interlock trip
    at the step that tripped: that step is the run's last, as in the graph).

    The steps run in :func:`rrsa_hil.sim.fused.hil_loop` on the state arrays of the core objects
    built here; parameter changes, the ATS fit and progress run in Python between its calls."""
    n, dt = cfg.n_steps, float(1.0 / cfg.fs)
    road = RoadProfile(cfg.road, n, cfg.fs)
    qc = QuarterCar(cfg.quarter_car, dt)
    bench = BenchPlant(cfg.bench, dt)
    ctrl = KollmorgenController(cfg.controller, None, dt)
    # What the graph's compensator takes from /bench/damping: the value of step 0, then each change.
    ctrl.observe_damping(cfg.bench.damping)
    machine = RrsaMachine(cfg.rrsa)
    interlock = Interlock(cfg.bench, dt)
    trip = None
    rows = np.full((len(fused.HIL_ROWS), n), np.nan)
    pending = sorted(changes, key=lambda c: c.step)
    ratio = cfg.bench.tau_bench / cfg.quarter_car.tau_qc
    tau_qc = cfg.quarter_car.tau_qc
    zr_all, w_all = road.signal.z, road.signal.zdot
    t0 = time.perf_counter()
    diverged = False
    k = 0
    last = 0
    while k < n:
        if pending and pending[0].step <= k:
            # The theta_ref history a scheduled redesign replays: the run's so far.
            hist = ctrl._history
            hist.clear()
            hist.extend(float(v) for v in rows[0, max(0, k - (hist.maxlen or 1)) : k])
        while pending and pending[0].step <= k:
            cfg = _apply_change(cfg, pending.pop(0), bench, ctrl)
            interlock.params = bench.params  # the interlock's thresholds are bench_plant parameters
            ctrl.observe_damping(bench.params.damping)
        seg_end = n if not pending else min(n, pending[0].step)
        if progress is not None:
            seg_end = min(seg_end, (k + C.STEP_HZ - 1) // C.STEP_HZ * C.STEP_HZ + 1)
        noise, pos_amp, lc_amp = _noise(bench, seg_end - k)
        seg_start = k
        lti = bench._lti
        enc, lcf = bench._filters['theta_out'], bench._filters['load_cell']
        qa = qc.matrices
        status = fused.DONE
        while k < seg_end:
            last, status, code = fused.hil_loop(
                k, seg_end, seg_start, zr_all, w_all,
                qc.p, qa[0], qa[1], qa[2], qa[3], qc.x, float(tau_qc),
                lti.a, lti.b, lti.c, lti.d, lti.state, float(bench.params.tau_bench),
                noise, pos_amp, lc_amp, *_block(enc), *_block(lcf),
                ctrl.kernel_args(), interlock.thresholds, interlock.sat_steps, dt, float(ratio), float(bench.params.damping),
                DIVERGENCE_DEFLECTION, rows,
            )  # fmt: skip
            if status == fused.FIT and ctrl.ats is not None:
                ctrl.ats.fit()
            if status in (fused.TRIP, fused.DIVERGED):
                break
            if progress is not None and last % C.STEP_HZ == 0:
                progress(last, n)
            k = last + 1
        bench.k = last + 1
        bench._cache = None
        if status == fused.TRIP:
            r = rows[:, last]
            ix = fused.HIL_ROWS.index
            trip = interlock.trip_of(
                code, last, r[ix('koll_current')], r[ix('koll_request')], r[ix('theta_ref')], r[ix('theta_out')],
                r[ix('load_cell')],
            )  # fmt: skip
            break
        if status == fused.DIVERGED:
            diverged = True
            break
    steps = last + 1
    sig = {name: rows[i, :steps].copy() for i, name in enumerate(fused.HIL_ROWS)}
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
    batch of configurations stepped together (shape (batch,)); signals then have
    shape (batch, steps) and ``metrics`` is a list, one per configuration. The steps run in
    :func:`rrsa_hil.sim.fused.vehicle_loop`; changes and progress in Python between its calls.
    """
    n, dt = cfg.n_steps, 1.0 / cfg.fs
    qc = QuarterCar(cfg.quarter_car, dt)
    machine = RrsaMachine(cfg.rrsa)
    batch = None
    if c is None and c_s is None and seeds is None:
        road = RoadProfile(cfg.road, n, cfg.fs)
        zr_b, w_b = road.signal.z[None, :], road.signal.zdot[None, :]
        nb = 1
    else:
        c_arr, cs_arr, seed_arr = np.broadcast_arrays(
            np.asarray(cfg.strategy.c if c is None else c, dtype=float),
            np.asarray(cfg.strategy.c_s if c_s is None else c_s, dtype=float),
            np.asarray(cfg.road.seed if seeds is None else seeds, dtype=int),
        )
        batch = nb = c_arr.size
        c, c_s = c_arr.ravel().copy(), cs_arr.ravel().copy()
        roads: dict[int, RoadProfile] = {}
        for sd in np.unique(seed_arr):
            roads[int(sd)] = RoadProfile(cfg.road.replace(seed=int(sd)), n, cfg.fs)
        zr_b = np.stack([roads[int(sd)].signal.z for sd in seed_arr.ravel()])
        w_b = np.stack([roads[int(sd)].signal.zdot for sd in seed_arr.ravel()])
    # Step-major copies for the loop (one contiguous row per step).
    zr_all, w_all = np.ascontiguousarray(zr_b.T), np.ascontiguousarray(w_b.T)
    x = np.zeros((5, nb))
    rows = np.full((len(fused.VEHICLE_ROWS), nb, n), np.nan)
    pending = sorted(changes, key=lambda ch: ch.step)
    a_rel = np.zeros(nb)
    qa = qc.matrices
    t0 = time.perf_counter()
    diverged = False
    k = 0
    last = 0
    while k < n:
        while pending and pending[0].step <= k:
            cfg = _apply_change(cfg, pending.pop(0), None, None)
        gains = [np.ascontiguousarray(np.broadcast_to(np.asarray(g, float), (nb,))) for g in strategy_gains(cfg.strategy, c, c_s)]
        seg_end = n if not pending else min(n, pending[0].step)
        if progress is not None:
            seg_end = min(seg_end, (k + C.STEP_HZ - 1) // C.STEP_HZ * C.STEP_HZ + 1)
        last, status = fused.vehicle_loop(
            k, seg_end, zr_all, w_all, qc.p, qa[0], qa[1], qa[2], qa[3], x, gains[0], gains[1], gains[2],
            machine.kernel_params, a_rel, DIVERGENCE_DEFLECTION, rows,
        )  # fmt: skip
        if status == fused.DIVERGED:
            diverged = True
            break
        if progress is not None and last % C.STEP_HZ == 0:
            progress(last, n)
        k = last + 1
    qc.reset(list(x[:, 0]) if batch is None else list(x))
    steps = last + 1
    sig = {name: (rows[i, 0] if batch is None else rows[i])[..., :steps].copy() for i, name in enumerate(fused.VEHICLE_ROWS)}
    if batch is None:
        sig['zr'], sig['w'] = zr_b[0, :steps].copy(), w_b[0, :steps].copy()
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
