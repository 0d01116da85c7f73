"""The lab's studies (``rrsa study``): sky-hook trends and trade-off point against
docs/modelling.md, robustness ranking, and the files every study writes.

Two runs feed the tests: the full 30 s sky-hook grid with the ideal RRSA (the trend and
trade-off assertions need the study's own length), and ``rrsa study all --duration 5`` (every
study, short random-road runs) through the command line.
"""

from __future__ import annotations

import io
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rrsa_hil.sim.metrics import METRIC_KEYS
from rrsa_hil.studies.calibration import KEYS as CALIBRATION_KEYS
from rrsa_hil.studies.calibration import SPEC_READING
from rrsa_hil.studies.common import Log, read_csv
from rrsa_hil.studies.vehicle import SKYHOOK_C, SKYHOOK_CS, SPEC_TRADE_OFF, SkyhookResult, render_skyhook, skyhook

pytestmark = pytest.mark.slow

RRSA = Path(sys.executable).with_name('rrsa')
ALL_DURATION = 5.0
STUDY_FILES = {
    'skyhook': ('skyhook.csv', 'skyhook_ideal.png', 'skyhook_loss_map.png', 'skyhook.md'),
    'spring_negation': ('spring_negation.csv', 'spring_negation.png', 'spring_negation.md'),
    'comparison': ('comparison.csv', 'comparison.png', 'comparison.md'),
    'bode': (
        'stability.csv',
        'bode.csv',
        'fcut_current.csv',
        'bode_bench.png',
        'bode_compensated.png',
        'hil_poles.png',
        'bode.md',
    ),
    'robustness': ('robustness.csv', 'robustness_deviation.csv', 'robustness.png', 'robustness.md'),
    'noise': ('noise.csv', 'noise.png', 'noise.md'),
    'discrete': ('discrete.csv', 'discrete.png', 'discrete_poles.png', 'discrete.md'),
    'calibration': ('calibration.csv', 'calibration.png', 'calibration.md'),
    'margins': ('margins.csv', 'margins.png', 'margins.md'),
    'following': ('following.csv', 'following.png', 'following.md'),
}
SWEPT = {
    'skyhook': ['power_monitor.model', 'rrsa_controller.c', 'rrsa_controller.c_s'],
    'spring_negation': ['power_monitor.model', 'rrsa_controller.c'],
    'comparison': ['road_profile.kind', 'rrsa_controller.strategy', 'rrsa_controller.c', 'rrsa_controller.c_s'],
    'robustness': [
        'quarter_car.unsprung_mass',
        'bench_plant.piston_mass',
        'bench_plant.piston_viscous',
        'bench_plant.rrsa_viscous',
        'bench_plant.motor_viscous',
    ],
    'noise': ['bench_plant.load_cell_noise', 'bench_plant.position_noise'],
    'discrete': ['bench_plant.integration'],
    'calibration': ['bench_plant.motor_inertia', 'bench_plant.piston_area', 'bench_plant.oil_volume'],
}

#: The tests of each module fixture (the sky-hook grid; ``rrsa study all``) on a pytest-xdist worker of their
#: own, so that the two runs go side by side and each once (test/conftest.py).
ON_GRID = pytest.mark.xdist_group('studies-grid')
ON_ALL = pytest.mark.xdist_group('studies-all')

#: The sky-hook result and the folder it was rendered into.
Grid = tuple[SkyhookResult, Path]


@pytest.fixture(scope='module')
def grid(tmp_path_factory: pytest.TempPathFactory) -> Grid:
    """The study sky-hook grid, 30 s, ideal RRSA (one batched engine run), and the folder it is rendered into."""
    out = tmp_path_factory.mktemp('skyhook')
    result = skyhook(duration=30.0, jobs=1, log=Log('skyhook', io.StringIO()), models=('ideal',))
    render_skyhook(result, out)
    return result, out


