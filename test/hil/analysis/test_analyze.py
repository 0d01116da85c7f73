"""``rrsa analyze`` on real bags of the node graph: metrics, plots, CSV, report, completeness.

One HIL run (0.5 s) through :class:`rrsa_hil.graph.run.GraphRun` and one short vehicle run through
``scripts/run_graph.sh`` itself (its printed metrics and the plots it leaves beside the bag).
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from rrsa_hil.analysis import plots, report
from rrsa_hil.analysis import run as analyze
from rrsa_hil.bag.mcap_fast import read_fast
from rrsa_hil.bag.reader import metrics_of, read_bag_messages, read_run
from rrsa_hil.config.scenario import load
from rrsa_hil.graph.domain import held_domain
from rrsa_hil.graph.progress import bag_metrics
from rrsa_hil.graph.run import GraphRun
from rrsa_hil.sim.engine import run as engine_run
from rrsa_hil.sim.metrics import METRIC_KEYS
from rrsa_msgs_py import contract as C

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[3]
RRSA = str(ROOT / '.venv' / 'bin' / 'rrsa')
PYTHON = str(ROOT / '.venv' / 'bin' / 'python')
#: Relative tolerance of "the same metrics" (bag vs engine vs run script).
REL = 1e-9
HIL_DURATION = 0.5
VEHICLE_DURATION = 0.25
TRUNCATED_STEPS = 1000
HIL_PNGS = (
    'tracking.png',
    'load_cell.png',
    'kollmorgen_current.png',
    'accelerations.png',
    'comfort.png',
    'power.png',
    'four_quadrant.png',
    'suspension.png',
)
VEHICLE_PNGS = ('accelerations.png', 'comfort.png', 'power.png', 'four_quadrant.png', 'suspension.png')


def assert_same_metrics(got: Mapping[str, Any], want: Mapping[str, Any], rel: float = REL) -> None:
    """Exactly METRIC_KEYS; floats within ``rel`` relative, everything else equal."""
    assert list(got) == list(METRIC_KEYS)
    for key in METRIC_KEYS:
        a, b = got[key], want[key]
        if isinstance(a, float) and isinstance(b, float):
            assert math.isclose(a, b, rel_tol=rel, abs_tol=1e-300), f'{key}: {a!r} != {b!r}'
        else:
            assert a == b, f'{key}: {a!r} != {b!r}'


def rrsa(*args: str, env: Mapping[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([RRSA, *args], capture_output=True, text=True, timeout=120, env=dict(env) if env is not None else None)


def copy_bag(
    src: Path,
    dst: Path,
    keep_steps: int | None = None,
    duplicate_step: int | None = None,
    with_params: bool = True,
    zstd: bool = False,
) -> Path:
    """A copy of a bag (rosbags Reader -> Writer, MCAP): only the first ``keep_steps`` steps of
    the per-step topics, optionally one message of /power/mech written twice, zstd-compressed
    chunks, with or without rrsa_params.yaml."""
    per_step = {t.name for t in C.TOPICS if t.per_step}
    typestore = get_typestore(Stores.ROS2_JAZZY)
    dst.parent.mkdir(parents=True, exist_ok=True)
    with Reader(src) as reader:
        writer = Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP)
        if zstd:
            writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        writer.open()
        conns = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=typestore) for c in reader.connections}
        for conn, stamp, raw in reader.messages():
            if conn.topic in per_step and keep_steps is not None and stamp >= keep_steps * C.STEP_NS:
                continue
            writer.write(conns[conn.id], stamp, raw)
            if conn.topic == C.TOPIC_POWER_MECH and duplicate_step is not None and stamp == duplicate_step * C.STEP_NS:
                writer.write(conns[conn.id], stamp, raw)
        writer.close()
    if with_params:
        shutil.copy(src / 'rrsa_params.yaml', dst / 'rrsa_params.yaml')
    return dst


@pytest.fixture(scope='module')
def ros_env() -> Iterator[dict[str, str]]:
    """A ROS domain of our own for the module's runs, localhost only.

    The domain comes from the run script's lock files (100..199): Fast DDS refuses domain IDs
    above 232 ("Calculated port number is too high"), and 200..232 belong to conftest's tests.
    """
    with held_domain() as dom:
        yield dict(os.environ, ROS_DOMAIN_ID=str(dom), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')


@pytest.fixture(scope='module')
def hil(tmp_path_factory: pytest.TempPathFactory, ros_env: dict[str, str]) -> dict[str, Any]:
    """One real HIL graph run (0.5 s), then ``rrsa analyze BAG --out DIR --json -`` on its bag."""
    cfg = load('iso_b_70', {'duration': HIL_DURATION})
    tmp_out = tmp_path_factory.mktemp('hil')
    with GraphRun(cfg, tmp_out / 'run', env=ros_env, quiet=True) as graph:
        code, msg = graph.wait(300)
    assert code == 0, msg
    out = tmp_out / 'analysis'
    proc = rrsa('analyze', str(graph.bag), '--out', str(out), '--json', '-')
    return {'cfg': cfg, 'bag': graph.bag, 'out': out, 'proc': proc, 'tmp': tmp_out}


@pytest.fixture(scope='module')
def vehicle(tmp_path_factory: pytest.TempPathFactory, ros_env: dict[str, str]) -> dict[str, Any]:
    """One short vehicle-mode run through scripts/run_graph.sh, then rrsa analyze on its bag."""
    tmp_out = tmp_path_factory.mktemp('vehicle')
    run_dir = tmp_out / 'run'
    script = subprocess.run(
        [
            'bash',
            str(ROOT / 'scripts' / 'run_graph.sh'),
            'vehicle_iso_b_70',
            '--duration',
            str(VEHICLE_DURATION),
            '--out',
            str(run_dir),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env=ros_env,
        cwd=ROOT,
    )
    assert script.returncode == 0, script.stderr
    out = tmp_out / 'analysis'
    proc = rrsa('analyze', str(run_dir / 'bag'), '--out', str(out), '--json', '-')
    return {
        'script': script,
        'run_dir': run_dir,
        'bag': run_dir / 'bag',
        'out': out,
        'proc': proc,
        'cfg': load('vehicle_iso_b_70', {'duration': VEHICLE_DURATION}),
    }


# --------------------------------------------------------------------------- HIL run


def test_analyze_exits_0_and_prints_the_metrics_of_the_bag_and_of_the_engine(hil: dict[str, Any]) -> None:
    proc = hil['proc']
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    cfg = hil['cfg']
    assert_same_metrics(
        got, metrics_of(read_run(hil['bag']), cfg.quarter_car.static_load, cfg.controller.current_limit, 'thesis', cfg.n_steps)
    )
    assert got['complete'] is True and got['steps'] == cfg.n_steps and got['trip'] is None
    assert got['duration_reached'] == HIL_DURATION
    # What the run script prints for this bag (the same function the script calls).
    assert_same_metrics(got, bag_metrics(hil['bag'], cfg))
    engine = engine_run(cfg)
    assert engine.steps == cfg.n_steps
    assert isinstance(engine.metrics, dict)
    assert_same_metrics(got, engine.metrics)


def test_a_complete_run_is_reported_complete_and_nothing_is_said_about_defaults(hil: dict[str, Any]) -> None:
    stderr = hil['proc'].stderr
    assert 'incomplete' not in stderr
    assert 'default' not in stderr
    report = (hil['out'] / 'report.md').read_text()
    assert '| run | complete |' in report
    assert f'| steps recorded | {hil["cfg"].n_steps} of {hil["cfg"].n_steps} (4000 Hz) |' in report


def test_every_hil_plot_is_written_as_a_non_empty_png(hil: dict[str, Any]) -> None:
    for name in HIL_PNGS:
        png = hil['out'] / name
        assert png.is_file(), name
        data = png.read_bytes()
        assert data[:8] == b'\x89PNG\r\n\x1a\n', name
        assert len(data) > 10_000, f'{name}: {len(data)} bytes'
    assert sorted(p.name for p in hil['out'].glob('*.png')) == sorted(HIL_PNGS)


def test_csv_has_t_s_then_every_signal_and_one_row_per_step_with_the_bags_values(hil: dict[str, Any]) -> None:
    run = read_run(hil['bag'])
    path = hil['out'] / 'signals.csv'
    with open(path, newline='') as fh:
        header = next(csv.reader(fh))
    assert header[0] == 't_s'
    assert sorted(header[1:]) == sorted(run.signals)
    data = np.loadtxt(path, delimiter=',', skiprows=1)
    assert data.shape == (run.steps, len(header))
    assert run.steps == hil['cfg'].n_steps
    # Time base: k / 4000 exactly; every signal parses back to the bag's doubles.
    assert np.array_equal(data[:, 0], np.arange(run.steps) / 4000.0)
    for j, name in enumerate(header[1:], start=1):
        assert np.array_equal(data[:, j], run.signals[name]), name


def test_report_has_the_run_info_the_damping_changes_and_the_metrics_table(hil: dict[str, Any]) -> None:
    report = (hil['out'] / 'report.md').read_text()
    metrics = json.loads(hil['proc'].stdout.strip().splitlines()[-1])
    assert f'`{hil["bag"]}`' in report
    assert '| mode | hil |' in report
    assert '| simulated time reached | 0.5 s of 0.5 s |' in report
    assert '## Damping changes' in report
    assert "## Comfort by ISO 2631-1\n\nWeighting: the study's third-order filter (thesis)." in report
    assert '| 0 | 0 | 1000 | 1000 |' in report  # the initial value at step 0
    assert '| metric | value | unit |' in report
    for key in METRIC_KEYS:
        assert f'| {key} | ' in report, key
    assert f'| kollmorgen_current_rms | {metrics["kollmorgen_current_rms"]:.6g} | A |' in report
    for name in HIL_PNGS:
        assert f'({name})' in report


def test_the_fast_reader_gives_exactly_the_run_read_bag_gives(hil: dict[str, Any]) -> None:
    dup = copy_bag(hil['bag'], hil['tmp'] / 'dup' / 'bag', duplicate_step=17)
    packed = copy_bag(hil['bag'], hil['tmp'] / 'zstd' / 'bag', zstd=True)
    for bag in (hil['bag'], dup, packed):
        slow, fast = read_bag_messages(bag), read_fast(bag)
        assert list(fast.signals) == list(slow.signals)
        for name, arr in slow.signals.items():
            assert np.array_equal(fast.signals[name], arr), name
        assert (fast.counts, fast.damping_events, fast.steps, fast.mode, fast.duplicates) == (
            slow.counts,
            slow.damping_events,
            slow.steps,
            slow.mode,
            slow.duplicates,
        )
        assert getattr(slow, 'refused', 0) == getattr(fast, 'refused', 0) == 0
    assert read_fast(dup).duplicates == 1


def test_the_hil_four_quadrant_map_uses_the_rrsa_force_and_speed_seen_from_the_suspension(hil: dict[str, Any]) -> None:
    a = analyze.load(hil['bag'])
    v, f_damp = a.damper()
    s = a.run.signals
    tau_qc = hil['cfg'].quarter_car.tau_qc
    assert np.array_equal(v, s['omega_out'] * tau_qc)
    assert np.array_equal(f_damp, s['rrsa_torque'] / tau_qc)  # minus the force -T/tau_qc on the sprung mass
    np.testing.assert_allclose(f_damp * v, s['p_mech'], rtol=1e-12, atol=1e-9 * float(np.max(np.abs(s['p_mech']))))


def test_analysis_works_with_rclpy_unimportable(hil: dict[str, Any], tmp_path: Path) -> None:
    code = (
        "import sys; sys.modules['rclpy'] = None\n"
        'from rrsa_hil.analysis import plots, run as analyze\nfrom rrsa_hil.cli import main as cli\n'
        f"rc = cli.main(['analyze', {str(hil['bag'])!r}, '--out', {str(tmp_path)!r}, '--json', '-'])\n"
        "assert not [m for m in sys.modules if m.startswith('rclpy.')], 'rclpy submodule imported'\n"
        'sys.exit(rc)\n'
    )
    proc = subprocess.run([PYTHON, '-c', code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert_same_metrics(
        json.loads(proc.stdout.strip().splitlines()[-1]), json.loads(hil['proc'].stdout.strip().splitlines()[-1]), rel=0.0
    )
    assert sorted(p.name for p in tmp_path.glob('*.png')) == sorted(HIL_PNGS)


def test_a_truncated_bag_is_reported_incomplete_with_the_time_it_reached(hil: dict[str, Any]) -> None:
    bag = copy_bag(hil['bag'], hil['tmp'] / 'truncated' / 'bag', keep_steps=TRUNCATED_STEPS)
    out = hil['tmp'] / 'truncated' / 'analysis'
    proc = rrsa('analyze', str(bag), '--out', str(out), '--json', '-')
    assert proc.returncode == 0, proc.stderr
    reached = (TRUNCATED_STEPS - 1) / 4000.0  # 0.24975 s
    line = f'run incomplete: reached t = {reached:.6g} s of {HIL_DURATION:g} s'
    assert line in proc.stderr.splitlines(), proc.stderr
    report = (out / 'report.md').read_text()
    assert f'**INCOMPLETE**: reached t = {reached:.6g} s of {HIL_DURATION:g} s' in report
    assert f'| steps recorded | {TRUNCATED_STEPS} of {hil["cfg"].n_steps} (4000 Hz) |' in report
    cfg = hil['cfg']
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert_same_metrics(
        got, metrics_of(read_run(bag), cfg.quarter_car.static_load, cfg.controller.current_limit, 'thesis', cfg.n_steps)
    )
    assert got['complete'] is False and got['diverged'] is False and got['trip'] is None
    assert got['steps'] == TRUNCATED_STEPS and got['duration_reached'] == reached
    # A 0.25 s fragment is measured, not rated.
    assert got['comfort_rms'] is not None and got['comfort_class'] is None
    with open(out / 'signals.csv') as fh:
        assert sum(1 for _ in fh) == TRUNCATED_STEPS + 1


def test_without_run_parameters_the_defaults_are_used_and_stderr_says_so(hil: dict[str, Any]) -> None:
    bag = copy_bag(hil['bag'], hil['tmp'] / 'noparams' / 'bag', with_params=False)
    proc = rrsa('analyze', str(bag), '--json', '-')
    assert proc.returncode == 0, proc.stderr
    assert 'defaults' in proc.stderr
    assert 'static load' in proc.stderr and 'current_limit' in proc.stderr
    # The scenario's Jeep and 90 A are the HIL defaults: the same metrics; without the duration
    # completeness is unknown (null), not guessed.
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got['complete'] is None
    want = json.loads(hil['proc'].stdout.strip().splitlines()[-1])
    assert want['complete'] is True
    assert_same_metrics(got, {**want, 'complete': None})


def test_a_missing_bag_exits_2_with_one_line_on_stderr(tmp_path: Path) -> None:
    proc = rrsa('analyze', str(tmp_path / 'no_such_bag'), '--json', '-')
    assert proc.returncode == 2
    assert proc.stdout == ''
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert 'no_such_bag' in lines[0] and 'not found' in lines[0]


def test_a_directory_that_is_not_a_bag_exits_2_with_one_line_on_stderr(tmp_path: Path) -> None:
    proc = rrsa('analyze', str(tmp_path), '--json', '-')
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert 'not a rosbag2 bag' in lines[0]


def test_summary_plots_of_a_bag_that_cannot_be_read_gives_no_plots_and_no_exception(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert report.summary_plots(tmp_path / 'bag', tmp_path) == []
    assert 'no summary plots' in capsys.readouterr().err


# --------------------------------------------------------------------------- vehicle run (run script)


def test_vehicle_analysis_gives_the_metrics_the_run_script_printed(vehicle: dict[str, Any]) -> None:
    proc = vehicle['proc']
    assert proc.returncode == 0, proc.stderr
    printed = json.loads(vehicle['script'].stdout.strip().splitlines()[-1])
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert_same_metrics(got, printed)
    engine = engine_run(vehicle['cfg']).metrics
    assert isinstance(engine, dict)
    assert_same_metrics(got, engine)
    assert got['kollmorgen_current_rms'] is None and got['load_cell_peak'] is None


def test_vehicle_plots_include_the_four_quadrant_map_and_no_bench_plots(vehicle: dict[str, Any]) -> None:
    assert sorted(p.name for p in vehicle['out'].glob('*.png')) == sorted(VEHICLE_PNGS)
    for name in VEHICLE_PNGS:
        assert (vehicle['out'] / name).stat().st_size > 10_000, name
    report = (vehicle['out'] / 'report.md').read_text()
    assert '| mode | vehicle |' in report and '| run | complete |' in report


def test_the_run_script_leaves_the_same_summary_plots_beside_the_bag(vehicle: dict[str, Any]) -> None:
    run_dir = vehicle['run_dir']
    assert sorted(p.name for p in run_dir.glob('*.png')) == sorted(VEHICLE_PNGS)
    for name in VEHICLE_PNGS:
        assert f'[run_graph] plot {run_dir / name}' in vehicle['script'].stderr, name
    # summary_plots is the analysis' own plotting.
    again = report.summary_plots(vehicle['bag'], run_dir / 'again')
    assert sorted(p.name for p in again) == sorted(VEHICLE_PNGS)


def test_the_four_quadrant_map_uses_the_damper_force_resisting_the_motion(vehicle: dict[str, Any]) -> None:
    a = analyze.load(vehicle['bag'])
    v, f_damp = a.damper()
    s = a.run.signals
    assert np.array_equal(v, s['vs'] - s['vu'])
    # study power convention: P_mech = F_damp v_rel (passive RRSA: all regenerative).
    np.testing.assert_allclose(f_damp * v, s['p_mech'], rtol=1e-12, atol=1e-9 * float(np.max(np.abs(s['p_mech']))))


# --------------------------------------------------------------------------- no ROS


def test_the_line_decimation_keeps_every_peak_and_at_most_the_point_budget() -> None:
    n = 120_001
    t = np.arange(n) / 4000.0
    y = np.sin(2 * np.pi * 3.0 * t) + np.random.default_rng(1).normal(0.0, 0.1, n)
    y[54_321] = 7.5
    td, yd = plots.envelope(t, y, 20_000)
    assert len(td) <= 20_000 + 20
    assert np.all(np.diff(td) >= 0.0)
    assert yd.max() == y.max() and yd.min() == y.min()
    _, short = plots.envelope(t[:100], y[:100], 20_000)
    assert np.array_equal(short, y[:100])  # short records are drawn as they are


def test_the_analyze_module_imports_nothing_from_ros_client_libraries() -> None:
    code = (
        "import sys; sys.modules['rclpy'] = None\n"
        'import rrsa_hil.analysis.run, rrsa_hil.analysis.plots\n'
        "print(sorted(m for m in sys.modules if m.startswith(('rclpy', 'rosidl', 'rmw'))))\n"
    )
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "['rclpy']"
