"""Indicators over recorded time series: comfort, road holding, power, tracking, current."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal

from rrsa_bench_sim.errors import BenchSimError
from rrsa_bench_sim.indicators import (
    FS,
    comfort_class,
    comfort_rms,
    conversion_efficiency,
    current_stats,
    four_quadrant,
    iso2631_coefficients,
    iso2631_filter,
    iso2631_gain,
    mean_power,
    road_holding,
    tracking_errors,
    trapezoid_energy,
)


def _t(duration: float, fs: float = FS) -> np.ndarray:
    return np.arange(round(duration * fs)) / fs


# --------------------------------------------------------------------------- ISO 2631


@pytest.mark.parametrize('f', [1.0, 5.0, 10.0])
def test_iso2631_discrete_gain_matches_continuous(f: float) -> None:
    b, a = iso2631_coefficients(FS)
    _, h = scipy.signal.freqz(b, a, worN=[f], fs=FS)
    assert abs(h[0]) == pytest.approx(iso2631_gain(f), rel=0.01)


def test_iso2631_gain_known_values() -> None:
    # H(0) = 0.02108 / 5614 (near zero: the weighting removes DC); peak region 4-8 Hz ~ 1.
    assert iso2631_gain(0.0) == pytest.approx(0.02108 / 5614.0)
    g = iso2631_gain(np.array([[1.0, 5.0], [10.0, 50.0]]))
    assert g.shape == (2, 2)
    assert 0.8 < g[0, 1] < 1.2
    assert g[1, 1] < g[1, 0]


@pytest.mark.parametrize('f', [1.0, 5.0, 10.0])
def test_comfort_rms_of_sine(f: float) -> None:
    amp = 0.7
    t = _t(40.0)
    acc = amp * np.sin(2.0 * np.pi * f * t)
    expected = amp / math.sqrt(2.0) * float(iso2631_gain(f))
    assert comfort_rms(acc, FS) == pytest.approx(expected, rel=0.01)


def test_iso2631_filter_shape_and_rest() -> None:
    y = iso2631_filter(np.zeros(100))
    assert y.shape == (100,)
    assert np.all(y == 0.0)
    with pytest.raises(BenchSimError, match='1-D'):
        iso2631_filter(np.zeros((3, 3)))
    with pytest.raises(BenchSimError, match='non-finite'):
        iso2631_filter(np.array([0.0, np.nan]))
    with pytest.raises(BenchSimError, match='fs'):
        iso2631_filter(np.zeros(10), fs=0.0)


@pytest.mark.parametrize(
    ('rms', 'name'),
    [
        (0.0, 'not uncomfortable'),
        (0.3149, 'not uncomfortable'),
        (0.315, 'a little uncomfortable'),
        (0.6299, 'a little uncomfortable'),
        (0.63, 'fairly uncomfortable'),
        (0.9999, 'fairly uncomfortable'),
        (1.0, 'uncomfortable'),
        (1.6, 'very uncomfortable'),
        (2.4999, 'very uncomfortable'),
        (2.5, 'extremely uncomfortable'),
        (10.0, 'extremely uncomfortable'),
    ],
)
def test_comfort_class_boundaries(rms: float, name: str) -> None:
    assert comfort_class(rms) == name


def test_comfort_class_rejects_negative_and_nan() -> None:
    with pytest.raises(BenchSimError, match='comfort RMS'):
        comfort_class(-0.1)
    with pytest.raises(BenchSimError, match='comfort RMS'):
        comfort_class(math.nan)


# --------------------------------------------------------------------------- road holding


def test_road_holding_of_sine() -> None:
    fz0, amp = 4500.0, 600.0
    t = _t(10.0)
    ft = fz0 + amp * np.sin(2.0 * np.pi * 2.0 * t)
    assert road_holding(ft, fz0) == pytest.approx(amp / math.sqrt(2.0) / fz0, rel=1e-6)
    assert road_holding(np.full(10, fz0), fz0) == 0.0
    with pytest.raises(BenchSimError, match='fz0'):
        road_holding(ft, 0.0)


# --------------------------------------------------------------------------- power


def test_trapezoid_energy_exact() -> None:
    fs = 1000.0
    n = 2001  # 2 s
    assert trapezoid_energy(np.full(n, 25.0), fs) == pytest.approx(50.0, rel=1e-12)
    ramp = 10.0 * np.arange(n) / fs  # P = 10 t W over 2 s -> 20 J
    assert trapezoid_energy(ramp, fs) == pytest.approx(20.0, rel=1e-12)
    assert mean_power(ramp, fs) == pytest.approx(10.0, rel=1e-12)
    assert mean_power(np.full(n, -3.0), fs) == pytest.approx(-3.0, rel=1e-12)
    assert trapezoid_energy(np.array([5.0]), fs) == 0.0
    with pytest.raises(BenchSimError, match='at least 2'):
        mean_power(np.array([5.0]), fs)


def test_conversion_efficiency_branches() -> None:
    # Regeneration: 100 J absorbed, 80 J into the battery.
    assert conversion_efficiency(100.0, -80.0) == pytest.approx(0.8)
    # Active: 100 J pushed into the suspension, 125 J drawn from the battery.
    assert conversion_efficiency(-100.0, 125.0) == pytest.approx(0.8)
    # Losses exceed the regenerated energy: the battery pays (negative).
    assert conversion_efficiency(10.0, 5.0) == pytest.approx(-0.5)
    assert conversion_efficiency(10.0, 40.0) == pytest.approx(-0.25)
    # Equal magnitudes take the second branch.
    assert conversion_efficiency(50.0, -50.0) == pytest.approx(1.0)
    assert conversion_efficiency(0.0, 0.0) is None
    assert conversion_efficiency(0.0, 3.0) == 0.0
    assert conversion_efficiency(3.0, 0.0) == 0.0
    with pytest.raises(BenchSimError, match='finite'):
        conversion_efficiency(math.inf, 1.0)


def test_four_quadrant() -> None:
    v = np.array([1.0, -1.0, -1.0, 1.0, 1.0, 0.0, 2.0, -2.0])
    f = np.array([1.0, 1.0, -1.0, -1.0, 3.0, 5.0, 0.0, -4.0])
    q = four_quadrant(v, f)
    assert (q.q1, q.q2, q.q3, q.q4) == (2 / 8, 1 / 8, 2 / 8, 1 / 8)
    assert q.regenerative == pytest.approx(4 / 8)
    assert q.active == pytest.approx(2 / 8)
    assert q.neutral == pytest.approx(2 / 8)
    # A passive damper (F_damp = c v) is always regenerative.
    vv = np.sin(np.linspace(0.1, 20.0, 1000))
    assert four_quadrant(vv, 2500.0 * vv).regenerative == 1.0
    with pytest.raises(BenchSimError, match='same length'):
        four_quadrant(v, f[:-1])


# --------------------------------------------------------------------------- tracking


@pytest.mark.parametrize('f', [5.0, 12.5])
@pytest.mark.parametrize('delay_ms', [2.5, 1.3, 0.0])
def test_tracking_of_delayed_sine(delay_ms: float, f: float) -> None:
    # At 12.5 Hz the period (80 ms) is inside the lag window: the earliest peak must win.
    amp = 0.2
    d = delay_ms / 1000.0
    t = _t(30.0)
    ref = amp * np.sin(2.0 * np.pi * f * t)
    out = amp * np.sin(2.0 * np.pi * f * (t - d))
    tr = tracking_errors(ref, out, FS)
    assert tr.delay_ms == pytest.approx(delay_ms, abs=0.05)
    expected = 200.0 * math.sin(math.pi * f * d)
    if delay_ms > 0.0:
        assert tr.nrms == pytest.approx(expected, rel=0.01)
        assert tr.peak == pytest.approx(expected, rel=0.01)
        assert tr.rms == pytest.approx(amp * expected / 100.0 / math.sqrt(2.0), rel=0.01)
    else:
        assert tr.nrms == pytest.approx(0.0, abs=1e-9)
    assert tr.correlation == pytest.approx(1.0, abs=1e-3)


def test_tracking_broadband_delay_and_gain() -> None:
    rng = np.random.default_rng(1)
    x = scipy.signal.lfilter(*scipy.signal.butter(2, 30.0, fs=FS), rng.standard_normal(40000))
    k = 17  # samples
    ref, out = x[k:], 0.9 * x[:-k]
    tr = tracking_errors(ref, out, FS)
    assert tr.delay_ms == pytest.approx(1000.0 * k / FS, abs=0.05)
    assert tr.peak > 0.0


def test_tracking_finds_the_delay_of_a_study_length_run() -> None:
    """A 32 s run (128 000 samples, a study's length): 12 samples late is 3 ms. (How fast this is
    belongs in scripts/bench.sh, not in a test: a loaded machine would fail a timed assertion.)"""
    t = _t(32.0)
    ref = np.sin(2.0 * np.pi * 3.0 * t) + 0.3 * np.sin(2.0 * np.pi * 11.0 * t)
    out = np.roll(ref, 12)
    assert tracking_errors(ref, out, FS).delay_ms == pytest.approx(3.0, abs=0.05)


def test_tracking_constant_reference_and_errors() -> None:
    tr = tracking_errors(np.zeros(50), np.full(50, 0.1), FS)
    assert tr.rms == pytest.approx(0.1)
    assert math.isnan(tr.delay_ms) and math.isnan(tr.nrms) and math.isnan(tr.peak)
    with pytest.raises(BenchSimError, match='same length'):
        tracking_errors(np.zeros(50), np.zeros(49), FS)
    with pytest.raises(BenchSimError, match='at least 3'):
        tracking_errors(np.zeros(2), np.zeros(2), FS)
    with pytest.raises(BenchSimError, match='max_lag_s'):
        tracking_errors(np.ones(50), np.ones(50), FS, max_lag_s=-1.0)


# --------------------------------------------------------------------------- current


def test_current_stats_of_clipped_sine() -> None:
    amp, limit = 120.0, 90.0
    t = _t(20.0)
    i = np.clip(amp * np.sin(2.0 * np.pi * 1.7 * t), -limit, limit)
    cs = current_stats(i, limit)
    expected = 1.0 - 2.0 / math.pi * math.asin(limit / amp)
    assert cs.saturation_fraction == pytest.approx(expected, rel=0.01)
    assert cs.peak == pytest.approx(limit)
    # RMS of a clipped sine, analytic: phi = asin(L/A).
    phi = math.asin(limit / amp)
    ms = (amp**2 * (phi / 2 - math.sin(2 * phi) / 4) + limit**2 * (math.pi / 2 - phi)) / (math.pi / 2)
    assert cs.rms == pytest.approx(math.sqrt(ms), rel=0.01)
    assert current_stats(np.array([1.0, -2.0]), 90.0).saturation_fraction == 0.0
    with pytest.raises(BenchSimError, match='limit'):
        current_stats(i, 0.0)


def test_tracking_delay_beyond_window_saturates() -> None:
    t = _t(10.0)
    ref = np.sin(2.0 * np.pi * t)
    out = np.sin(2.0 * np.pi * (t - 0.2))  # 200 ms behind, window 100 ms
    assert tracking_errors(ref, out, FS, max_lag_s=0.1).delay_ms == pytest.approx(100.0)
    assert tracking_errors(ref, out, FS, max_lag_s=0.3).delay_ms == pytest.approx(200.0, abs=0.05)
