"""The linearised loop: the engine's discrete blocks composed into one state space.

The blocks are the very objects the engine steps (same discrete matrices, same schedule,
see :mod:`rrsa_hil.sim.engine`), with the tyre in contact and no saturation. Used for the
stability analysis (poles) and the spectral predictor (frequency responses to the road).

Total state: quarter car ``[zs, vs, zu, vu, zr]``, then bench, the sensor filters (encoder, load
cell; only with an order > 0), compensator blocks, PID and the transport-delay lines
(``compensator.delay_steps`` = k: k samples of theta_out on the way in, k of the current on the
way out, i.e. z^-k in each direction; none with k = 0), exogenous input: the road velocity w (or
theta_ref for the bench alone).

The loop can be broken at the bench input (the Kollmorgen current as the bench receives it, after
the delay line): :meth:`LinearLoop.open_loop` gives that open loop for the margins of
:mod:`rrsa_hil.sim.stability`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rrsa_bench_sim.bench import OUTPUTS, BenchParams, discrete_model, sensor_filter
from rrsa_compensator.controller import KollmorgenController
from rrsa_compensator.strategies import strategy_gains
from rrsa_hil.config.run import RunConfig
from rrsa_msgs_py.lti import DiscreteLti
from rrsa_qcm.quarter_car import QuarterCar


@dataclass(frozen=True)
class LinearLoop:
    """x[k+1] = A x[k] + B u[k]; outputs[name] = (C row, D) so that y[k] = C x[k] + D u[k]."""

    a: np.ndarray
    b: np.ndarray
    outputs: dict[str, tuple[np.ndarray, float]]
    dt: float
    #: Indices of states that are pure integrators of the input (the road height), excluded
    #: from stability.
    free_states: tuple[int, ...] = ()
    #: The bench input (Kollmorgen current) as (column of A it enters by, row of the state giving
    #: it): ``A = A_open + outer(column, row)``; None without a bench.
    bench_input: tuple[np.ndarray, np.ndarray] | None = None

    def open_loop(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C) of the loop broken at the bench input, exogenous input at zero: u is the current
        injected into the bench, y the current the controller sends back. The negative-feedback loop
        gain is ``L(z) = -C (zI - A)^-1 B``; closing ``u = y`` gives :attr:`a` again."""
        if self.bench_input is None:
            msg = 'this loop has no bench: there is no Kollmorgen current to break it at'
            raise ValueError(msg)
        col, row = self.bench_input
        return self.a - np.outer(col, row), col[:, None].copy(), row[None, :].copy()

    def freqresp(self, f_hz: np.ndarray, names: list[str]) -> dict[str, np.ndarray]:
        """Complex response of each named output to the input at f_hz (discrete, z = e^{j w dt})."""
        n = self.a.shape[0]
        z = np.exp(1j * 2.0 * math.pi * np.asarray(f_hz) * self.dt)
        # (zI - A)^-1 B for every frequency at once.
        mats = z[:, None, None] * np.eye(n)[None] - self.a[None]
        xs = np.linalg.solve(mats, np.broadcast_to(self.b[:, :1], (len(z), n, 1)))[:, :, 0]
        return {nm: xs @ self.outputs[nm][0] + self.outputs[nm][1] for nm in names}

    def poles(self) -> np.ndarray:
        """Discrete poles (z-plane) of the loop, free states removed."""
        keep = [i for i in range(self.a.shape[0]) if i not in self.free_states]
        return np.linalg.eigvals(self.a[np.ix_(keep, keep)])


def _state_rows(total: int, sl: slice, c: np.ndarray) -> np.ndarray:
    """Rows over [state, input] of C x_block."""
    rows = np.zeros((c.shape[0], total + 1))
    rows[:, sl] = c
    return rows


