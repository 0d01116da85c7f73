"""ISO 2631-1 whole-body vibration: the standard's weighting Wk and the measures beside the RMS.

The study's comfort filter (:data:`rrsa_bench_sim.indicators.ISO2631_NUM` / ``ISO2631_DEN``,
third order) approximates the standard's vertical weighting: against ISO 2631-1's table it is
14 % low at 0.5 Hz, 15 % high at 2 Hz and 20 % high at 80 Hz. This module builds the weighting
as the standard defines it (ISO 2631-1:1997 Annex A; parameters as in ISO 8041), the product of

- band limiting: a 2nd-order Butterworth high-pass at f1 = 0.4 Hz and low-pass at
  f2 = 100 Hz (Q = 1/sqrt(2));
- the acceleration-velocity transition ``(1 + s/w3) / (1 + s/(w4 Q4) + s^2/w4^2)``,
  f3 = f4 = 12.5 Hz, Q4 = 0.63;
- the upward step ``(1 + s/(w5 Q5) + s^2/w5^2) / (1 + s/(w6 Q6) + s^2/w6^2) * (w5/w6)^2``,
  f5 = 2.37 Hz, Q5 = 0.91, f6 = 3.35 Hz, Q6 = 0.91.

It agrees with every factor of the standard's one-third-octave table (:data:`WK_TABLE`,
0.1 to 400 Hz, three significant figures) within 0.3 %. The discrete filter is the bilinear
transform of the continuous one at the loop rate, realised as second-order sections (an 8th-order
polynomial with a 0.4 Hz corner at 4 kHz would lose its precision).

The standard also says that the weighted RMS ``a_w`` underestimates shocks. Where the crest
factor (peak / RMS of the weighted signal) exceeds 9, it asks for the maximum transient
vibration value MTVV (largest running RMS over 1 s) and the vibration dose value
``VDV = (integral a_w^4 dt)^(1/4)`` (m/s^1.75) as well, and it takes the RMS as not enough when
``MTVV / a_w > 1.5`` or ``VDV / (a_w T^(1/4)) > 1.75``.

Pure numpy/scipy; arrays are 1-D, sampled at ``fs`` Hz, accelerations in m/s^2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from rrsa_msgs_py.timebase import STEP_HZ

from .errors import BenchSimError

FloatArray = npt.NDArray[np.float64]

#: Default sample rate, Hz (the loop rate).
FS = float(STEP_HZ)

#: Weighting factors of Wk (ISO 2631-1:1997, Table 3): one-third-octave centre frequency Hz -> factor.
WK_TABLE: dict[float, float] = {
    0.1: 0.0312, 0.125: 0.0486, 0.16: 0.0790, 0.2: 0.121, 0.25: 0.182, 0.315: 0.263, 0.4: 0.352,
    0.5: 0.418, 0.63: 0.459, 0.8: 0.477, 1.0: 0.482, 1.25: 0.484, 1.6: 0.494, 2.0: 0.531,
    2.5: 0.631, 3.15: 0.804, 4.0: 0.967, 5.0: 1.039, 6.3: 1.054, 8.0: 1.036, 10.0: 0.988,
    12.5: 0.902, 16.0: 0.768, 20.0: 0.636, 25.0: 0.513, 31.5: 0.405, 40.0: 0.314, 50.0: 0.246,
    63.0: 0.186, 80.0: 0.132, 100.0: 0.0887, 125.0: 0.0540, 160.0: 0.0285, 200.0: 0.0152,
    250.0: 0.0079, 315.0: 0.00398, 400.0: 0.00195,
}  # fmt: skip

#: Crest factor above which the standard asks for MTVV and VDV besides the RMS.
CREST_FACTOR_LIMIT = 9.0
#: ``MTVV / a_w`` above which the RMS alone underestimates the vibration.
MTVV_RATIO_LIMIT = 1.5
#: ``VDV / (a_w T^(1/4))`` above which the RMS alone underestimates the vibration.
VDV_RATIO_LIMIT = 1.75
#: Integration time of the running RMS behind MTVV, s.
MTVV_TAU = 1.0


@dataclass(frozen=True)
class WkParams:
    """Parameters of the Wk weighting (Hz and quality factors; ISO 8041 Table for Wk)."""

    f1: float = 0.4
    q1: float = 1.0 / math.sqrt(2.0)
    f2: float = 100.0
    q2: float = 1.0 / math.sqrt(2.0)
    f3: float = 12.5
    f4: float = 12.5
    q4: float = 0.63
    f5: float = 2.37
    q5: float = 0.91
    f6: float = 3.35
    q6: float = 0.91


WK = WkParams()


def _w(f_hz: float) -> float:
    return 2.0 * math.pi * f_hz


def wk_transfer_function(p: WkParams = WK) -> tuple[FloatArray, FloatArray]:
    """``(num, den)`` of Wk(s), descending powers of s (s in rad/s); 8th order."""
    w1, w2, w3, w4, w5, w6 = (_w(f) for f in (p.f1, p.f2, p.f3, p.f4, p.f5, p.f6))
    sections = (
        ((1.0, 0.0, 0.0), (1.0, w1 / p.q1, w1 * w1)),  # high-pass
        ((0.0, 0.0, w2 * w2), (1.0, w2 / p.q2, w2 * w2)),  # low-pass
        ((0.0, 1.0 / w3, 1.0), (1.0 / w4**2, 1.0 / (w4 * p.q4), 1.0)),  # a-v transition
        (
            tuple((w5 / w6) ** 2 * c for c in (1.0 / w5**2, 1.0 / (w5 * p.q5), 1.0)),
            (1.0 / w6**2, 1.0 / (w6 * p.q6), 1.0),
        ),  # upward step
    )
    num = np.array([1.0])
    den = np.array([1.0])
    for b, a in sections:
        num = np.polymul(num, b)
        den = np.polymul(den, a)
    return np.trim_zeros(num, 'f'), den


def wk_gain(f_hz: npt.ArrayLike, p: WkParams = WK) -> FloatArray:
    """``|Wk(j 2 pi f)|`` of the continuous weighting at ``f_hz`` (Hz, any shape)."""
    num, den = wk_transfer_function(p)
    s = 2j * np.pi * np.asarray(f_hz, dtype=float)
    return np.asarray(np.abs(np.polyval(num, s) / np.polyval(den, s)), dtype=float)


def wk_sos(fs: float = FS, p: WkParams = WK) -> FloatArray:
    """Second-order sections of Wk discretised at ``fs`` Hz by the bilinear transform, shape (4, 6)."""
    # Not at module level: the run configuration imports this module for its weighting names only;
    # lazy: scipy.signal takes 1-2 s to import
    import scipy.signal

    if not math.isfinite(fs) or fs <= 4.0 * p.f2:
        msg = f'fs must be finite and above {4.0 * p.f2:g} Hz for the Wk weighting, got {fs}'
        raise BenchSimError(msg)
    z, pz, k = scipy.signal.tf2zpk(*wk_transfer_function(p))
    zd, pd, kd = scipy.signal.bilinear_zpk(z, pz, k, fs)
    return np.asarray(scipy.signal.zpk2sos(zd, pd, kd), dtype=float)


def wk_filter(acc: npt.ArrayLike, fs: float = FS, p: WkParams = WK) -> FloatArray:
    """``acc`` (m/s^2) weighted by Wk from rest (zero initial state), same shape."""
    # Not at module level: the run configuration imports this module for its weighting names only;
    # lazy: scipy.signal takes 1-2 s to import
    import scipy.signal

    x = np.asarray(acc, dtype=float)
    return np.asarray(scipy.signal.sosfilt(wk_sos(fs, p), x), dtype=float)


def running_rms(aw: npt.ArrayLike, fs: float = FS, tau: float = MTVV_TAU) -> FloatArray:
    """Running RMS with linear integration over the last ``tau`` s (ISO 2631-1 eq. 2), m/s^2.

    Sample ``n`` is the RMS of ``aw[n - N + 1 .. n]`` with ``N = round(tau fs)``; before the first
    full window the integral is over what exists, still divided by ``tau`` (the standard's
    integral from the start of the record).
    """
    x = np.asarray(aw, dtype=float)
    n = max(1, round(tau * fs))
    c = np.concatenate(([0.0], np.cumsum(x * x)))
    window = c[1:] - c[np.maximum(np.arange(1, len(c)) - n, 0)]
    return np.sqrt(np.maximum(window, 0.0) / n)


@dataclass(frozen=True)
class VibrationMeasures:
    """ISO 2631-1 measures of one weighted acceleration record.

    ``a_w`` m/s^2 (RMS), ``peak`` m/s^2, ``crest_factor`` (-), ``mtvv`` m/s^2 (largest 1 s
    running RMS), ``vdv`` m/s^1.75, ``mtvv_ratio = mtvv / a_w``, ``vdv_ratio = vdv / (a_w T^0.25)``
    and ``rms_sufficient``: False when the crest factor exceeds 9 or a ratio exceeds its limit
    (1.5, 1.75), i.e. when the standard asks for MTVV and VDV besides the RMS.
    """

    a_w: float
    peak: float
    crest_factor: float
    mtvv: float
    vdv: float
    mtvv_ratio: float
    vdv_ratio: float
    duration: float

    @property
    def rms_sufficient(self) -> bool:
        return not (
            self.crest_factor > CREST_FACTOR_LIMIT or self.mtvv_ratio > MTVV_RATIO_LIMIT or self.vdv_ratio > VDV_RATIO_LIMIT
        )

    @property
    def reasons(self) -> tuple[str, ...]:
        """Which of the standard's rules say the RMS alone is not enough (empty when it is)."""
        out = []
        if self.crest_factor > CREST_FACTOR_LIMIT:
            out.append(f'crest factor {self.crest_factor:.3g} > {CREST_FACTOR_LIMIT:g}')
        if self.mtvv_ratio > MTVV_RATIO_LIMIT:
            out.append(f'MTVV/a_w {self.mtvv_ratio:.3g} > {MTVV_RATIO_LIMIT:g}')
        if self.vdv_ratio > VDV_RATIO_LIMIT:
            out.append(f'VDV/(a_w T^1/4) {self.vdv_ratio:.3g} > {VDV_RATIO_LIMIT:g}')
        return tuple(out)


