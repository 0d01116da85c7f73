"""Performance indicators over whole recorded time series (docs/modelling.md).

Every function takes 1-D arrays sampled at a constant rate ``fs`` (Hz; the loop rate,
4000 Hz, unless given) and returns a float or a small frozen dataclass with named fields.

Indicators:

- comfort: sprung-mass acceleration (m/s^2) weighted by the study's ISO 2631 filter
  :data:`ISO2631_NUM` / :data:`ISO2631_DEN` (``'thesis'``) or by the standard's Wk
  (``'iso2631'``, :mod:`rrsa_bench_sim.iso2631`), its RMS and the ISO 2631 comfort class;
- road holding ``eta_rh = rms(Ft - Fz0) / Fz0`` (dimensionless);
- energy (J, trapezoidal) and mean power (W) of a power record;
- conversion efficiency from the mechanical and electric energies;
- four-quadrant map of damper force against relative speed;
- bench tracking of ``theta_ref`` by ``theta_out`` (RMS, delay J1, normalised RMS J2, peak J3);
- Kollmorgen current RMS and time in saturation.

Power sign convention (shared with :mod:`rrsa_bench_sim.rrsa_electric`):
``P_mech = F_damp * v_rel`` is positive when the damper absorbs power from the suspension
(regenerable), with ``F_damp`` the force *resisting* the relative motion
(``F_damp = c * v_rel`` for a passive damper, i.e. minus the force on the sprung mass) and
``v_rel = zs' - zu'``; ``P_elec`` is positive when power is drawn *from* the battery, so
regeneration gives a negative ``P_elec``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from rrsa_msgs_py.timebase import STEP_HZ

from . import iso2631
from .errors import BenchSimError

#: Default sample rate of the records (the 4 kHz lockstep loop), Hz.
FS = float(STEP_HZ)

#: Numerator of the ISO 2631 weighting H(s), descending powers of s (s in rad/s).
ISO2631_NUM = (80.03, 989.0, 0.02108)
#: Denominator of the ISO 2631 weighting H(s), descending powers of s.
ISO2631_DEN = (1.0, 78.92, 2412.0, 5614.0)

#: Upper limits (m/s^2, weighted RMS, exclusive) of the comfort classes, in order; a value at
#: or above the last limit is 'extremely uncomfortable'.
COMFORT_CLASSES: tuple[tuple[float, str], ...] = (
    (0.315, 'not uncomfortable'),
    (0.63, 'a little uncomfortable'),
    (1.0, 'fairly uncomfortable'),
    (1.6, 'uncomfortable'),
    (2.5, 'very uncomfortable'),
)
#: Class of a weighted RMS at or above the last limit of :data:`COMFORT_CLASSES`.
COMFORT_TOP_CLASS = 'extremely uncomfortable'

FloatArray = npt.NDArray[np.float64]


def _series(x: npt.ArrayLike, name: str, min_len: int = 1) -> FloatArray:
    """``x`` as a finite 1-D float array of at least ``min_len`` samples, else BenchSimError."""
    a = np.asarray(x, dtype=float)
    if a.ndim != 1:
        msg = f'{name} must be a 1-D time series, got shape {a.shape}'
        raise BenchSimError(msg)
    if a.size < min_len:
        msg = f'{name} needs at least {min_len} samples, got {a.size}'
        raise BenchSimError(msg)
    if not np.all(np.isfinite(a)):
        msg = f'{name} contains non-finite samples'
        raise BenchSimError(msg)
    return a


def _fs(fs: float) -> float:
    if not (math.isfinite(fs) and fs > 0.0):
        msg = f'sample rate fs must be finite and > 0 Hz, got {fs!r}'
        raise BenchSimError(msg)
    return float(fs)


def _same_length(a: FloatArray, b: FloatArray, na: str, nb: str) -> None:
    if a.size != b.size:
        msg = f'{na} and {nb} must have the same length, got {a.size} and {b.size}'
        raise BenchSimError(msg)


def _rms(x: FloatArray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


# --------------------------------------------------------------------------- comfort


def iso2631_coefficients(fs: float = FS) -> tuple[FloatArray, FloatArray]:
    """(b, a) of the ISO 2631 weighting discretised by the bilinear (Tustin) transform at ``fs``.

    No pre-warping: at 4 kHz the frequency warping below 100 Hz is under 0.1 %.
    """
    # Not at module level: the run configuration imports this module for its weighting names only;
    # lazy: scipy.signal takes 1-2 s to import
    import scipy.signal

    b, a = scipy.signal.bilinear(ISO2631_NUM, ISO2631_DEN, fs=_fs(fs))
    return np.asarray(b, dtype=float), np.asarray(a, dtype=float)


def iso2631_filter(acc: npt.ArrayLike, fs: float = FS) -> FloatArray:
    """ISO 2631 frequency-weighted acceleration, m/s^2, shape (n,).

    ``acc`` (m/s^2, shape (n,)) is filtered from rest (initial filter state zero: the records
    start at the loaded equilibrium) by the bilinear discretisation of
    ``H(s) = (80.03 s^2 + 989 s + 0.02108) / (s^3 + 78.92 s^2 + 2412 s + 5614)``.
    """
    # Not at module level: the run configuration imports this module for its weighting names only;
    # lazy: scipy.signal takes 1-2 s to import
    import scipy.signal

    a_in = _series(acc, 'acceleration')
    b, a = iso2631_coefficients(fs)
    return np.asarray(scipy.signal.lfilter(b, a, a_in), dtype=float)


#: Comfort weightings: the study's third-order filter (``'thesis'``, the default: the study's
#: tables reproduce with it) or ISO 2631-1's Wk (``'iso2631'``, :mod:`rrsa_bench_sim.iso2631`).
WEIGHTINGS = ('thesis', 'iso2631')


def check_weighting(weighting: str) -> str:
    """``weighting`` if it is one of :data:`WEIGHTINGS`, else :class:`BenchSimError` naming them."""
    if weighting not in WEIGHTINGS:
        msg = f'comfort weighting must be one of {", ".join(WEIGHTINGS)}, got {weighting!r}'
        raise BenchSimError(msg)
    return weighting


def comfort_weighted(acc: npt.ArrayLike, fs: float = FS, weighting: str = 'thesis') -> FloatArray:
    """The sprung acceleration ``acc`` (m/s^2, shape (n,)) weighted for comfort, from rest, shape (n,)."""
    if check_weighting(weighting) == 'iso2631':
        return iso2631.wk_filter(_series(acc, 'acceleration'), _fs(fs))
    return iso2631_filter(acc, fs)


def comfort_rms(acc: npt.ArrayLike, fs: float = FS, weighting: str = 'thesis') -> float:
    """RMS of the comfort-weighted acceleration over the whole record, m/s^2."""
    return _rms(comfort_weighted(acc, fs, weighting))


def comfort_response(f_hz: npt.ArrayLike, fs: float = FS, weighting: str = 'thesis') -> npt.NDArray[np.complex128]:
    """Complex frequency response of the *discrete* comfort weighting at ``f_hz`` (Hz), for the
    spectral predictor (the same filter the time-domain metric applies)."""
    # Not at module level: the run configuration imports this module for its weighting names only;
    # lazy: scipy.signal takes 1-2 s to import
    import scipy.signal

    f = np.asarray(f_hz, dtype=float)
    if check_weighting(weighting) == 'iso2631':
        _, h = scipy.signal.sosfreqz(iso2631.wk_sos(_fs(fs)), worN=f, fs=fs)
    else:
        _, h = scipy.signal.freqz(*iso2631_coefficients(fs), worN=f, fs=fs)
    return np.asarray(h, dtype=np.complex128)


def comfort_class(rms: float) -> str:
    """ISO 2631 comfort class of a weighted RMS acceleration ``rms`` (m/s^2).

    The standard's ranges overlap (0.315-0.63 a little, 0.5-1 fairly, 0.8-1.6 uncomfortable,
    1.25-2.5 very, > 2 extremely uncomfortable); here they are split at each range's upper
    limit, each limit belonging to the next class: < 0.315 'not uncomfortable', < 0.63
    'a little uncomfortable', < 1.0 'fairly uncomfortable', < 1.6 'uncomfortable', < 2.5
    'very uncomfortable', >= 2.5 'extremely uncomfortable'.
    """
    value = float(rms)
    if not (math.isfinite(value) and value >= 0.0):
        msg = f'comfort RMS must be finite and >= 0 m/s^2, got {rms!r}'
        raise BenchSimError(msg)
    for limit, name in COMFORT_CLASSES:
        if value < limit:
            return name
    return COMFORT_TOP_CLASS


def iso2631_gain(f_hz: npt.ArrayLike) -> FloatArray:
    """``|H(j 2 pi f)|`` of the continuous ISO 2631 weighting at frequencies ``f_hz`` (Hz).

    Dimensionless, same shape as ``f_hz``; for the spectral (PSD-based) predictor.
    """
    f = np.asarray(f_hz, dtype=float)
    s = 2j * np.pi * f
    return np.asarray(np.abs(np.polyval(ISO2631_NUM, s) / np.polyval(ISO2631_DEN, s)), dtype=float)


# --------------------------------------------------------------------------- road holding


def road_holding(tyre_force: npt.ArrayLike, fz0: float) -> float:
    """Road-holding index ``eta_rh = rms(Ft - Fz0) / Fz0`` (dimensionless).

    ``tyre_force`` is the tyre (road-to-wheel) force Ft (N, shape (n,), >= 0 including the
    static load) and ``fz0`` the static wheel load Fz0 = (ms + mu) g (N, > 0).
    """
    ft = _series(tyre_force, 'tyre force')
    if not (math.isfinite(fz0) and fz0 > 0.0):
        msg = f'static wheel load fz0 must be finite and > 0 N, got {fz0!r}'
        raise BenchSimError(msg)
    return _rms(ft - fz0) / float(fz0)


# --------------------------------------------------------------------------- power


def trapezoid_energy(power: npt.ArrayLike, fs: float = FS) -> float:
    """Energy of a power record (W, shape (n,)) by the trapezoidal rule, J.

    ``sum((p[k] + p[k+1]) / 2) / fs``; 0 for a single sample.
    """
    p = _series(power, 'power')
    rate = _fs(fs)
    if p.size < 2:
        return 0.0
    return float((np.sum(p) - 0.5 * (p[0] + p[-1])) / rate)


def mean_power(power: npt.ArrayLike, fs: float = FS) -> float:
    """Mean power, W: the trapezoidal energy over the duration ``(n - 1) / fs`` of the record."""
    p = _series(power, 'power', min_len=2)
    rate = _fs(fs)
    return trapezoid_energy(p, rate) * rate / (p.size - 1)


def conversion_efficiency(e_mech: float, e_elec: float) -> float | None:
    """Conversion efficiency from the mechanical and electric energies (J), dimensionless.

    ``e_mech`` is the energy absorbed from the suspension (positive = regenerable) and
    ``e_elec`` the energy drawn from the battery (negative when regenerating). Returns
    ``-e_elec / e_mech`` when ``|e_elec| < |e_mech|`` (regeneration: the share of the
    absorbed energy that reaches the battery), else ``-e_mech / e_elec`` (active operation:
    the share of the battery energy that reaches the suspension). A negative value means the
    battery pays for the losses (e.g. absorbed 10 J, battery supplied 5 J: -0.5). ``None``
    when both energies are zero.
    """
    em, ee = float(e_mech), float(e_elec)
    if not (math.isfinite(em) and math.isfinite(ee)):
        msg = f'energies must be finite, got e_mech={e_mech!r}, e_elec={e_elec!r}'
        raise BenchSimError(msg)
    if em == 0.0 and ee == 0.0:
        return None
    eta = -ee / em if abs(ee) < abs(em) else -em / ee
    return eta + 0.0  # normalise -0.0 to 0.0


@dataclass(frozen=True)
class Quadrants:
    """Fractions of the samples (0..1) in each quadrant of the (v_rel, F_damp) plane.

    q1: v_rel > 0, F_damp > 0; q2: v_rel < 0, F_damp > 0; q3: v_rel < 0, F_damp < 0;
    q4: v_rel > 0, F_damp < 0. ``regenerative`` = q1 + q3 (F_damp * v_rel > 0, power absorbed
    from the suspension), ``active`` = q2 + q4 (F_damp * v_rel < 0, power pushed into it),
    ``neutral`` = samples on an axis (F_damp * v_rel == 0); the three sum to 1.
    """

    q1: float
    q2: float
    q3: float
    q4: float
    regenerative: float
    active: float
    neutral: float


def four_quadrant(v_rel: npt.ArrayLike, force: npt.ArrayLike) -> Quadrants:
    """Four-quadrant map of damper force against relative speed.

    ``v_rel = zs' - zu'`` (m/s, shape (n,)) and ``force`` the damper force F_damp (N, shape
    (n,)) in the power convention of this module (``F_damp * v_rel > 0`` = regenerative; for a
    force F on the sprung mass pass ``-F``).
    """
    v = _series(v_rel, 'relative speed')
    f = _series(force, 'force')
    _same_length(v, f, 'relative speed', 'force')
    n = float(v.size)
    fpos, fneg, vpos, vneg = f > 0.0, f < 0.0, v > 0.0, v < 0.0
    q1 = np.count_nonzero(vpos & fpos) / n
    q2 = np.count_nonzero(vneg & fpos) / n
    q3 = np.count_nonzero(vneg & fneg) / n
    q4 = np.count_nonzero(vpos & fneg) / n
    regen, active = q1 + q3, q2 + q4
    return Quadrants(q1, q2, q3, q4, regen, active, max(0.0, 1.0 - regen - active))


# --------------------------------------------------------------------------- bench


@dataclass(frozen=True)
class Tracking:
    """Tracking of a reference by an output.

    rms: rms(out - ref), unit of the inputs; delay_ms (J1): lag of out behind ref, ms, >= 0,
    maximising their normalised cross-correlation; nrms (J2): 100 std(out - ref) / std(ref),
    %; peak (J3): 100 max|out - ref| / max|ref|, %; correlation: the normalised
    cross-correlation at the integer lag nearest to the delay (-1..1). Fields that need a
    varying reference (delay_ms, nrms, correlation; peak when ref is all zero) are NaN when
    it is constant.
    """

    rms: float
    delay_ms: float
    nrms: float
    peak: float
    correlation: float


#: Correlation margin (of the normalised cross-correlation, -1..1) within which two peaks of
#: :func:`tracking_errors` are ties, resolved to the smaller lag.
XCORR_TIE = 1e-3


def _normalised_xcorr(out: FloatArray, ref: FloatArray, max_lag: int) -> FloatArray:
    """Normalised cross-correlation of out and ref at lags -1..max_lag+1, shape (max_lag+3,).

    Lag k pairs ``out[n + k]`` with ``ref[n]`` (k > 0: out lags ref); each lag is normalised
    by the energies of the overlapping parts, so shorter overlaps are not penalised. Lags
    whose overlap is empty, or of zero energy, give -inf.
    """
    # lazy: scipy.fft is part of scipy's import cost; only this cross-correlation needs it
    import scipy.fft

    n = out.size
    nfft = scipy.fft.next_fast_len(n + max_lag + 2, real=True)
    spec = scipy.fft.rfft(out, nfft) * np.conj(scipy.fft.rfft(ref, nfft))
    full = scipy.fft.irfft(spec, nfft)
    lags = np.arange(-1, max_lag + 2)
    raw = full[lags % nfft]
    # Energies of the overlapping parts: for k >= 0 out[k:], ref[:n-k]; for k = -1 out[:n-1],
    # ref[1:].
    c_out = np.concatenate(([0.0], np.cumsum(out * out)))
    c_ref = np.concatenate(([0.0], np.cumsum(ref * ref)))
    k = np.clip(lags, 0, n)
    e_out = np.where(lags >= 0, c_out[n] - c_out[k], c_out[n - 1])
    e_ref = np.where(lags >= 0, c_ref[np.clip(n - lags, 0, n)], c_ref[n] - c_ref[1])
    den = np.sqrt(e_out * e_ref)
    valid = (den > 0.0) & (lags < n)
    return np.where(valid, raw / np.where(valid, den, 1.0), -np.inf)


def tracking_nrms(ref: np.ndarray, out: np.ndarray) -> float:
    """J2: 100 std(out - ref) / std(ref), % (shapes (n,)); nan for a constant reference."""
    std_ref = float(np.std(ref))
    if std_ref == 0.0:
        return math.nan
    return 100.0 * float(np.std(out - ref)) / std_ref


def tracking_errors(
    ref: npt.ArrayLike,
    out: npt.ArrayLike,
    fs: float = FS,
    max_lag_s: float = 0.1,
) -> Tracking:
    """Tracking indicators of ``out`` following ``ref`` (same unit, shape (n,), n >= 3).

    The delay J1 is the lag (0..``max_lag_s``, s) maximising the normalised cross-correlation
    of the mean-removed signals, refined below one sample by a parabola through the peak and
    its two neighbours. Peaks within :data:`XCORR_TIE` of the highest count as ties and the
    earliest wins, so a periodic signal gets its smallest consistent delay (not the same
    delay plus a period). Cost: one FFT correlation, O(n log n) (a few ms for
    120 000 samples).
    """
    r = _series(ref, 'reference', min_len=3)
    o = _series(out, 'output', min_len=3)
    _same_length(r, o, 'reference', 'output')
    rate = _fs(fs)
    if not (math.isfinite(max_lag_s) and max_lag_s >= 0.0):
        msg = f'max_lag_s must be finite and >= 0 s, got {max_lag_s!r}'
        raise BenchSimError(msg)
    err = o - r
    rms = _rms(err)
    max_ref = float(np.max(np.abs(r)))
    peak = 100.0 * float(np.max(np.abs(err))) / max_ref if max_ref > 0.0 else math.nan
    nrms = tracking_nrms(r, o)
    if math.isnan(nrms):  # a constant reference
        return Tracking(rms, math.nan, math.nan, peak, math.nan)

    max_lag = min(round(max_lag_s * rate), r.size - 2)
    rho = _normalised_xcorr(o - np.mean(o), r - np.mean(r), max_lag)
    # rho[j] is lag j - 1; search lags 0..max_lag (j = 1..max_lag + 1).
    inner = rho[1 : max_lag + 2]
    best = float(np.max(inner))
    if not math.isfinite(best):
        return Tracking(rms, math.nan, nrms, peak, math.nan)
    # Earliest local maximum within XCORR_TIE of the best: a periodic signal correlates
    # (almost) equally one period later; its delay is the smallest consistent lag.
    # (Without such a peak, e.g. the correlation still rising at max_lag: the highest value.)
    local = (inner >= rho[: max_lag + 1]) & (inner >= rho[2 : max_lag + 3])
    cand = local & (inner >= best - XCORR_TIE)
    j = 1 + int(np.argmax(cand) if np.any(cand) else np.argmax(inner))
    best = float(rho[j])
    lag = float(j - 1)
    y0, y1, y2 = rho[j - 1], rho[j], rho[j + 1]
    curv = y0 - 2.0 * y1 + y2
    if math.isfinite(y0) and math.isfinite(y2) and curv < 0.0:
        lag += float(np.clip(0.5 * (y0 - y2) / curv, -0.5, 0.5))
    lag = min(max(lag, 0.0), float(max_lag))
    return Tracking(rms, 1000.0 * lag / rate, nrms, peak, best)


@dataclass(frozen=True)
class CurrentStats:
    """Current indicators: rms (A), peak ``max|i|`` (A), saturation_fraction (0..1) of the samples
    with ``|i|`` at the limit (within a relative 1e-9)."""

    rms: float
    peak: float
    saturation_fraction: float


def current_stats(current: npt.ArrayLike, limit: float) -> CurrentStats:
    """RMS, peak and time in saturation of a current record (A, shape (n,)); ``limit`` in A."""
    i = _series(current, 'current')
    if not (math.isfinite(limit) and limit > 0.0):
        msg = f'current limit must be finite and > 0 A, got {limit!r}'
        raise BenchSimError(msg)
    mag = np.abs(i)
    sat = np.count_nonzero(mag >= limit * (1.0 - 1e-9)) / float(i.size)
    return CurrentStats(_rms(i), float(np.max(mag)), sat)