def build_loop(cfg: RunConfig, part: str = 'hil', design_bench: BenchParams | None = None) -> LinearLoop:
    """Compose the loop. ``part``: 'hil' (input w), 'bench' (input theta_ref), 'vehicle' (input w).

    ``design_bench``: the bench model the compensator is designed from (default: the nominal
    bench, as in the engine and the graph); a calibration study passes the calibrated bench.
    """
    dt = 1.0 / cfg.fs
    qcp = cfg.quarter_car
    qc = QuarterCar(qcp, dt)
    qa, qb = qc._contact.a, qc._contact.b
    sizes: list[tuple[str, int]] = []
    if part in ('hil', 'vehicle'):
        sizes.append(('qc', 5))
    ctrl = None
    filters: dict[str, DiscreteLti] = {}
    delay = 0
    if part in ('hil', 'bench'):
        bench = discrete_model(cfg.bench, dt)
        ctrl = KollmorgenController(cfg.controller, design_bench, dt)
        # scheduled: the design for the bench's damping; adaptive: the ATS at its initial coefficients
        # (the loop is linear only with the coefficients frozen).
        ctrl.observe_damping(cfg.bench.damping)
        sizes.append(('bench', 4))
        for nm in ('theta_out', 'load_cell'):
            flt = sensor_filter(cfg.bench, nm, dt)
            if flt is not None:
                filters[nm] = flt
                sizes.append((f'filter_{nm}', flt.n_states))
        ref, ff = ctrl.design.reference, ctrl.design.feedforward
        if ref is not None:
            sizes.append(('ref', ref.n_states))
        if ff is not None:
            sizes.append(('ff', ff.n_states))
        sizes.append(('pid', 3))
        delay = cfg.controller.delay_steps
        if delay:
            sizes.append(('delay_meas', delay))
            sizes.append(('delay_cmd', delay))
    total = sum(n for _, n in sizes)
    sl: dict[str, slice] = {}
    start = 0
    for name, n in sizes:
        sl[name] = slice(start, start + n)
        start += n
    inp = total  # column of the exogenous input

    def zero() -> np.ndarray:
        return np.zeros(total + 1)

    def unit(i: int) -> np.ndarray:
        r = zero()
        r[i] = 1.0
        return r

    a_rows = np.zeros((total, total + 1))
    out: dict[str, np.ndarray] = {}
    bench_col: np.ndarray | None = None
    bench_row = zero()

    def delay_line(name: str, signal: np.ndarray) -> np.ndarray:
        """Rows of a k-sample shift register fed by ``signal``; returns its output (k steps old)."""
        d0 = sl[name].start
        a_rows[d0] = signal
        for j in range(1, delay):
            a_rows[d0 + j] = unit(d0 + j - 1)
        return unit(d0 + delay - 1)

    if 'qc' in sl:
        q0 = sl['qc'].start
        zs, vs, zu, vu, zr = (unit(q0 + i) for i in range(5))
        out['theta_ref'] = (zs - zu) / qcp.tau_qc
        out['v_rel'] = vs - vu
        out['deflection'] = zs - zu
        out['vs'] = vs
        theta_ref = out['theta_ref']
    else:
        theta_ref = unit(inp)
        out['theta_ref'] = theta_ref
    if ctrl is not None:
        bsl = sl['bench']
        brows = _state_rows(total, bsl, bench.c)
        for i, nm in enumerate(OUTPUTS):
            out[nm] = brows[i]
        for nm, flt in filters.items():
            fsl = sl[f'filter_{nm}']
            raw = out[nm]
            a_rows[fsl] = _state_rows(total, fsl, flt.a) + np.outer(flt.b[:, 0], raw)
            out[nm] = _state_rows(total, fsl, flt.c)[0] + flt.d[0, 0] * raw
        measured = delay_line('delay_meas', out['theta_out']) if delay else out['theta_out']
        target = theta_ref
        i_ff = zero()
        if 'ref' in sl:
            r = ctrl.design.reference
            assert r is not None  # noqa: S101 - narrows the type: a design with a ref block has one
            target = _state_rows(total, sl['ref'], r.c)[0] + r.d[0, 0] * theta_ref
            a_rows[sl['ref']] = _state_rows(total, sl['ref'], r.a) + np.outer(r.b[:, 0], theta_ref)
        if 'ff' in sl:
            f = ctrl.design.feedforward
            assert f is not None  # noqa: S101 - narrows the type: a design with an ff block has one
            i_ff = _state_rows(total, sl['ff'], f.c)[0] + f.d[0, 0] * theta_ref
            a_rows[sl['ff']] = _state_rows(total, sl['ff'], f.a) + np.outer(f.b[:, 0], theta_ref)
        e = ctrl.params.error_gain * (target - measured)
        pid = ctrl.pid
        current = _state_rows(total, sl['pid'], pid.c)[0] + pid.d[0, 0] * e + i_ff
        a_rows[sl['pid']] = _state_rows(total, sl['pid'], pid.a) + np.outer(pid.b[:, 0], e)
        if delay:
            current = delay_line('delay_cmd', current)
        a_rows[bsl] = _state_rows(total, bsl, bench.a) + np.outer(bench.b[:, 0], current)
        bench_col = np.zeros(total)
        bench_col[bsl] = bench.b[:, 0]
        bench_row = current
        out['koll_current'] = current
        out['theta_target'] = target
        force = -out['load_cell'] * cfg.bench.tau_bench / qcp.tau_qc
    else:
        kd, kvs, kvr = strategy_gains(cfg.strategy)
        force = kd * out['deflection'] + kvs * out['vs'] + kvr * out['v_rel']
    if 'qc' in sl:
        wrow = unit(inp)
        a_rows[sl['qc']] = _state_rows(total, sl['qc'], qa) + np.outer(qb[:, 0], wrow) + np.outer(qb[:, 1], force)
        out['force'] = force
        spring = qcp.spring_stiffness * (zs - zu) + qcp.passive_damping * (vs - vu)
        out['acc_s'] = (-spring + force) / qcp.sprung_mass
        tyre = qcp.tyre_stiffness * (zr - zu) + qcp.tyre_damping * (wrow - vu)
        out['tyre_dyn'] = tyre
        out['acc_u'] = (spring - force + tyre) / qcp.unsprung_mass
    a = a_rows[:, :total]
    b = a_rows[:, total:]
    outputs = {k: (v[:total], float(v[total])) for k, v in out.items()}
    free = (sl['qc'].start + 4,) if 'qc' in sl else ()
    # The break is taken with the exogenous input at zero (the current's input coefficient is not
    # part of the loop gain).
    brk = None if bench_col is None else (bench_col, bench_row[:total].copy())
    return LinearLoop(a, b, outputs, dt, free, brk)
