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

from rrsa_msgs_py.lti import DiscreteLti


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
    """

    def __init__(self, initial: AtsCoefficients, settings: AtsSettings, dt: float) -> None:
        self.dt = dt
        self.settings = settings
        self.initial = initial
        a0 = initial.as_array()
        self._scale = np.where(a0 != 0.0, a0, 1.0)
        self.ratio = np.ones(3)
        self.coefficients = initial
        #: The coefficients the command uses this step (a0, a1, a2): ramping to :attr:`coefficients`.
        self.applied = initial.as_array().copy()
        self._ramp = np.zeros(3)
        self._ramp_left = 0
        self.updates = 0
        self.window = max(8, round(settings.window / dt))
        self.every = max(1, round(settings.update / dt))
        self.holdoff = round(HOLDOFF_S / dt)
        self._f_cmd, self._f_u, self._f_y1, self._f_y2 = (derivative_filter(settings.filter_hz, dt) for _ in range(4))
        self._reg = np.zeros((self.window, 3))
        self._rhs = np.zeros(self.window)
        self._rows = 0
        self._since_sat = self.holdoff
        self._steps = 0
        self._cmd_prev = [0.0, 0.0]
        self._y_prev = [0.0, 0.0]

    def reset(self) -> None:
        self.__init__(self.initial, self.settings, self.dt)  # type: ignore[misc]

    def command(self, theta_ref: float) -> float:
        """u of this step from theta_ref (rad)."""
        if self._ramp_left > 0:
            self._ramp_left -= 1
            # the last step lands on the fit exactly, not on a sum of increments
            self.applied = self.applied + self._ramp if self._ramp_left else self.coefficients.as_array()
        a0, a1, a2 = self.applied
        dt = self.dt
        xf = self._f_cmd.step([theta_ref])[0]
        x1, x2 = self._cmd_prev
        self._cmd_prev = [xf, x1]
        return float(a0 * theta_ref + a1 * (xf - x1) / dt + a2 * (xf - 2.0 * x1 + x2) / (dt * dt))

    def observe(self, u: float, theta_out: float, saturated: bool) -> None:
        """The ATS output of this step, the rotation it measured (rad), and whether the current saturated."""
        uf = self._f_u.step([u])[0]
        y1 = self._f_y1.step([theta_out])[0]
        y2 = self._f_y2.step([y1])[0]
        p1, p2 = self._y_prev
        self._y_prev = [y2, p1]
        self._steps += 1
        self._since_sat = 0 if saturated else self._since_sat + 1
        if self._steps > 2 and self._since_sat >= self.holdoff:
            dt = self.dt
            row = self._rows % self.window
            self._reg[row, 0] = y1
            self._reg[row, 1] = (y2 - p1) / dt
            self._reg[row, 2] = (y2 - 2.0 * p1 + p2) / (dt * dt)
            self._rhs[row] = uf
            self._rows += 1
        if self._rows >= self.window and self._steps % self.every == 0:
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
        self.coefficients = AtsCoefficients(float(a[0]), float(a[1]), float(a[2]))
        self._ramp = (a - self.applied) / self.every
        self._ramp_left = self.every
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
            'rows': self._rows,
        }