@pytest.fixture(scope='module')
def all_studies(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess[str]]:
    """``rrsa study all --duration 5 --jobs 2`` into a temporary folder."""
    out = tmp_path_factory.mktemp('studies')
    env = {**os.environ, 'MPLBACKEND': 'Agg'}
    proc = subprocess.run(
        [str(RRSA), 'study', 'all', '--out', str(out), '--duration', str(ALL_DURATION), '--jobs', '2'],
        capture_output=True,
        text=True,
        timeout=900,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, proc


def _g(grid: Grid, key: str) -> np.ndarray:
    return grid[0].grids['ideal'][key]


# --- sky-hook: trends (rows: c ascending, columns: c_s ascending) ------------------------------


@ON_GRID
def test_comfort_improves_with_sky_hook_damping_at_every_relative_damping(grid: Grid) -> None:
    com = _g(grid, 'comfort_rms')
    assert com.shape == (len(SKYHOOK_C), len(SKYHOOK_CS))
    # Every adjacent step along c_s lowers the comfort RMS (fraction 1.0 measured; 0.95 required).
    assert grid[0].trends['ideal']['comfort_down_with_cs'] >= 0.95
    assert np.all(com[:, -1] < 0.9 * com[:, 0]), com[:, [0, -1]]  # measured: 0.32-0.83


@ON_GRID
def test_comfort_worsens_with_relative_damping_from_1000_ns_per_m_and_between_the_grid_ends(grid: Grid) -> None:
    com = _g(grid, 'comfort_rms')
    tr = grid[0].trends['ideal']
    # From c = 1000 up, every step in c raises the comfort RMS in every column. Below it, at low
    # c_s, the lightly damped wheel hop makes comfort improve first (c = 100 -> 500): we state it,
    # and require only the end points there.
    assert tr['comfort_up_with_c_from_1000'] >= 0.95, tr
    assert np.all(com[-1] > com[0]), com[[0, -1]]
    assert tr['comfort_up_with_c'] >= 0.7, tr


@ON_GRID
def test_road_holding_improves_with_relative_damping(grid: Grid) -> None:
    rh = _g(grid, 'road_holding')
    tr = grid[0].trends['ideal']
    assert tr['road_holding_down_with_c'] >= 0.9, tr
    assert np.all(rh[-1] < 0.85 * rh[0]), rh[[0, -1]]


@ON_GRID
def test_mean_power_rises_with_relative_damping_at_fixed_sky_hook_damping(grid: Grid) -> None:
    pw = _g(grid, 'mean_power_mech')
    tr = grid[0].trends['ideal']
    assert tr['power_up_with_c'] >= 0.9, tr
    assert np.all(pw[-1] > 1.1 * pw[0]), pw[[0, -1]]


@ON_GRID
def test_trade_off_point_matches_the_spec_table_within_10_percent(grid: Grid) -> None:
    m = grid[0].trade_off['ideal']
    dev = {k: m[k] / SPEC_TRADE_OFF[k] - 1.0 for k in ('comfort_rms', 'road_holding', 'mean_power_mech', 'rrsa_current_rms')}
    assert all(abs(v) < 0.10 for v in dev.values()), dev
    md = (grid[1] / 'skyhook.md').read_text()
    assert '| **1200 (trade-off)** | **10000** |' in md


@ON_GRID
def test_sky_hook_csv_has_the_swept_parameters_then_the_metric_keys(grid: Grid) -> None:
    header, rows = read_csv(grid[1] / 'skyhook.csv')
    assert header == [*SWEPT['skyhook'], *METRIC_KEYS]
    assert len(rows) == len(SKYHOOK_C) * len(SKYHOOK_CS)
    assert {float(r['rrsa_controller.c_s']) for r in rows} == set(SKYHOOK_CS)
    assert all(r['power_monitor.model'] == 'ideal' for r in rows)


# --- every study, through the command line ------------------------------------------------------


@ON_ALL
def test_every_study_writes_its_csv_png_and_markdown_files(all_studies: tuple[Path, Any]) -> None:
    out, _ = all_studies
    for study, names in STUDY_FILES.items():
        for name in names:
            p = out / study / name
            assert p.is_file() and p.stat().st_size > 0, p
            if name.endswith('.png'):
                assert p.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n', p
                assert p.stat().st_size > 20_000, p  # a real figure, not an empty canvas
            if name.endswith('.md'):
                assert '|---|' in p.read_text(), p


@ON_ALL
def test_study_csv_columns_are_swept_parameters_then_metric_keys(all_studies: tuple[Path, Any]) -> None:
    out, _ = all_studies
    for study, swept in SWEPT.items():
        header, rows = read_csv(out / study / f'{study}.csv')
        assert header == [*swept, *(CALIBRATION_KEYS if study == 'calibration' else METRIC_KEYS)], study
        assert rows, study
    header, rows = read_csv(out / 'bode' / 'stability.csv')
    assert header == [
        'compensator.kind',
        'compensator.f_cut',
        'bench_plant.damping',
        'quarter_car.unsprung_mass',
        'max_real_part',
        'stable',
        'dominant_frequency_hz',
    ]
    assert len(rows) == 4 * 7 * 2
    _, skyrows = read_csv(out / 'skyhook' / 'skyhook.csv')
    assert {r['power_monitor.model'] for r in skyrows} == {'ideal', 'loss_map'}


@ON_ALL
def test_progress_goes_to_stderr_and_a_summary_to_stdout(all_studies: tuple[Path, Any]) -> None:
    _, proc = all_studies
    for study in STUDY_FILES:
        assert f'== study {study} (' in proc.stdout
        assert f'[study {study} ' in proc.stderr
    assert 'trade-off c=1200 c_s=10000' in proc.stdout
    assert '11/11 done' in proc.stderr  # one line per robustness configuration
    assert '36/36 done' in proc.stderr  # one line per bench calibration


@ON_ALL
def test_robustness_unsprung_mass_dominates_the_kollmorgen_current(all_studies: tuple[Path, Any]) -> None:
    """|relative change| of the Kollmorgen current RMS for +-10 %, worst of the two signs.

    Measured (5 s and 30 s runs): unsprung mass 3.2-4.5 %, piston mass and piston viscous cp about
    0.02 %, RRSA viscous ceq about 1.0-1.1 %. ceq sits inside the load-cell reading, so it is real
    damping fed back to the quarter car (295 Ns/m at the suspension on top of the 1000 Ns/m): its
    ratio to the unsprung mass is 3-4x, not the 5x of the piston terms.
    """
    out, _ = all_studies
    _, rows = read_csv(out / 'robustness' / 'robustness_deviation.csv')
    worst: dict[str, float] = {}
    for r in rows:
        v = abs(float(r['kollmorgen_current_rms_dev_pct']))
        worst[r['parameter']] = max(worst.get(r['parameter'], 0.0), v)
    mu = worst['quarter_car.unsprung_mass']
    assert mu > 2.0, worst  # percent
    assert mu > 5.0 * worst['bench_plant.piston_mass'], worst
    assert mu > 5.0 * worst['bench_plant.piston_viscous'], worst
    assert mu > 2.5 * worst['bench_plant.rrsa_viscous'], worst
    assert max(worst, key=worst.__getitem__) == 'quarter_car.unsprung_mass'
    assert worst['bench_plant.piston_mass'] < 1.0 and worst['bench_plant.piston_viscous'] < 1.0, worst
    assert worst['bench_plant.motor_viscous'] < 1.0, worst  # cg: the bench's largest dissipation


@ON_ALL
def test_robustness_expected_deviation_agrees_with_the_5_s_runs_in_sign(all_studies: tuple[Path, Any]) -> None:
    """Spectral expectation (no road seed) vs the time-domain runs: the same sign for the unsprung
    mass; the unsprung mass the largest expected effect, of 3-5 % (elasticity about -0.35)."""
    out, _ = all_studies
    _, rows = read_csv(out / 'robustness' / 'robustness_deviation.csv')
    exp = {(r['parameter'], float(r['scale'])): float(r['kollmorgen_current_rms_expected_dev_pct']) for r in rows}
    got = {(r['parameter'], float(r['scale'])): float(r['kollmorgen_current_rms_dev_pct']) for r in rows}
    mu = 'quarter_car.unsprung_mass'
    assert exp[(mu, 0.9)] > 0.0 > exp[(mu, 1.1)] and got[(mu, 0.9)] > 0.0 > got[(mu, 1.1)]
    assert 3.0 < max(abs(exp[(mu, 0.9)]), abs(exp[(mu, 1.1)])) < 5.0
    assert max(exp, key=lambda k: abs(exp[k]))[0] == mu


def _calibration_rows(out: Path) -> list[dict[str, Any]]:
    _, rows = read_csv(out / 'calibration' / 'calibration.csv')

    def cell(v: str) -> Any:
        return v == 'true' if v in ('true', 'false') else None if v == '' else float(v)

    return [{k: cell(v) for k, v in r.items()} for r in rows]


@ON_ALL
def test_calibration_sweep_finds_no_bench_giving_the_unsprung_mass_much_more_than_1_over_mu(
    all_studies: tuple[Path, Any],
) -> None:
    """The lab's \"tens of percent\": the 36 calibrations top out near the 1/mu bound (+11 %)."""
    rows = _calibration_rows(all_studies[0])
    assert len(rows) == 36
    assert max(r['mu_dev_pct'] for r in rows) < 12.5
    assert min(r['mu_elasticity'] for r in rows) > -1.15
    assert all(r['mp_dev_pct'] < 2.0 and r['cp_dev_pct'] < 1.0 for r in rows)
    assert all(r['bench_stable'] for r in rows if r['stability_pattern'])
    assert all(r['bench_bandwidth_hz'] is None for r in rows if not r['bench_stable'])


@ON_ALL
def test_calibrations_reaching_10_percent_pay_with_a_large_f_cut_effect_and_fast_growth(all_studies: tuple[Path, Any]) -> None:
    """Where the unsprung mass moves the current by 10 % or more, f_cut 500 -> 250 Hz cuts it by more
    than half (study: about 28 %) and the pattern-keeping ones grow at more than 2x the study's 1.6 1/s."""
    rows = _calibration_rows(all_studies[0])
    strong = [r for r in rows if r['mu_dev_pct'] >= 10.0]
    assert strong
    assert all(r['fcut_250_vs_500_pct'] < -50.0 for r in strong)
    assert all(r['growth_2000_per_s'] > 3.2 for r in strong if r['stability_pattern'])
    spec = next(r for r in rows if all(r[k] == v for k, v in SPEC_READING.items()))
    assert spec['stability_pattern'] and spec['mu_dev_pct'] < 5.0


@ON_ALL
def test_uncompensated_hil_loop_is_unstable_at_40_kg_and_stable_at_320_kg(all_studies: tuple[Path, Any]) -> None:
    out, _ = all_studies
    _, rows = read_csv(out / 'bode' / 'stability.csv')

    def verdict(kind: str, d: float, mu: float) -> list[bool]:
        return [
            r['stable'] == 'true'
            for r in rows
            if r['compensator.kind'] == kind
            and float(r['bench_plant.damping']) == d
            and float(r['quarter_car.unsprung_mass']) == mu
        ]

    assert verdict('none', 1000.0, 40.0) == [False] and verdict('none', 2000.0, 40.0) == [False]
    assert verdict('none', 1000.0, 320.0) == [True] and verdict('none', 2000.0, 320.0) == [True]
    assert verdict('inverse', 1000.0, 40.0) == [True, True]  # f_cut 250 and 500
    assert all(r['stable'] == 'true' for r in rows if r['compensator.kind'] == 'model_following')
    unstable = [r for r in rows if r['stable'] == 'false']
    assert all(12.0 < float(r['dominant_frequency_hz']) < 15.0 for r in unstable)


@ON_ALL
def test_sensor_noise_raises_tracking_error_and_current_but_not_comfort(all_studies: tuple[Path, Any]) -> None:
    out, _ = all_studies
    _, (clean, noisy) = read_csv(out / 'noise' / 'noise.csv')
    assert float(noisy['bench_plant.load_cell_noise']) == 250.0
    assert float(noisy['tracking_error_nrms']) > 1.5 * float(clean['tracking_error_nrms'])
    assert float(noisy['kollmorgen_current_rms']) > 1.05 * float(clean['kollmorgen_current_rms'])
    assert math.isclose(float(noisy['comfort_rms']), float(clean['comfort_rms']), rel_tol=0.02)


@ON_ALL
def test_tustin_bench_matches_exact_and_forward_euler_departs(all_studies: tuple[Path, Any]) -> None:
    out, _ = all_studies
    _, rows = read_csv(out / 'discrete' / 'discrete.csv')
    by = {r['bench_plant.integration']: r for r in rows}
    for key in ('kollmorgen_current_rms', 'comfort_rms', 'tracking_error_nrms'):
        assert math.isclose(float(by['tustin'][key]), float(by['exact'][key]), rel_tol=1e-3), key
    # Forward Euler at 4 kHz puts the ~128 Hz oil mode outside the unit circle: the bench trips.
    assert float(by['euler']['load_cell_peak']) > 5.0 * float(by['exact']['load_cell_peak'])
    assert 'interlock trip' in (out / 'discrete' / 'discrete.md').read_text()


def test_bad_study_options_exit_with_code_2(tmp_path: Path) -> None:
    for args in (['noise', '--duration', '-1'], ['noise', '--jobs', '0'], ['no_such_study']):
        proc = subprocess.run([str(RRSA), 'study', *args, '--out', str(tmp_path)], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2, (args, proc.stderr)
        assert 'Traceback' not in proc.stderr
