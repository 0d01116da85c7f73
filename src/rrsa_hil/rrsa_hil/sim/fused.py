"""The engine's fused loops: a step of every block in one compiled loop (docs/performance.md).

:func:`hil_loop` and :func:`vehicle_loop` run steps ``k0 .. k1-1`` of the schedule of
:mod:`rrsa_hil.sim.engine` by calling the cores' own compiled step kernels -- the quarter car's
:func:`~rrsa_qcm.quarter_car.qc_step`, the bench's LTI kernels, the controller's
:func:`~rrsa_compensator.controller.controller_step` (PID, compensator, ATS, delay lines), the
interlock's :func:`~rrsa_bench_sim.interlock.interlock_step`, the machine's
:func:`~rrsa_bench_sim.rrsa_electric.delivered_force_step` -- on the state arrays of the core objects
the engine built, the objects the graph's nodes step one call at a time. Whatever is not a step runs in
Python between two calls: parameter changes (a scheduled redesign), the ATS fit, progress lines. A
call returns at the end of the step that tripped, diverged or needs the ATS fit.

No physics lives here: only the wiring of the schedule (which output feeds which input).
"""

from __future__ import annotations

import numpy as np

from rrsa_bench_sim.interlock import interlock_step
from rrsa_bench_sim.rrsa_electric import delivered_force_step
from rrsa_compensator.controller import controller_step
from rrsa_compensator.strategies import strategy_force_step
from rrsa_msgs_py.jit import njit
from rrsa_msgs_py.lti import lti_advance, lti_output, lti_step1
from rrsa_qcm.quarter_car import qc_step

#: Rows of the HIL loop's signal array (names of :data:`rrsa_hil.sim.engine.COMMON_SIGNALS` and
#: ``HIL_SIGNALS`` the loop writes).
HIL_ROWS = (
    'theta_ref',
    'omega_ref',
    'theta_out',
    'omega_out',
    'load_cell',
    'rrsa_force',
    'koll_current',
    'koll_request',
    'theta_target',
    'force',
    'acc_s',
    'acc_u',
    'tyre_force',
    'v_rel',
    'zs',
    'vs',
    'zu',
    'vu',
    'rrsa_current',
    'damping',
)
VEHICLE_ROWS = ('force_cmd', 'force', 'acc_s', 'acc_u', 'tyre_force', 'v_rel', 'zs', 'vs', 'zu', 'vu')
#: How a call ended: its last step completed normally, tripped, diverged, or needs the ATS fit.
DONE, TRIP, DIVERGED, FIT = 0, 1, 2, 3


