"""ISO 2631-1's weighting Wk and the measures beside the RMS (rrsa_bench_sim.iso2631)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal
from numpy.testing import assert_allclose

from rrsa_bench_sim import indicators as ind
from rrsa_bench_sim import iso2631 as iso
from rrsa_bench_sim.errors import BenchSimError
from rrsa_bench_sim.indicators import iso2631_gain

FS = 4000.0
BANDS_05_80 = [f for f in iso.WK_TABLE if 0.5 <= f <= 80.0]


def test_wk_gain_matches_the_standards_table_in_every_one_third_octave_band_from_half_a_hertz_to_80() -> None:
    assert len(BANDS_05_80) == 23
    table = np.array([iso.WK_TABLE[f] for f in BANDS_05_80])
    # The table has three significant figures; the filter meets it within 0.3 %, far inside
    # the tolerance the standard allows an instrument (ISO 8041).
    assert_allclose(iso.wk_gain(BANDS_05_80), table, rtol=3e-3)


def test_wk_gain_matches_the_whole_table_from_a_tenth_of_a_hertz_to_400() -> None:
    freqs = list(iso.WK_TABLE)
    assert_allclose(iso.wk_gain(freqs), [iso.WK_TABLE[f] for f in freqs], rtol=3.5e-3)


def test_the_thesis_filter_differs_from_wk_as_the_issue_measured() -> None:
    dev = {f: float(iso2631_gain(f)) / iso.WK_TABLE[f] - 1.0 for f in (0.5, 2.0, 80.0)}
    assert dev[0.5] == pytest.approx(-0.14, abs=0.01)
    assert dev[2.0] == pytest.approx(0.15, abs=0.01)
    assert dev[80.0] == pytest.approx(0.20, abs=0.01)


def test_the_discrete_wk_at_the_loop_rate_follows_the_continuous_one_up_to_100_hz() -> None:
    f = np.array(BANDS_05_80 + [100.0])
    _, h = scipy.signal.sosfreqz(iso.wk_sos(FS), worN=f, fs=FS)
    # Bilinear warping moves 100 Hz by 0.2 % at 4 kHz, where the gain falls as f^-2: 0.4 %.
    assert_allclose(np.abs(h), iso.wk_gain(f), rtol=5e-3)


def test_a_sine_at_6_3_hz_is_weighted_by_the_tabulated_factor() -> None:
    t = np.arange(int(20 * FS)) / FS
    a = 1.0 * np.sin(2 * np.pi * 6.3 * t)
    aw = iso.wk_filter(a, FS)[int(5 * FS) :]  # past the 0.4 Hz high-pass transient
    assert float(np.sqrt(np.mean(aw**2))) == pytest.approx(iso.WK_TABLE[6.3] / math.sqrt(2.0), rel=4e-3)


def test_a_steady_sine_has_crest_factor_sqrt2_mtvv_equal_to_its_rms_and_the_analytic_vdv() -> None:
    T, amp, f = 20.0, 0.7, 5.0
    t = np.arange(int(T * FS)) / FS
    m = iso.vibration_measures(amp * np.sin(2 * np.pi * f * t), FS)
    rms = amp / math.sqrt(2.0)
    assert m.a_w == pytest.approx(rms, rel=1e-9)
    assert m.crest_factor == pytest.approx(math.sqrt(2.0), rel=1e-6)
    assert m.mtvv == pytest.approx(rms, rel=1e-3)
    # mean(sin^4) = 3/8: VDV = amp (3 T / 8)^(1/4)
    assert m.vdv == pytest.approx(amp * (3.0 * T / 8.0) ** 0.25, rel=1e-6)
    assert m.vdv_ratio == pytest.approx((3.0 / 8.0) ** 0.25 * math.sqrt(2.0), rel=1e-6)
    assert m.rms_sufficient and m.reasons == ()


def test_a_single_shock_on_quiet_vibration_needs_mtvv_and_vdv_by_the_standards_rule() -> None:
    T = 30.0
    n = int(T * FS)
    rng = np.random.default_rng(1)
    x = 0.02 * rng.standard_normal(n)
    k = np.arange(int(0.1 * FS))
    x[n // 2 : n // 2 + len(k)] += 3.0 * np.sin(np.pi * k / len(k))  # 100 ms half-sine, 3 m/s^2
    m = iso.vibration_measures(x, FS)
    assert m.crest_factor > iso.CREST_FACTOR_LIMIT
    assert m.mtvv_ratio > iso.MTVV_RATIO_LIMIT
    assert m.vdv_ratio > iso.VDV_RATIO_LIMIT
    assert not m.rms_sufficient
    assert len(m.reasons) == 3 and m.reasons[0].startswith('crest factor')


def test_the_running_rms_integrates_linearly_over_one_second() -> None:
    x = np.zeros(int(3 * FS))
    x[int(FS) : int(1.5 * FS)] = 2.0  # 0.5 s at 2 m/s^2
    r = iso.running_rms(x, FS, 1.0)
    assert float(r.max()) == pytest.approx(2.0 * math.sqrt(0.5), rel=1e-9)
    assert r[int(2.6 * FS)] == 0.0


def test_bad_records_are_refused_with_the_reason() -> None:
    with pytest.raises(BenchSimError, match='at least 2 samples'):
        iso.vibration_measures([1.0], FS)
    with pytest.raises(BenchSimError, match='non-finite'):
        iso.vibration_measures([1.0, math.nan, 0.0], FS)
    with pytest.raises(BenchSimError, match='fs must be finite and above 400 Hz'):
        iso.wk_sos(200.0)


def test_the_indicators_dispatch_to_the_chosen_weighting() -> None:
    t = np.arange(int(10 * FS)) / FS
    a = np.sin(2 * np.pi * 2.0 * t)
    assert np.array_equal(ind.comfort_weighted(a, FS, 'thesis'), ind.iso2631_filter(a, FS))
    assert np.array_equal(ind.comfort_weighted(a, FS, 'iso2631'), iso.wk_filter(a, FS))
    f = np.array([0.5, 2.0, 8.0, 80.0])
    assert_allclose(np.abs(ind.comfort_response(f, FS, 'iso2631')), iso.wk_gain(f), rtol=5e-3)
    assert_allclose(np.abs(ind.comfort_response(f, FS, 'thesis')), iso2631_gain(f), rtol=5e-3)
    with pytest.raises(BenchSimError, match='comfort weighting must be one of thesis, iso2631'):
        ind.comfort_rms(a, FS, 'wk')
