"""Tests of the road profiles (rrsa_qcm.road): ISO 8608 statistics, bumps, sine, file."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from scipy.signal import welch

from rrsa_qcm.errors import QcmError, QcmParameterError
from rrsa_qcm.road import (
    ISO_CLASSES,
    N0,
    RoadParams,
    RoadProfile,
    check_road_file,
    generate_road,
    iso_displacement_psd,
    iso_velocity_psd,
    load_road_file,
)

FS = 4000.0


@pytest.fixture(scope='module')
def iso_b_long() -> tuple[np.ndarray, np.ndarray]:
    """200 s of ISO-B at 70 km/h: (z, zdot)."""
    sig = generate_road(RoadParams(kind='iso', iso_class='B', speed_kmh=70.0, seed=1), int(200 * FS))
    return sig.z, sig.zdot


# --- ISO 8608 -----------------------------------------------------------------------------


def test_iso_classes_quadruple_from_a_to_h_and_b_matches_the_study_roughness() -> None:
    values = [ISO_CLASSES[c] for c in 'ABCDEFGH']
    assert_allclose(values, 16e-6 * 4.0 ** np.arange(8), rtol=1e-12)
    assert N0 == 0.1
    assert_allclose(ISO_CLASSES['B'] * N0**2, 6.4e-7, rtol=1e-12)
    assert_allclose(ISO_CLASSES['C'] * N0**2, 25.6e-7, rtol=1e-12)


def test_iso_velocity_psd_is_four_pi_squared_gd_n0_squared_v() -> None:
    v = 70.0 / 3.6
    assert_allclose(iso_velocity_psd('B', 70.0), 4 * math.pi**2 * 64e-6 * 0.01 * v, rtol=1e-12)


def test_iso_c_at_35_kmh_has_exactly_twice_the_velocity_psd_of_iso_b_at_70_kmh() -> None:
    assert_allclose(iso_velocity_psd('C', 35.0) / iso_velocity_psd('B', 70.0), 2.0, rtol=1e-12)


def test_iso_displacement_psd_is_velocity_psd_over_omega_squared() -> None:
    f = np.array([0.5, 1.0, 10.0, 100.0])
    expected = iso_velocity_psd('D', 50.0) / (2 * np.pi * f) ** 2
    assert_allclose(iso_displacement_psd('D', 50.0, f), expected, rtol=1e-12)
    assert np.isinf(iso_displacement_psd('D', 50.0, np.array([0.0]))[0])


def test_welch_velocity_psd_of_iso_b_at_70_kmh_matches_the_theory_within_5_percent(
    iso_b_long: tuple[np.ndarray, np.ndarray],
) -> None:
    _, zdot = iso_b_long
    f, p = welch(zdot, FS, nperseg=1024)
    theory = iso_velocity_psd('B', 70.0)
    inner = p[1:-1]  # DC and Nyquist bins carry half the weight
    assert_allclose(np.mean(inner), theory, rtol=0.05)
    assert_allclose(inner, theory, rtol=0.3)  # white: every bin, within single-bin scatter
    assert f[-1] == FS / 2


def test_welch_displacement_psd_falls_with_slope_minus_two_and_matches_the_theory(
    iso_b_long: tuple[np.ndarray, np.ndarray],
) -> None:
    z, _ = iso_b_long
    f, p = welch(z, FS, nperseg=2**14, detrend='linear')
    band = (f >= 0.5) & (f <= 20.0)
    slope = np.polyfit(np.log(f[band]), np.log(p[band]), 1)[0]
    assert_allclose(slope, -2.0, atol=0.1)
    ratio = p / iso_displacement_psd('B', 70.0, f)
    assert_allclose(np.mean(ratio[band]), 1.0, rtol=0.15)
    for lo, hi in ((1.0, 5.0), (5.0, 20.0)):
        sub = (f >= lo) & (f <= hi)
        assert_allclose(np.mean(ratio[sub]), 1.0, rtol=0.15, err_msg=f'band {lo}-{hi} Hz')


def test_iso_c_35_kmh_over_iso_b_70_kmh_velocity_variance_ratio_is_two_within_3_percent() -> None:
    n = int(100 * FS)
    b = generate_road(RoadParams(iso_class='B', speed_kmh=70.0, seed=11), n)
    c = generate_road(RoadParams(iso_class='C', speed_kmh=35.0, seed=12), n)
    assert_allclose(np.var(c.zdot) / np.var(b.zdot), 2.0, rtol=0.03)
    assert_allclose(np.var(b.zdot), iso_velocity_psd('B', 70.0) * FS / 2, rtol=0.03)


def test_same_seed_gives_identical_arrays_and_another_seed_a_different_road() -> None:
    p = RoadParams(seed=7)
    a = generate_road(p, 5000)
    b = generate_road(p, 5000)
    assert_array_equal(a.z, b.z)
    assert_array_equal(a.zdot, b.zdot)
    other = generate_road(p.replace(seed=8), 5000)
    assert not np.array_equal(a.zdot, other.zdot)
    longer = generate_road(p, 8000)
    assert_array_equal(longer.zdot[:5000], a.zdot)  # a longer run starts on the same road


def test_iso_road_starts_at_zero_on_the_sample_grid() -> None:
    sig = generate_road(RoadParams(), 1000, fs=2000.0)
    assert sig.z[0] == 0.0
    assert sig.fs == 2000.0
    assert sig.t.shape == sig.z.shape == sig.zdot.shape == (1000,)
    assert_allclose(sig.t, np.arange(1000) / 2000.0, rtol=0, atol=0)


@pytest.mark.parametrize(
    'params',
    [
        RoadParams(kind='iso', iso_class='E', seed=3),
        RoadParams(kind='bump', speed_kmh=50.0),
        RoadParams(kind='sine', sine_frequency=3.0),
    ],
    ids=['iso', 'bump', 'sine'],
)
def test_road_is_piecewise_linear_z_next_equals_z_plus_zdot_over_fs(params: RoadParams) -> None:
    sig = generate_road(params, 20000)
    assert_allclose(sig.z[1:], sig.z[:-1] + sig.zdot[:-1] / sig.fs, rtol=0, atol=1e-12)


def test_generated_arrays_are_read_only() -> None:
    sig = generate_road(RoadParams(), 100)
    with pytest.raises(ValueError, match='read-only'):
        sig.z[0] = 1.0


# --- bumps --------------------------------------------------------------------------------


def _runs_above(z: np.ndarray, level: float) -> int:
    above = (z > level).astype(int)
    return int(np.count_nonzero(np.diff(above) == 1) + above[0])


def test_three_30_mm_bumps_at_50_kmh_peak_at_the_bump_height_and_are_spaced_along_the_road() -> None:
    p = RoadParams(kind='bump', speed_kmh=50.0, bump_height=0.03, bump_count=3, bump_spacing=20.0)
    sig = generate_road(p, int(6 * FS))
    assert_allclose(sig.z.max(), 0.03, rtol=1e-3)
    assert sig.z.min() >= 0.0
    assert _runs_above(sig.z, 0.5 * p.bump_height) == 3
    v = 50.0 / 3.6
    # first bump starts at bump_start; peaks follow every bump_spacing / V seconds
    assert np.all(sig.z[sig.t < p.bump_start] == 0.0)
    peaks = [p.bump_start + (i * p.bump_spacing + 0.5 * p.bump_length) / v for i in range(3)]
    for tp in peaks:
        k = round(tp * FS)
        assert_allclose(sig.z[k], 0.03, rtol=1e-3)
    # each bump lasts bump_length / V
    assert_allclose(np.count_nonzero(sig.z > 0.0) / FS, 3 * p.bump_length / v, atol=3 * 2 / FS)
    assert sig.zdot[-1] == 0.0


@pytest.mark.parametrize('count', [0, 1, 5])
def test_bump_count_gives_that_many_bumps(count: int) -> None:
    p = RoadParams(kind='bump', bump_count=count, bump_spacing=10.0, bump_start=0.1)
    sig = generate_road(p, int(4 * FS))
    assert _runs_above(sig.z, 0.5 * p.bump_height) == count


def test_bumps_beyond_the_record_are_simply_not_reached() -> None:
    p = RoadParams(kind='bump', bump_start=0.5)
    sig = generate_road(p, int(0.25 * FS))
    assert_array_equal(sig.z, 0.0)


# --- sine ---------------------------------------------------------------------------------


def test_sine_road_has_the_amplitude_and_frequency_of_its_parameters() -> None:
    p = RoadParams(kind='sine', sine_amplitude=0.01, sine_frequency=1.0)
    sig = generate_road(p, int(10 * FS))
    assert_allclose(sig.z, 0.01 * np.sin(2 * np.pi * 1.0 * sig.t), rtol=0, atol=1e-15)
    assert_allclose(sig.z.max(), 0.01, rtol=1e-6)
    spectrum = np.abs(np.fft.rfft(sig.z))
    freqs = np.fft.rfftfreq(sig.z.size, 1 / FS)
    assert_allclose(freqs[np.argmax(spectrum)], 1.0, rtol=1e-12)
    # velocity: amplitude 2*pi*f*A, to within the sample-difference error
    assert_allclose(np.max(np.abs(sig.zdot)), 2 * np.pi * 0.01, rtol=1e-4)


def test_sine_above_nyquist_is_refused() -> None:
    with pytest.raises(QcmError, match='Nyquist'):
        generate_road(RoadParams(kind='sine', sine_frequency=60.0), 100, fs=100.0)


# --- file ---------------------------------------------------------------------------------


def _write(path: Path, text: str) -> str:
    path.write_text(text, encoding='utf-8')
    return str(path)


def test_file_profile_round_trips_with_linear_interpolation_and_holds_the_last_value(
    tmp_path: Path,
) -> None:
    tf = np.linspace(0.0, 1.0, 11)
    zf = 0.02 * np.sin(2 * np.pi * tf) + 0.005 * tf
    lines = ['time_s,z_m'] + [f'{a:.17g},{b:.17g}' for a, b in zip(tf, zf)]
    path = _write(tmp_path / 'road.csv', '\n'.join(lines) + '\n')
    fs = 200.0
    sig = generate_road(RoadParams(kind='file', file=path), 300, fs=fs)
    assert_allclose(sig.z, np.interp(sig.t, tf, zf), rtol=0, atol=1e-15)
    assert_allclose(sig.z[sig.t >= 1.0], zf[-1], rtol=0, atol=1e-15)
    assert_allclose(sig.z[::20][:11], zf, rtol=0, atol=1e-15)  # the file's own samples
    assert_allclose(sig.z[1:], sig.z[:-1] + sig.zdot[:-1] / fs, rtol=0, atol=1e-12)


def test_file_heights_are_taken_relative_to_the_road_at_time_zero(tmp_path: Path) -> None:
    path = _write(tmp_path / 'r.csv', 'time_s,z_m\n0,0.1\n1,0.2\n')
    sig = generate_road(RoadParams(kind='file', file=path), 300, fs=100.0)
    assert sig.z[0] == 0.0
    assert_allclose(sig.z[50], 0.05, rtol=1e-12)
    assert_allclose(sig.z[-1], 0.1, rtol=1e-12)


def test_file_header_columns_may_come_in_any_order_with_extra_columns(tmp_path: Path) -> None:
    path = _write(tmp_path / 'r.csv', '# measured\nz_m, note, time_s\n0.0,a,0\n0.01,b,0.5\n')
    sig = generate_road(RoadParams(kind='file', file=path), 101, fs=100.0)
    assert_allclose(sig.z[-1], 0.01, rtol=1e-12)


@pytest.mark.parametrize(
    ('text', 'pattern'),
    [
        ('t,z\n0,0\n1,1\n', 'bad header'),
        ('time_s,z_m\n0,0\n1,1\n1,2\n', r'not strictly increasing at line 4'),
        ('time_s,z_m\n0,0\n1,nan\n', r'NaN or infinite value at line 3'),
        ('time_s,z_m\n0,0\n1,abc\n', r'line 3 is not numeric'),
        ('time_s,z_m\n0\n', r'line 2 has 1 fields'),
        ('time_s,z_m\n', 'no data lines'),
        ('', 'empty'),
    ],
    ids=['header', 'monotonic', 'nan', 'text', 'short-row', 'no-data', 'empty'],
)
def test_bad_road_file_raises_naming_the_file_and_the_problem(tmp_path: Path, text: str, pattern: str) -> None:
    path = _write(tmp_path / 'bad_road.csv', text)
    with pytest.raises(QcmError, match=f"bad_road.csv'.*{pattern}"):
        generate_road(RoadParams(kind='file', file=path), 10)


def test_missing_road_file_raises_naming_it(tmp_path: Path) -> None:
    path = str(tmp_path / 'nowhere.csv')
    with pytest.raises(QcmError, match=re.escape(repr(path)) + ': not found'):
        generate_road(RoadParams(kind='file', file=path), 10)


# --- RoadProfile --------------------------------------------------------------------------


def test_road_profile_samples_step_by_step_and_stays_flat_beyond_the_end() -> None:
    prof = RoadProfile(RoadParams(kind='sine'), 1000)
    sig = prof.signal
    assert len(prof) == prof.n_steps == 1000
    assert prof.fs == 4000.0
    z, zdot = prof.sample(10)
    assert (z, zdot) == (sig.z[10], sig.zdot[10])
    assert isinstance(z, float) and isinstance(zdot, float)
    assert prof.sample(1000) == (float(sig.z[-1]), 0.0)
    assert prof.sample(10**6) == (float(sig.z[-1]), 0.0)
    with pytest.raises(QcmError, match='>= 0'):
        prof.sample(-1)


def test_generate_road_refuses_a_bad_length_or_rate() -> None:
    with pytest.raises(QcmError, match='n_steps'):
        generate_road(RoadParams(), 0)
    with pytest.raises(QcmError, match='n_steps'):
        generate_road(RoadParams(), 10.5)  # type: ignore[arg-type]
    with pytest.raises(QcmError, match='fs'):
        generate_road(RoadParams(), 10, fs=0.0)


# --- parameters ---------------------------------------------------------------------------


def test_default_parameters_are_iso_b_at_70_kmh() -> None:
    p = RoadParams()
    assert (p.kind, p.iso_class, p.speed_kmh, p.seed) == ('iso', 'B', 70.0, 0)
    assert RoadParams.specs()['speed_kmh'][1].units == 'km/h'


@pytest.mark.parametrize(
    ('changes', 'pattern'),
    [
        ({'speed_kmh': -10.0}, r'road_profile\.speed_kmh: must be > 0'),
        ({'speed_kmh': 0.0}, r'road_profile\.speed_kmh: must be > 0'),
        ({'iso_class': 'Z'}, r'road_profile\.iso_class: must be one of A, B'),
        ({'kind': 'gravel'}, r'road_profile\.kind: must be one of'),
        ({'bump_height': float('nan')}, r'road_profile\.bump_height: must be finite'),
        ({'sine_frequency': float('inf')}, r'road_profile\.sine_frequency: must be finite'),
        ({'seed': -1}, r'road_profile\.seed: must be >= 0'),
        ({'bump_count': 2.5}, r'road_profile\.bump_count: expected an integer'),
        ({'kind': 'file'}, r"road_profile\.file: a CSV path is required when kind is 'file'"),
        (
            {'kind': 'bump', 'bump_length': 5.0, 'bump_spacing': 2.0},
            r'road_profile\.bump_spacing: must be >= bump_length',
        ),
    ],
    ids=['negative-speed', 'zero-speed', 'class-Z', 'kind', 'nan', 'inf', 'seed', 'count', 'file', 'overlap'],
)
def test_invalid_parameters_raise_a_parameter_error_naming_the_field(changes: dict[str, object], pattern: str) -> None:
    with pytest.raises(QcmParameterError, match=pattern):
        RoadParams(**changes)  # type: ignore[arg-type]


def test_psd_functions_refuse_an_unknown_class_or_a_non_positive_speed() -> None:
    with pytest.raises(QcmError, match="unknown ISO 8608 class 'Z'"):
        iso_velocity_psd('Z', 70.0)
    with pytest.raises(QcmError, match='speed'):
        iso_displacement_psd('B', -1.0, np.array([1.0]))


def test_a_single_row_road_file_is_no_road(tmp_path: Path) -> None:
    path = _write(tmp_path / 'one.csv', '# one point\ntime_s,z_m\n0,0.01\n')
    with pytest.raises(QcmError, match=r"one.csv': only one sample \(line 3\): a road needs at least 2"):
        load_road_file(path)


def test_a_road_file_shorter_than_the_run_is_refused_naming_its_last_line(tmp_path: Path) -> None:
    path = _write(tmp_path / 'short.csv', 'time_s,z_m\n0,0\n0.5,0.01\n1,0\n\n')
    with pytest.raises(QcmError, match=r"short.csv': ends at t = 1 s \(line 4\), before the end of the run at 2 s"):
        check_road_file(RoadParams(kind='file', file=path), 2.0)
    # A file that reaches the run's end, to the rounding of its time column, is the run's road.
    assert check_road_file(RoadParams(kind='file', file=path), 1.0 + 1e-12) == str(Path(path).resolve())
