"""How a run went, in every metrics JSON: complete, steps, duration_reached, trip, diverged.

The engine's runs and ``rrsa simulate`` (exit code and JSON); the studies' CSV column. The graph's
side (the run script, ``rrsa analyze``) is in test/hil/graph/test_graph.py, test_faults.py and
test/hil/analysis/test_analyze.py.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from rrsa_hil.config import scenario
from rrsa_hil.sim.engine import run
from rrsa_hil.sim.metrics import METRIC_KEYS, METRICS, MIN_RATED_DURATION, STATUS_KEYS, compute_metrics
from rrsa_hil.studies.common import RunTask, read_csv, run_task, write_csv
from rrsa_msgs_py.exit_codes import ExitCode

ROOT = Path(__file__).resolve().parents[3]
RRSA = str(ROOT / '.venv' / 'bin' / 'rrsa')
#: Uncompensated at 4000 Ns/m the bench trips (tracking) at 0.83 s of ISO-B.
TRIPPING = {'compensator.kind': 'none', 'bench_plant.damping': 4000.0, 'duration': 1.5}


def _rrsa(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([RRSA, *args], capture_output=True, text=True, timeout=120, check=False)


def test_the_status_keys_are_in_the_metrics_table_with_their_units() -> None:
    assert METRIC_KEYS[-len(STATUS_KEYS) :] == STATUS_KEYS
    spec = {m.key: m for m in METRICS}
    assert (spec['steps'].unit, spec['duration_reached'].unit) == ('-', 's')
    assert spec['steps'].numeric and spec['duration_reached'].numeric
    assert not spec['complete'].numeric and not spec['trip'].numeric and not spec['diverged'].numeric


def test_a_complete_run_says_so() -> None:
    cfg = scenario.load('iso_b_70', {'duration': 1.0})
    m = run(cfg).metrics
    assert isinstance(m, dict)
    assert m['complete'] is True and m['diverged'] is False and m['trip'] is None
    assert m['steps'] == cfg.n_steps == 4001 and m['duration_reached'] == 1.0


def test_a_tripped_run_is_incomplete_with_its_trip_and_its_fragment_is_not_rated() -> None:
    cfg = scenario.load('iso_b_70', TRIPPING)
    res = run(cfg)
    trip = res.trip
    assert trip is not None and trip.cause == 'tracking'
    m = res.metrics
    assert isinstance(m, dict)
    assert m['complete'] is False and m['diverged'] is False
    assert m['trip'] == {'cause': trip.cause, 'step': trip.step, 'time': trip.time}
    assert m['steps'] == res.steps == trip.step + 1
    assert m['duration_reached'] == pytest.approx(trip.time, rel=1e-12) and m['duration_reached'] < MIN_RATED_DURATION
    # Measured, not rated: the numbers of the 0.83 s stay, the class does not.
    assert m['comfort_rms'] is not None and m['comfort_class'] is None and m['comfort_rms_sufficient'] is None


def test_fewer_than_two_steps_is_too_short_not_diverged() -> None:
    sig = {k: np.zeros(1) for k in ('acc_s', 'acc_u', 'tyre_force', 'p_mech', 'p_elec', 'rrsa_current')}
    m = compute_metrics(sig, 'vehicle', 4000.0, 4000.0, None, False, expected_steps=4001)
    assert m['diverged'] is False and m['complete'] is False and m['steps'] == 1 and m['duration_reached'] == 0.0
    assert m['comfort_rms'] is None
    sig['acc_s'] = np.array([0.0, np.nan])
    assert compute_metrics(sig, 'vehicle', 4000.0, 4000.0, None, False)['diverged'] is True


def test_a_hil_run_of_two_steps_has_its_metrics_but_no_tracking_figures() -> None:
    """A run tripped at step 1 (two steps in its bag): the tracking delay needs three samples."""
    keys = ('acc_s', 'acc_u', 'tyre_force', 'p_mech', 'p_elec', 'rrsa_current', 'koll_current', 'load_cell')
    sig = {k: np.array([0.0, 1.0]) for k in (*keys, 'theta_ref', 'theta_out')}
    m = compute_metrics(sig, 'hil', 4000.0, 4000.0, 90.0, False, expected_steps=4001)
    assert m['steps'] == 2 and m['complete'] is False and m['diverged'] is False
    assert m['kollmorgen_current_rms'] == pytest.approx(np.sqrt(0.5), rel=1e-12)
    assert [m[k] for k in ('tracking_error_rms', 'tracking_delay_ms', 'tracking_error_nrms', 'tracking_error_peak')] == [None] * 4


def test_a_tripped_rrsa_simulate_exits_tripped_with_complete_false_and_the_trip_in_its_json() -> None:
    # The documented example: the uncompensated sine at 1000 Ns/m trips at 10.93 s of 30 s.
    proc = _rrsa(
        'simulate',
        '--scenario',
        'sine_1hz_10mm',
        '--mode',
        'hil',
        '--set',
        'compensator.kind=none',
        '--set',
        'bench_plant.damping=1000',
        '--json',
        '-',
    )
    assert proc.returncode == ExitCode.TRIPPED == 4, proc.stderr
    assert 'Traceback' not in proc.stderr and 'bench interlock trip' in proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert list(out) == list(METRIC_KEYS)
    assert out['complete'] is False and out['diverged'] is False
    trip = out['trip']
    assert trip is not None and set(trip) == {'cause', 'step', 'time'}
    assert trip['time'] == pytest.approx(10.93, abs=0.005)
    assert out['steps'] == trip['step'] + 1 and out['duration_reached'] == pytest.approx(trip['time'], rel=1e-12)
    assert out['comfort_class'] is not None  # 10.9 s is long enough to rate


def test_a_complete_rrsa_simulate_exits_0() -> None:
    proc = _rrsa('simulate', '--scenario', 'iso_b_70', '--duration', '0.2', '--quiet', '--json', '-')
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out['complete'] is True and out['steps'] == 801 and out['trip'] is None


def test_a_study_csv_marks_the_point_that_did_not_complete(tmp_path: Path) -> None:
    rows = []
    for name, overrides in (('compensated', {'duration': 1.5, 'bench_plant.damping': 4000.0}), ('uncompensated', TRIPPING)):
        r = run_task(RunTask('iso_b_70', overrides, name))
        rows.append({'label': name, **r['metrics']})
    header, got = read_csv(write_csv(tmp_path / 'points.csv', ['label'], rows))
    assert header == ['label', *METRIC_KEYS]
    ok, tripped = got
    assert (ok['complete'], ok['trip'], ok['steps']) == ('true', '', '6001')
    assert tripped['complete'] == 'false' and tripped['trip'].startswith('tracking at step ')
    assert int(tripped['steps']) < 6001 and tripped['comfort_class'] == ''
