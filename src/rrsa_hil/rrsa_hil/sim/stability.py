"""Stability of the bench and of the HIL loop from the composed discrete loop.

Poles are reported as continuous equivalents ``s = ln(z) / dt`` (1/s), so that a real part
is a growth rate; poles at z = 0 (pure one-sample delays of the discrete PID) are left out.

Margins (:func:`loop_margins`, :func:`margins`): the discrete loop is broken at the Kollmorgen
current where it enters the bench (after the transport-delay line, see
:meth:`rrsa_hil.sim.linear.LinearLoop.open_loop`); u is injected there, y is the current the
controller sends back, and the negative-feedback loop gain is ``L(z) = -y/u``, evaluated on the
unit circle ``z = exp(j w dt)`` from 1e-3 Hz to the Nyquist frequency. In the HIL loop L contains
both paths back to the current: bench -> theta_out -> PID and bench -> load cell -> quarter car ->
theta_ref -> compensator and PID.

- gain crossovers: ``|L| = 1``; phase margin ``PM = 180 deg + arg L`` there (wrapped to
  (-180, 180]); the reported phase margin is the one smallest in magnitude (the crossover
  nearest to -1 in phase; a stable loop with several crossovers may have a negative one).
- delay margin: the smallest ``PM / w_gc`` over all gain crossovers (PM in rad, taken in
  [0, 2 pi) when the closed loop is stable), in s, ms and loop steps: an extra delay at the break
  point below it keeps the loop stable. An unstable closed loop has delay margin 0.
- gain margin: at the phase crossovers (``arg L = -180 deg``), the smallest factor ``1/|L| > 1``
  the loop gain can grow by (``None``: no such crossover) and the largest factor ``1/|L| < 1`` it
  can shrink by (``lower_gain_margin``; None: none).

``compensator.delay_steps`` = k puts k steps into each direction: in the bench loop
(theta_ref exogenous) the only path is through both delay lines, so the loop tolerates k up to
``delay_margin_steps / 2``; in the HIL loop the quarter-car path sees one delay line only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rrsa_bench_sim.bench import BenchParams
from rrsa_hil.config.run import RunConfig
from rrsa_hil.sim.linear import LinearLoop, build_loop
from rrsa_qcm.quarter_car import natural_frequencies


@dataclass(frozen=True)
class StabilityResult:
    """Poles (continuous equivalents, 1/s), the largest real part, and the verdict."""

    poles: np.ndarray
    max_real_part: float
    stable: bool

    @property
    def dominant_hz(self) -> float:
        """Frequency of the pole with the largest real part, Hz."""
        p = self.poles[np.argmax(self.poles.real)]
        return abs(p.imag) / (2.0 * math.pi)

    def as_dict(self) -> dict[str, Any]:
        order = np.argsort(-self.poles.real)
        return {
            'poles': [[float(p.real), float(p.imag)] for p in self.poles[order]],
            'max_real_part': self.max_real_part,
            'stable': self.stable,
            'dominant_frequency_hz': self.dominant_hz,
        }


def _result(zpoles: np.ndarray, dt: float) -> StabilityResult:
    zp = zpoles[np.abs(zpoles) > 1e-9]
    s = np.log(zp.astype(complex)) / dt
    mx = float(np.max(s.real)) if len(s) else -math.inf
    return StabilityResult(s, mx, bool(np.all(np.abs(zpoles) < 1.0)))


#: Where :func:`margins` breaks the loop (the ``broken_at`` of the JSON).
BROKEN_AT = 'kollmorgen_current_at_bench_input'
#: Lowest frequency of the margin search, Hz (below it the PID integrator dominates: |L| >> 1).
F_MIN = 1e-3
#: Points of the logarithmic search grid before the crossovers are refined.
N_GRID = 6000


@dataclass(frozen=True)
class GainCrossover:
    """|L| = 1 at ``hz``: phase margin ``pm_deg`` (deg, (-180, 180]) and the delay it tolerates, s."""

    hz: float
    pm_deg: float
    delay_s: float


@dataclass(frozen=True)
class PhaseCrossover:
    """arg L = -180 deg at ``hz`` with loop gain ``gain`` = |L| (margin factor 1/gain)."""

    hz: float
    gain: float


@dataclass(frozen=True)
class MarginResult:
    """Margins of a discrete loop broken at one point (see the module docstring for definitions).

    gain_margin: factor (> 1) by which the loop gain may grow, or None; gain_margin_db its dB;
    lower_gain_margin: factor (< 1) it may shrink to, or None; phase_margin_deg: deg at the
    gain crossover where it is smallest in magnitude (None: no crossover); gain_crossover_hz: that crossover,
    Hz; delay_margin_s: smallest PM / w_gc, s (inf: no crossover; 0: unstable loop);
    dt: loop step, s; closed_loop_stable: the loop closed at the break is stable.
    """

    gain_margin: float | None
    lower_gain_margin: float | None
    phase_crossover_hz: float | None
    phase_margin_deg: float | None
    gain_crossover_hz: float | None
    delay_margin_s: float
    dt: float
    closed_loop_stable: bool
    gain_crossovers: tuple[GainCrossover, ...]
    phase_crossovers: tuple[PhaseCrossover, ...]

    @property
    def gain_margin_db(self) -> float | None:
        return None if self.gain_margin is None else 20.0 * math.log10(self.gain_margin)

    @property
    def delay_margin_ms(self) -> float:
        return 1e3 * self.delay_margin_s

    @property
    def delay_margin_steps(self) -> float:
        """Delay margin in loop steps (extra steps at the break point the loop tolerates, < this)."""
        return self.delay_margin_s / self.dt

    def as_dict(self) -> dict[str, Any]:
        dm = self.delay_margin_s if math.isfinite(self.delay_margin_s) else None
        return {
            'broken_at': BROKEN_AT,
            'closed_loop_stable': self.closed_loop_stable,
            'gain_margin': self.gain_margin,
            'gain_margin_db': self.gain_margin_db,
            'lower_gain_margin': self.lower_gain_margin,
            'phase_crossover_hz': self.phase_crossover_hz,
            'phase_margin_deg': self.phase_margin_deg,
            'gain_crossover_hz': self.gain_crossover_hz,
            'delay_margin_s': dm,
            'delay_margin_ms': None if dm is None else 1e3 * dm,
            'delay_margin_steps': None if dm is None else dm / self.dt,
            'gain_crossovers': [
                {'hz': g.hz, 'phase_margin_deg': g.pm_deg, 'delay_margin_s': g.delay_s} for g in self.gain_crossovers
            ],
            'phase_crossovers': [{'hz': p.hz, 'gain': p.gain} for p in self.phase_crossovers],
        }


def _loop_gain(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: float, dt: float, f_hz: np.ndarray) -> np.ndarray:
    """L(z) = -(C (zI - A)^-1 B + D) on the unit circle at f_hz (SISO)."""
    n = a.shape[0]
    z = np.exp(2j * math.pi * np.atleast_1d(np.asarray(f_hz, dtype=float)) * dt)
    x = np.linalg.solve(z[:, None, None] * np.eye(n)[None] - a[None], np.broadcast_to(b[:, :1], (len(z), n, 1)))[:, :, 0]
    return np.asarray(-(x @ c[0] + d))


def loop_margins(a: Any, b: Any, c: Any, d: float, dt: float, closed_loop_stable: bool | None = None) -> MarginResult:
    """Gain, phase and delay margins of the discrete loop ``x+ = A x + B u, y = C x + D u`` closed
    by ``u = y`` (negative-feedback loop gain ``L = -y/u``); ``dt`` the step, s.

    ``closed_loop_stable``: known verdict, else from the eigenvalues of ``A + B C / (1 - D)``.
    """
    a, b, c = np.atleast_2d(np.asarray(a, dtype=float)), np.asarray(b, dtype=float), np.asarray(c, dtype=float)
    b, c = b.reshape(a.shape[0], -1)[:, :1], c.reshape(-1, a.shape[0])[:1]
    if closed_loop_stable is None:
        closed = a + b @ c / (1.0 - d)
        closed_loop_stable = bool(np.all(np.abs(np.linalg.eigvals(closed)) < 1.0))
    f_nyq = 0.5 / dt
    f = np.geomspace(F_MIN, f_nyq * (1.0 - 1e-9), N_GRID)

    def lg(fr: float) -> complex:
        return complex(_loop_gain(a, b, c, d, dt, np.array([fr]))[0])

    # Not at module level: rrsa simulate imports this module with the CLI's engine commands;
    # lazy: scipy.optimize (with scipy.linalg) takes ~1 s to import, only the crossings need brentq
    from scipy.optimize import brentq

    h = _loop_gain(a, b, c, d, dt, f)
    mag = np.log(np.abs(h))
    gcs: list[GainCrossover] = []
    for i in np.nonzero(np.sign(mag[:-1]) != np.sign(mag[1:]))[0]:
        fc = float(brentq(lambda fr: math.log(abs(lg(fr))), f[i], f[i + 1], xtol=1e-12, rtol=1e-12))
        pm = 180.0 + math.degrees(np.angle(lg(fc)))
        pm = pm - 360.0 if pm > 180.0 else pm
        # A stable loop is destroyed by the delay that turns the crossover onto -1, i.e. by a
        # phase lag of PM mod 360 (a negative PM at a crossover needs a lag of 360 + PM).
        lag = math.radians(pm % 360.0) if closed_loop_stable else math.radians(pm)
        gcs.append(GainCrossover(fc, pm, lag / (2.0 * math.pi * fc)))
    pcs: list[PhaseCrossover] = []
    im = h.imag
    for i in np.nonzero((np.sign(im[:-1]) != np.sign(im[1:])) & (h.real[:-1] + h.real[1:] < 0.0))[0]:
        fp = float(brentq(lambda fr: lg(fr).imag, f[i], f[i + 1], xtol=1e-12, rtol=1e-12))
        lp = lg(fp)
        if lp.real < 0.0:
            pcs.append(PhaseCrossover(fp, abs(lp)))
    # At the Nyquist frequency L is real: a negative value there is a phase crossover that
    # the sign test above cannot see.
    l_nyq = lg(f_nyq)
    if l_nyq.real < 0.0 and abs(l_nyq.imag) <= 1e-9 * abs(l_nyq):
        pcs.append(PhaseCrossover(f_nyq, abs(l_nyq)))
    up = [1.0 / p.gain for p in pcs if p.gain < 1.0]
    down = [1.0 / p.gain for p in pcs if p.gain > 1.0]
    gm = min(up) if up else None
    gm_hz = next((p.hz for p in pcs if gm is not None and 1.0 / p.gain == gm), None)
    worst = min(gcs, key=lambda g: abs(g.pm_deg)) if gcs else None
    dm = 0.0 if not closed_loop_stable else min((g.delay_s for g in gcs), default=math.inf)
    return MarginResult(
        gm,
        max(down) if down else None,
        gm_hz,
        None if worst is None else worst.pm_deg,
        None if worst is None else worst.hz,
        dm,
        dt,
        closed_loop_stable,
        tuple(gcs),
        tuple(pcs),
    )


def margins(loop: LinearLoop) -> MarginResult:
    """Margins of ``loop`` broken at the Kollmorgen current where it enters the bench (after the
    transport-delay line); the closed-loop verdict is the loop's poles' (free states left out)."""
    a, b, c = loop.open_loop()
    stable = bool(np.all(np.abs(loop.poles()) < 1.0))
    return loop_margins(a, b, c, 0.0, loop.dt, stable)


def analyse(cfg: RunConfig, design_bench: BenchParams | None = None) -> dict[str, Any]:
    """``{'bench': ..., 'hil': ..., 'vehicle': ..., 'natural_frequencies_hz': [f1, f2], 'margins':
    {'bench': ..., 'hil': ...}, 'delay_steps': k}``; ``design_bench`` as in
    :func:`rrsa_hil.sim.linear.build_loop`; the margins as :meth:`MarginResult.as_dict`."""
    dt = 1.0 / cfg.fs
    nf = natural_frequencies(cfg.quarter_car)
    bench = build_loop(cfg, 'bench', design_bench)
    hil = build_loop(cfg, 'hil', design_bench)
    return {
        'bench': _result(bench.poles(), dt).as_dict(),
        'hil': _result(hil.poles(), dt).as_dict(),
        'vehicle': _result(build_loop(cfg, 'vehicle').poles(), dt).as_dict(),
        'natural_frequencies_hz': [nf.body_hz, nf.wheel_hz],
        'margins': {'bench': margins(bench).as_dict(), 'hil': margins(hil).as_dict()},
        'delay_steps': cfg.controller.delay_steps,
    }