def vibration_measures(aw: npt.ArrayLike, fs: float = FS, tau: float = MTVV_TAU) -> VibrationMeasures:
    """The measures of an already weighted acceleration ``aw`` (m/s^2) sampled at ``fs`` Hz."""
    x = np.asarray(aw, dtype=float)
    if x.ndim != 1 or len(x) < 2:
        msg = f'a weighted acceleration record needs at least 2 samples, got shape {x.shape}'
        raise BenchSimError(msg)
    if not np.all(np.isfinite(x)):
        msg = 'the weighted acceleration holds non-finite values'
        raise BenchSimError(msg)
    duration = len(x) / fs
    a_w = float(np.sqrt(np.mean(x * x)))
    peak = float(np.max(np.abs(x)))
    mtvv = float(np.max(running_rms(x, fs, tau)))
    vdv = float(np.sum(x**4) / fs) ** 0.25
    nan = math.nan
    return VibrationMeasures(
        a_w=a_w,
        peak=peak,
        crest_factor=peak / a_w if a_w > 0 else nan,
        mtvv=mtvv,
        vdv=vdv,
        mtvv_ratio=mtvv / a_w if a_w > 0 else nan,
        vdv_ratio=vdv / (a_w * duration**0.25) if a_w > 0 else nan,
        duration=duration,
    )
