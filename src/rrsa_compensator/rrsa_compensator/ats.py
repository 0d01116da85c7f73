"""Adaptive time series (ATS) compensation, after Chae, Kazemibidokhti and Ricles (2013).

The bench loop (PID + plant, ``T(s) = theta_out / theta_cmd``) is inverted at low frequency by a
second-order polynomial in s whose coefficients are identified online::

    theta_cmd[k] = a0 theta_ref[k] + a1 D theta_ref[k] + a2 D^2 theta_ref[k]

(D: backward difference / dt; units of a0, a1, a2: 1, s, s^2). The coefficients come from a
least-squares fit over a moving window of the loop's own signals: the command the PID tracked is
regressed on the measured rotation and its differences, ``theta_cmd ~ a0 x + a1 D x + a2 D^2 x``
with ``x = theta_out`` (see :class:`AtsCompensator` for the low-pass in the differences).

Bounded as in the paper: the coefficients stay within ``[ats_min_ratio, ats_max_ratio]`` times
their initial values (fitted to ``T(j w)^-1`` of the design model over ``(0, ats_band]`` Hz), move
by at most ``ats_rate`` (fraction of the initial value per second), and are not updated while the
window holds too little motion (``ats_min_motion``). A ridge term pulls each solution toward the
current coefficients, so an ill-conditioned window moves them little.

Why ATS and not the adaptive model-based compensator (Galmez and Fermandois 2022): ATS needs no
structure of the plant beyond "slow and smooth", three coefficients with a physical reading
(gain, lead time, second-order lag), and its identification is a linear least-squares problem,
solved exactly and deterministically at each update: the graph and the engine reproduce it to the
bit. The gradient law of the model-based scheme adds an adaptation gain to tune per bench and its
convergence depends on the excitation; the window least squares converges in one window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rrsa_msgs_py.jit import njit
from rrsa_msgs_py.lti import DiscreteLti, lti_step1


@dataclass(frozen=True)
class AtsCoefficients:
    """theta_cmd = a0 theta + a1 theta' + a2 theta'' (a0 1, a1 s, a2 s^2)."""

    a0: float
    a1: float
    a2: float

    def as_array(self) -> np.ndarray:
        return np.array([self.a0, self.a1, self.a2])


def fit_inverse(z: np.ndarray, pl: np.ndarray, k: float, band_hz: float, n: int = 200) -> AtsCoefficients:
    """a0 + a1 s + a2 s^2 closest (least squares on the real and imaginary parts) to ``1/T(j w)`` for
    ``T`` = (zeros, poles, gain) over ``n`` frequencies up to ``band_hz``."""
    # Not at module level: the CLI and a starting node import this module without designing a filter;
    # lazy: scipy.signal takes 1-2 s to import
    import scipy.signal as sig

    w = 2.0 * math.pi * np.linspace(band_hz / n, band_hz, n)
    _, h = sig.freqs_zpk(z, pl, k, w)
    inv = 1.0 / np.asarray(h)
    # Re: a0 - a2 w^2; Im: a1 w.
    rows = np.vstack([np.column_stack([np.ones_like(w), np.zeros_like(w), -(w**2)]), np.column_stack([0 * w, w, 0 * w])])
    rhs = np.concatenate([inv.real, inv.imag])
    sol = np.linalg.lstsq(rows, rhs, rcond=None)[0]
    return AtsCoefficients(float(sol[0]), float(sol[1]), float(sol[2]))


def derivative_filter(filter_hz: float, dt: float) -> DiscreteLti:
    """F: the second-order Butterworth low-pass the ATS differences act on (state near unit scale)."""
    # Not at module level: the CLI and a starting node import this module without designing a filter;
    # lazy: scipy.signal takes 1-2 s to import
    import scipy.signal as sig

    b, a = sig.butter(2, filter_hz, fs=1.0 / dt)
    ai, bi, ci, di = sig.tf2ss(b, a)
    return DiscreteLti(ai, bi, ci, di, dt)


def command_lti(c: AtsCoefficients, filter_hz: float, dt: float) -> DiscreteLti:
    """:meth:`AtsCompensator.command` with frozen coefficients as one block theta_ref -> u.

    States [F's two, F x of the step before, of two steps before]; what the linear analyses use.
    """
    f = derivative_filter(filter_hz, dt)
    g1, g2 = c.a1 / dt, c.a2 / dt**2
    cf, df = f.c[0], float(f.d[0, 0])
    a = np.zeros((4, 4))
    a[:2, :2] = f.a
    a[2, :2] = cf
    a[3, 2] = 1.0
    b = np.array([[f.b[0, 0]], [f.b[1, 0]], [df], [0.0]])
    # u = a0 x + (g1 + g2) xf - (g1 + 2 g2) x1 + g2 x2, xf = cf xF + df x
    cc = np.concatenate([(g1 + g2) * cf, [-(g1 + 2.0 * g2), g2]])[None, :]
    d = np.array([[c.a0 + (g1 + g2) * df]])
    return DiscreteLti(a, b, cc, d, dt)