@njit(cache=True)
def hil_loop(
    k0: int, k1: int, n0: int, zr_all: np.ndarray, w_all: np.ndarray,
    qp: np.ndarray, qac: np.ndarray, qbc: np.ndarray, qal: np.ndarray, qbl: np.ndarray, qx: np.ndarray, tau_qc: float,
    ba: np.ndarray, bb: np.ndarray, bc: np.ndarray, bd: np.ndarray, bx: np.ndarray, tau_bench: float,
    noise: np.ndarray, pos_amp: float, lc_amp: float,
    enc_on: bool, ea: np.ndarray, eb: np.ndarray, ec: np.ndarray, ed: np.ndarray, ex: np.ndarray,
    lcf_on: bool, la: np.ndarray, lb: np.ndarray, lc: np.ndarray, ld: np.ndarray, lx: np.ndarray,
    ctrl: tuple,
    th: np.ndarray, sat_steps: np.ndarray, dt: float, ratio: float, damping: float, limit: float,
    sig: np.ndarray,
) -> tuple[int, int, int]:  # fmt: skip
    """Steps k0 .. k1-1 of the HIL loop (schedule of rrsa_hil.sim.engine); signals into ``sig``
    (:data:`HIL_ROWS`, shape (rows, n)). ``noise``: uniform [0, 1) draws of steps n0.. (position, then
    load cell, each when its amplitude is above 0); ``ctrl``: the controller's kernel arguments;
    ``limit``: the deflection beyond which the run has diverged (m). Returns (last step, how it
    ended, trip cause code)."""
    y = np.empty(5)
    u1 = np.zeros(1)
    q = np.empty(7)
    k = k0
    for k in range(k0, k1):
        zr = zr_all[k]
        w = w_all[k]
        theta_ref = (qx[0] - qx[2]) / tau_qc
        lti_output(bc, bd, bx, u1, y)
        theta, f_lc = y[0], y[2]
        col = 0
        if pos_amp > 0.0:
            theta += (-pos_amp + (pos_amp - -pos_amp) * noise[k - n0, col]) / tau_bench
            col += 1
        if lc_amp > 0.0:
            f_lc += -lc_amp + (lc_amp - -lc_amp) * noise[k - n0, col]
        if enc_on:
            theta = lti_step1(ea, eb, ec, ed, ex, theta)
        if lcf_on:
            f_lc = lti_step1(la, lb, lc, ld, lx, f_lc)
        i, req, _, target, _, fit = controller_step(*ctrl, theta_ref, theta)  # type: ignore[call-arg]
        r = interlock_step(th, sat_steps, dt, i, req, theta_ref, theta, f_lc)
        u1[0] = i
        lti_advance(ba, bb, bx, u1)
        u1[0] = 0.0
        force = -f_lc * ratio
        qc_step(qp, qac, qbc, qal, qbl, qx, zr, w, force, q)
        sig[0, k] = theta_ref
        sig[1, k] = (q[1] - q[3]) / tau_qc
        sig[2, k] = theta
        sig[3, k] = y[1]
        sig[4, k] = f_lc
        sig[5, k] = y[3]
        sig[6, k] = i
        sig[7, k] = req
        sig[8, k] = target
        sig[9, k] = force
        sig[10, k] = q[4]
        sig[11, k] = q[5]
        sig[12, k] = q[6]
        sig[13, k] = q[1] - q[3]
        sig[14, k] = q[0]
        sig[15, k] = q[1]
        sig[16, k] = q[2]
        sig[17, k] = q[3]
        sig[18, k] = y[4]
        sig[19, k] = damping
        if r % 8 != 0:
            return k, TRIP, r % 8
        if not abs(q[0] - q[2]) < limit:
            return k, DIVERGED, 0
        if fit:
            return k, FIT, 0
    return k, DONE, 0


@njit(cache=True)
def vehicle_loop(
    k0: int, k1: int, zr_all: np.ndarray, w_all: np.ndarray,
    qp: np.ndarray, qac: np.ndarray, qbc: np.ndarray, qal: np.ndarray, qbl: np.ndarray, x: np.ndarray,
    kd: np.ndarray, kvs: np.ndarray, kvr: np.ndarray, mp: np.ndarray, a_rel: np.ndarray, limit: float,
    sig: np.ndarray,
) -> tuple[int, int]:  # fmt: skip
    """Steps k0 .. k1-1 of vehicle mode for a batch: road ``zr_all``, ``w_all`` (n, batch), states ``x``
    (5, batch), strategy gains (batch,) each, the machine's kernel parameters ``mp``, the relative
    acceleration of the step before ``a_rel`` (batch,); signals into ``sig`` (:data:`VEHICLE_ROWS`,
    batch, n). Stops after the first step at which a configuration diverged. Returns (last step, how
    it ended)."""
    nb = x.shape[1]
    xj = np.empty(5)
    q = np.empty(7)
    k = k0
    for k in range(k0, k1):
        ok = True
        for j in range(nb):
            xj[:] = x[:, j]
            v_rel = xj[1] - xj[3]
            f_cmd = strategy_force_step(kd[j], kvs[j], kvr[j], xj[0] - xj[2], xj[1], v_rel)
            # The machine's inertia sees the relative acceleration of the previous step (one
            # sample of lag, 250 us): the force of this step must be known before the step.
            force = delivered_force_step(mp, f_cmd, v_rel, a_rel[j])
            qc_step(qp, qac, qbc, qal, qbl, xj, zr_all[k, j], w_all[k, j], force, q)
            x[:, j] = xj
            a_rel[j] = q[4] - q[5]
            sig[0, j, k] = f_cmd
            sig[1, j, k] = force
            sig[2, j, k] = q[4]
            sig[3, j, k] = q[5]
            sig[4, j, k] = q[6]
            sig[5, j, k] = q[1] - q[3]
            sig[6, j, k] = q[0]
            sig[7, j, k] = q[1]
            sig[8, j, k] = q[2]
            sig[9, j, k] = q[3]
            if not abs(q[0] - q[2]) < limit:
                ok = False
        if not ok:
            return k, DIVERGED
    return k, DONE