#: Time after a saturated current that is left out of the fit, s.
HOLDOFF_S = 0.02


@dataclass(frozen=True)
class AtsSettings:
    """Window (s), update period (s), regressor low-pass (Hz), bounds (ratios of the initial
    coefficients), rate (ratio per s), least motion in the window (rad, standard deviation), ridge."""

    window: float
    update: float
    filter_hz: float
    min_ratio: float
    max_ratio: float
    rate: float
    min_motion: float
    ridge: float


#: Layout of :attr:`AtsCompensator.fstate`: applied (3), ramp (3), fitted coefficients (3), the filtered
#: command of the two steps before (2), the twice-filtered rotation of the two steps before (2).
F_APPLIED, F_RAMP, F_COEF, F_CMD_PREV, F_Y_PREV = 0, 3, 6, 9, 11
#: Layout of :attr:`AtsCompensator.istate`: ramp steps left, steps observed, steps since a saturated
#: current, rows fitted; then the settings window, update period, holdoff (steps).
I_RAMP_LEFT, I_STEPS, I_SINCE_SAT, I_ROWS, I_WINDOW, I_EVERY, I_HOLDOFF = range(7)


@njit(cache=True)
def ats_command(
    fs: np.ndarray, fa: np.ndarray, fb: np.ndarray, fc: np.ndarray, fd: np.ndarray, fx: np.ndarray, ist: np.ndarray,
    dt: float, theta_ref: float,
) -> float:  # fmt: skip
    """:meth:`AtsCompensator.command` on its state arrays."""
    if ist[0] > 0:
        ist[0] -= 1
        for j in range(3):
            # the last step lands on the fit exactly, not on a sum of increments
            fs[j] = fs[j] + fs[3 + j] if ist[0] else fs[6 + j]
    a0, a1, a2 = fs[0], fs[1], fs[2]
    xf = lti_step1(fa, fb, fc, fd, fx[0], theta_ref)
    x1, x2 = fs[9], fs[10]
    fs[9] = xf
    fs[10] = x1
    return a0 * theta_ref + a1 * (xf - x1) / dt + a2 * (xf - 2.0 * x1 + x2) / (dt * dt)


@njit(cache=True)
def ats_observe(
    fs: np.ndarray, fa: np.ndarray, fb: np.ndarray, fc: np.ndarray, fd: np.ndarray, fx: np.ndarray, ist: np.ndarray,
    reg: np.ndarray, rhs: np.ndarray, dt: float, u: float, theta_out: float, saturated: bool,
) -> bool:  # fmt: skip
    """:meth:`AtsCompensator.observe` on its state arrays, up to the fit: True when a fit is due now."""
    uf = lti_step1(fa, fb, fc, fd, fx[1], u)
    y1 = lti_step1(fa, fb, fc, fd, fx[2], theta_out)
    y2 = lti_step1(fa, fb, fc, fd, fx[3], y1)
    p1, p2 = fs[11], fs[12]
    fs[11] = y2
    fs[12] = p1
    ist[1] += 1
    ist[2] = 0 if saturated else ist[2] + 1
    window = ist[4]
    if ist[1] > 2 and ist[2] >= ist[6]:
        row = ist[3] % window
        reg[row, 0] = y1
        reg[row, 1] = (y2 - p1) / dt
        reg[row, 2] = (y2 - 2.0 * p1 + p2) / (dt * dt)
        rhs[row] = uf
        ist[3] += 1
    return ist[3] >= window and ist[1] % ist[5] == 0


class AtsCompensator:
    """Online ATS: :meth:`command` gives this step's u; :meth:`observe` feeds the fit.

    The derivatives are differences of low-passed signals (``filter_hz``, second-order
    Butterworth F): ``u = a0 x + a1 D F x + a2 D^2 F x``. Unfiltered, the second difference of
    theta_ref at 4 kHz (a2 / dt^2 ~ 40 times the sample-to-sample roughness of the quarter car's
    deflection) drove the Kollmorgen current into saturation. The fit uses the same operators
    on the measured side, all of it once more through F: ``F u = a0 F y + a1 D F F y + a2 D^2 F F y``.
    Steps with the current saturated, and ``holdoff`` s after them, are left out of the window
    (the loop is not linear there).

    A new fit is not applied at once: the coefficients the command uses ramp to it over the next
    update period (:attr:`applied`). Stepped, each update was a step in u, which the model-following
    base's feed-forward (Bessel times the plant's inverse) turns into a current spike: ISO-B 70 km/h,
    10 s, bench at 0 / 5000 Ns/m, J2 1.95 / 2.96 % with the current saturated 2.0 / 1.1 % of the
    steps; ramped 0.44 / 1.19 %, 0.03 / 0 % (the inverse base: 0.81 / 1.57 % either way).

    The per-step work is two compiled kernels (:func:`ats_command`, :func:`ats_observe`) on the state
    arrays :attr:`fstate`, :attr:`istate`, :attr:`filter_states` and the window; the engine's fused
    loop calls the same kernels on the same arrays and hands the fit (:meth:`fit`) back to Python.
    """

    def __init__(self, initial: AtsCoefficients, settings: AtsSettings, dt: float) -> None:
        self.dt = dt
        self.settings = settings
        self.initial = initial
        a0 = initial.as_array()
        self._scale = np.where(a0 != 0.0, a0, 1.0)
        self.ratio = np.ones(3)
        self.updates = 0
        self.window = max(8, round(settings.window / dt))
        self.every = max(1, round(settings.update / dt))
        self.holdoff = round(HOLDOFF_S / dt)
        self.filter = derivative_filter(settings.filter_hz, dt)
        #: States of the four filters F: command, u, theta_out, and theta_out filtered twice.
        self.filter_states = np.zeros((4, self.filter.n_states))
        self.fstate = np.zeros(13)
        self.fstate[F_APPLIED : F_APPLIED + 3] = a0
        self.fstate[F_COEF : F_COEF + 3] = a0
        self.istate = np.array([0, 0, self.holdoff, 0, self.window, self.every, self.holdoff], dtype=np.int64)
        self._reg = np.zeros((self.window, 3))
        self._rhs = np.zeros(self.window)

    @property
    def coefficients(self) -> AtsCoefficients:
        """The coefficients of the last fit (the initial ones before it)."""
        c = self.fstate[F_COEF : F_COEF + 3]
        return AtsCoefficients(float(c[0]), float(c[1]), float(c[2]))

    @property
    def applied(self) -> np.ndarray:
        """The coefficients the command uses this step (a0, a1, a2): ramping to :attr:`coefficients`."""
        return self.fstate[F_APPLIED : F_APPLIED + 3].copy()

    @property
    def kernel_args(self) -> tuple[Any, ...]:
        """(fstate, F's a, b, c, d, filter states, istate, window regressors, window right-hand side)."""
        f = self.filter
        return (self.fstate, f.a, f.b, f.c, f.d, self.filter_states, self.istate, self._reg, self._rhs)

    def reset(self) -> None:
        self.__init__(self.initial, self.settings, self.dt)  # type: ignore[misc]

    def command(self, theta_ref: float) -> float:
        """u of this step from theta_ref (rad)."""
        fs, fa, fb, fc, fd, fx, ist, _, _ = self.kernel_args
        return float(ats_command(fs, fa, fb, fc, fd, fx, ist, float(self.dt), float(theta_ref)))

    def observe(self, u: float, theta_out: float, saturated: bool) -> None:
        """The ATS output of this step, the rotation it measured (rad), and whether the current saturated."""
        args = (*self.kernel_args, float(self.dt), float(u), float(theta_out), bool(saturated))
        if ats_observe(*args):
            self.fit()

    def fit(self) -> None:
        """The window's least-squares fit (numpy), due when :func:`ats_observe` says so."""
        self._update()

    def _update(self) -> None:
        s = self.settings
        if float(np.std(self._reg[:, 0])) < s.min_motion:
            return
        x = self._reg * self._scale  # columns in units of the initial coefficients: ratios near 1
        xtx = x.T @ x
        ridge = s.ridge * np.diag(np.diag(xtx))
        try:
            sol = np.linalg.solve(xtx + ridge, x.T @ self._rhs + ridge @ self.ratio)
        except np.linalg.LinAlgError:
            return
        if not np.all(np.isfinite(sol)):
            return
        step = s.rate * self.every * self.dt
        sol = np.clip(sol, self.ratio - step, self.ratio + step)
        self.ratio = np.clip(sol, s.min_ratio, s.max_ratio)
        a = self.ratio * self._scale
        fs = self.fstate
        fs[F_COEF : F_COEF + 3] = [float(a[0]), float(a[1]), float(a[2])]
        fs[F_RAMP : F_RAMP + 3] = (a - fs[F_APPLIED : F_APPLIED + 3]) / self.every
        self.istate[I_RAMP_LEFT] = self.every
        self.updates += 1

    def state(self) -> dict[str, Any]:
        """Coefficients of the last fit, their ratios to the initial ones, those the command uses now
        (``applied``: ramping to the fit), updates made, rows fitted."""
        c = self.coefficients
        return {
            'a0': c.a0,
            'a1': c.a1,
            'a2': c.a2,
            'applied': [float(v) for v in self.applied],
            'ratio': [float(r) for r in self.ratio],
            'updates': self.updates,
            'rows': int(self.istate[I_ROWS]),
        }
