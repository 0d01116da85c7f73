"""Scenario files (rrsa_hil.config.scenario) and the ``rrsa`` command line (rrsa_hil.cli.main)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from numpy.testing import assert_allclose

from rrsa_hil.cli.main import main
from rrsa_hil.config import scenario
from rrsa_hil.config.run import NODE_PARAMS, RUNTIME_NODES, SHARED
from rrsa_hil.config.scenario import ScenarioError
from rrsa_hil.sim.metrics import METRIC_KEYS

RRSA = Path(sys.executable).with_name('rrsa')
REQUIRED = ('iso_b_70', 'iso_c_35', 'bump_30mm_50', 'sine_1hz_10mm')


def _rrsa(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(RRSA), *args], capture_output=True, text=True, timeout=120, check=False)


def _assert_usage_error(proc: subprocess.CompletedProcess[str], fragment: str) -> None:
    assert proc.returncode == 2
    assert proc.stdout == ''
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith('rrsa: error:')
    assert fragment in lines[0]
    assert 'Traceback' not in proc.stderr


# --- installed scenarios ----------------------------------------------------------------


def test_the_required_scenarios_are_installed() -> None:
    assert set(REQUIRED) <= set(scenario.available())


@pytest.mark.parametrize('name', scenario.available())
def test_every_installed_scenario_loads(name: str) -> None:
    cfg = scenario.load(name)
    assert cfg.name == name
    assert cfg.mode in ('hil', 'vehicle')
    assert cfg.duration > 0.0 and cfg.n_steps == round(cfg.duration * 4000.0) + 1


def test_iso_b_70_is_the_jeep_in_hil_with_inverse_compensation_on_iso_b_at_70_kmh() -> None:
    cfg = scenario.load('iso_b_70')
    assert (cfg.mode, cfg.vehicle, cfg.duration) == ('hil', 'jeep', 30.0)
    assert (cfg.road.kind, cfg.road.iso_class, cfg.road.speed_kmh) == ('iso', 'B', 70.0)
    assert (cfg.controller.kind, cfg.controller.f_cut, cfg.controller.design_damping) == ('inverse', 250.0, 0.0)
    assert cfg.bench.damping == 1000.0
    assert cfg.quarter_car.unsprung_mass == 40.0


def test_iso_c_35_and_vehicle_iso_b_70_hold_their_roads_and_vehicles() -> None:
    c = scenario.load('iso_c_35')
    assert (c.road.iso_class, c.road.speed_kmh, c.mode) == ('C', 35.0, 'hil')
    v = scenario.load('vehicle_iso_b_70')
    assert (v.mode, v.vehicle, v.quarter_car.sprung_mass) == ('vehicle', 'stelvio', 521.75)
    # Spring negation cancels the vehicle's own spring.
    assert v.strategy.spring_stiffness == 43900.0


def test_overrides_apply_on_top_of_the_scenario() -> None:
    cfg = scenario.load('iso_b_70', {'bench_plant.damping': 1500.0, 'mode': 'vehicle', 'seed': 4})
    assert (cfg.bench.damping, cfg.mode, cfg.seed, cfg.road.seed) == (1500.0, 'vehicle', 4, 4)


def test_a_bad_override_is_refused_naming_the_scenario_and_the_parameter() -> None:
    with pytest.raises(ScenarioError, match=r"scenario iso_b_70: unknown parameter 'compensator\.fcut'"):
        scenario.load('iso_b_70', {'compensator.fcut': 300.0})


def test_an_unknown_scenario_is_refused_listing_the_available_ones() -> None:
    with pytest.raises(ScenarioError, match=r"unknown scenario 'iso_z_9'; available: .*iso_b_70"):
        scenario.load('iso_z_9')


def test_a_missing_scenario_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r'scenario file .*nothing\.yaml not found'):
        scenario.load(str(tmp_path / 'nothing.yaml'))


# --- malformed scenario files -----------------------------------------------------------

GOOD = """\
mode: hil
duration: 2.0
seed: 1
parameters:
  road_profile: {kind: iso, iso_class: B, speed_kmh: 70.0}
  bench_plant: {damping: 1000.0}
"""


def test_a_well_formed_file_loads_with_its_stem_as_name(tmp_path: Path) -> None:
    path = tmp_path / 'mine.yaml'
    path.write_text(GOOD)
    cfg = scenario.load(str(path))
    assert (cfg.name, cfg.duration, cfg.bench.damping) == ('mine', 2.0, 1000.0)


@pytest.mark.parametrize(
    ('text', 'match'),
    [
        (GOOD + 'speed: 70\n', r"unknown field 'speed' \(allowed: name, description, mode"),
        (GOOD + '  tyre: {stiffness: 1.0}\n', r'field parameters\.tyre: unknown node \(nodes: road_profile'),
        (GOOD.replace('duration: 2.0', 'duration: long'), r"invalid parameter duration: .*got 'long'"),
        (GOOD.replace('duration: 2.0', 'duration: -3'), r'invalid parameter duration: must be a number in \(0, 3600\]'),
        (GOOD.replace('damping: 1000.0', 'dampin: 1000.0'), r"unknown parameter 'bench_plant\.dampin'; bench_plant has"),
        (GOOD.replace('damping: 1000.0', 'damping: -5.0'), r'invalid parameter bench_plant\.damping: must be >= 0'),
        (GOOD.replace('damping: 1000.0', 'damping: soft'), r'invalid parameter bench_plant\.damping: expected a number'),
        (GOOD.replace('iso_class: B', 'iso_class: Z'), r'road_profile\.iso_class'),
        (GOOD.replace('mode: hil', 'mode: car'), r"invalid parameter mode: must be hil or vehicle, got 'car'"),
        (GOOD.replace('seed: 1', 'seed: 1.5'), r'invalid parameter seed'),
        (
            GOOD.replace('  bench_plant: {damping: 1000.0}', '  bench_plant: 1000.0'),
            r'field parameters\.bench_plant must be a mapping',
        ),
        (GOOD.replace('parameters:\n', 'parameters: 3\n').split('  road_profile')[0], r'field parameters must map'),
        ('- mode\n- hil\n', r'top level must be a mapping'),
        ('mode: [hil\nduration: 2\n', r'not valid YAML'),
    ],
    ids=[
        'unknown-field',
        'unknown-node',
        'duration-type',
        'duration-range',
        'unknown-parameter',
        'out-of-range',
        'parameter-type',
        'bad-choice',
        'bad-mode',
        'seed-type',
        'node-not-mapping',
        'parameters-not-mapping',
        'not-a-mapping',
        'invalid-yaml',
    ],
)
def test_a_malformed_scenario_file_is_refused_naming_the_field(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    with pytest.raises(ScenarioError, match=match) as info:
        scenario.load(str(path))
    assert 'bad' in str(info.value)  # the message names the scenario (file or name)


# --- facts with one home (rrsa_hil.config.run.SHARED) ------------------------------------------

#: Every copy of a shared fact: (copy, its home, the value that disagrees with the default home).
COPIES = [
    ('bench_plant.tau_qc', 'quarter_car.tau_qc', 0.12),
    ('power_monitor.tau_qc', 'quarter_car.tau_qc', 0.12),
    ('bench_plant.rrsa_kt', 'power_monitor.kt', 0.05),
    ('bench_plant.gearbox_ratio', 'power_monitor.tau_gb', 80.0),
]


@pytest.mark.parametrize(('copy', 'home', 'value'), COPIES)
def test_a_copy_set_apart_from_its_home_is_refused_naming_both(copy: str, home: str, value: float) -> None:
    with pytest.raises(ScenarioError) as info:
        scenario.load('iso_b_70', {copy: value})
    text = str(info.value)
    assert '\n' not in text
    assert f'{copy}={value!r} disagrees with {home}=' in text
    assert f'set {home} (the one home of the' in text


def test_a_copy_given_its_home_value_is_accepted_and_changes_nothing() -> None:
    agreeing = {'bench_plant.tau_qc': 0.115, 'power_monitor.tau_qc': 0.115, 'bench_plant.rrsa_kt': 0.0493}
    assert scenario.load('iso_b_70', agreeing).node_parameters() == scenario.load('iso_b_70').node_parameters()


def test_the_linkage_ratio_set_at_its_home_reaches_the_bench_plant_and_the_power_monitor() -> None:
    cfg = scenario.load('iso_b_70', {'quarter_car.tau_qc': 0.12})
    by = cfg.node_parameters()
    assert by['quarter_car']['tau_qc'] == by['bench_plant']['tau_qc'] == by['power_monitor']['tau_qc'] == 0.12
    # The bench's MPPM damping law follows: c (tau_qc / tau_bench)^2 with c = 1000 Ns/m.
    assert_allclose(cfg.bench.damping_gain, 1000.0 * (0.12 / 0.125) ** 2, rtol=1e-12)


def test_the_rrsa_machine_constants_set_at_their_home_reach_every_node_that_uses_them() -> None:
    # What the launcher starts each node with (the graph's vehicle-mode RRSA controller also gets power_monitor's).
    hil = scenario.load('iso_b_70', {'power_monitor.kt': 0.05, 'power_monitor.tau_gb': 80.0}).node_parameters()
    assert (hil['bench_plant']['rrsa_kt'], hil['bench_plant']['gearbox_ratio']) == (0.05, 80.0)
    assert (hil['power_monitor']['kt'], hil['power_monitor']['tau_gb']) == (0.05, 80.0)
    veh = scenario.load('vehicle_iso_b_70', {'power_monitor.kt': 0.05, 'quarter_car.tau_qc': 0.12}).node_parameters()
    assert (veh['power_monitor']['kt'], veh['power_monitor']['tau_qc']) == (0.05, 0.12)


def test_the_bench_current_uses_the_rrsa_torque_constant_of_the_machine() -> None:
    """i_rrsa / v_piston = c tau_qc^2 / (kT tau_bench tau_gb): the power monitor's kT and tau_gb."""
    cfg = scenario.load('iso_b_70', {'power_monitor.kt': 0.05, 'power_monitor.tau_gb': 80.0})
    assert_allclose(cfg.bench.current_gain, 1000.0 * 0.115**2 / (0.05 * 0.125 * 80.0), rtol=1e-12)


def test_every_shared_fact_has_the_same_default_and_range_in_its_home_and_its_copies() -> None:
    """A copy that could hold a value its home cannot (or the other way) would refuse a valid run."""
    for fact in SHARED:
        node, _, name = fact.home.partition('.')
        home_default, home_spec = NODE_PARAMS[node].specs()[name]
        for copy in fact.copies:
            cnode, _, cname = copy.partition('.')
            default, spec = NODE_PARAMS[cnode].specs()[cname]
            assert default == home_default, copy
            assert (spec.lo, spec.lo_open, spec.hi) == (home_spec.lo, home_spec.lo_open, home_spec.hi), copy
            assert spec.read_only or cnode not in RUNTIME_NODES, copy  # nothing changes it while running


def test_cli_refuses_a_copy_apart_from_its_home_with_one_line_naming_both() -> None:
    proc = _rrsa('simulate', '--scenario', 'iso_b_70', '--set', 'bench_plant.tau_qc=0.12', '--json', '-')
    _assert_usage_error(
        proc,
        'bench_plant.tau_qc=0.12 disagrees with quarter_car.tau_qc=0.115: set quarter_car.tau_qc '
        '(the one home of the linkage ratio)',
    )


# --- command line -----------------------------------------------------------------------


def test_cli_unknown_scenario_exits_2_with_one_error_line() -> None:
    _assert_usage_error(_rrsa('simulate', '--scenario', 'no_such_road', '--json', '-'), "unknown scenario 'no_such_road'")


@pytest.mark.parametrize(
    ('setting', 'fragment'),
    [
        ('bench_plant.damping=abc', 'bench_plant.damping: expected a number'),
        ('bench_plant.damping', "--set expects NAME=VALUE, got 'bench_plant.damping'"),
    ],
)
def test_cli_bad_set_exits_2_with_one_error_line(setting: str, fragment: str) -> None:
    _assert_usage_error(_rrsa('simulate', '--scenario', 'iso_b_70', '--set', setting, '--json', '-'), fragment)


@pytest.mark.parametrize(
    ('argv', 'fragment'),
    [
        (
            ['simulate', '--scenario', 'iso_b_70', '--set', 'quarter_car.wheel=3', '--json', '-'],
            "unknown parameter 'quarter_car.wheel'",
        ),
        (['stability', '--set', 'bench_plant.damping=-5', '--json', '-'], 'bench_plant.damping: must be >= 0'),
        (['stability', '--set', 'compensator.kind=lqr', '--json', '-'], 'compensator.kind: must be one of'),
        (['spectral', '--scenario', 'bump_30mm_50', '--json', '-'], 'the spectral predictor needs an ISO road'),
        (['simulate', '--scenario', 'iso_b_70', '--set', 'vehicle=fiat', '--json', '-'], 'vehicle'),
    ],
)
def test_cli_refuses_bad_input_in_process_with_exit_code_2(
    argv: list[str], fragment: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == ''
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith('rrsa: error:') and fragment in lines[0]


def test_cli_simulate_prints_one_json_object_with_the_documented_keys() -> None:
    proc = _rrsa('simulate', '--scenario', 'bump_30mm_50', '--duration', '2', '--json', '-')
    assert proc.returncode == 0, proc.stderr
    assert 'Traceback' not in proc.stderr
    lines = proc.stdout.splitlines()
    assert len(lines) == 1
    out = json.loads(lines[0])
    assert list(out) == list(METRIC_KEYS)
    assert out['diverged'] is False
    assert out['kollmorgen_current_rms'] > 0.0 and out['load_cell_peak'] > 0.0
    assert 0.0 <= out['kollmorgen_saturation_fraction'] < 1.0


def test_cli_simulate_writes_the_json_to_a_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    dest = tmp_path / 'm.json'
    assert main(['simulate', '--scenario', 'vehicle_iso_b_70', '--duration', '0.5', '--quiet', '--json', str(dest)]) == 0
    out = json.loads(dest.read_text())
    assert list(out) == list(METRIC_KEYS)
    assert out['kollmorgen_current_rms'] is None  # vehicle mode: no bench
    assert capsys.readouterr().out == ''


def test_cli_spectral_matches_the_library_prediction(capsys: pytest.CaptureFixture[str]) -> None:
    from rrsa_hil.sim import spectral

    assert (
        main(
            [
                'spectral',
                '--scenario',
                'vehicle_iso_b_70',
                '--set',
                'rrsa_controller.strategy=skyhook',
                '--set',
                'rrsa_controller.c=1200',
                '--json',
                '-',
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert list(out) == list(METRIC_KEYS)
    lib = spectral.predict(scenario.load('vehicle_iso_b_70', {'rrsa_controller.strategy': 'skyhook', 'rrsa_controller.c': 1200}))
    for key in ('comfort_rms', 'road_holding', 'mean_power_mech', 'rrsa_current_rms'):
        assert_allclose(out[key], lib[key], rtol=1e-12)


def test_cli_lists_the_installed_scenarios(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['scenarios']) == 0
    assert capsys.readouterr().out.split() == scenario.available()


#: Printed by a child process: the heavy top-level packages ``rrsa ARGS`` imported.
HEAVY = """
import sys
from rrsa_hil.cli import main as m
try:
    m.main(sys.argv[1:])
except SystemExit:
    pass
heavy = ('numpy', 'scipy', 'matplotlib', 'rclpy', 'rosbags')
print(' '.join(sorted({k.split('.')[0] for k in sys.modules} & set(heavy))) or '-')
"""


def _heavy_imports(*args: str) -> tuple[str, str]:
    proc = subprocess.run([sys.executable, '-c', HEAVY, *args], capture_output=True, text=True, timeout=60, check=False)
    assert 'Traceback' not in proc.stderr, proc.stderr
    lines = proc.stdout.strip().splitlines()
    return lines[-1], proc.stdout


def test_rrsa_help_imports_neither_numpy_scipy_matplotlib_nor_rclpy() -> None:
    """The command registry imports a command's module only when that command runs."""
    heavy, out = _heavy_imports('--help')
    assert heavy == '-'
    for command in ('simulate', 'stability', 'spectral', 'analyze', 'study', 'scenarios', 'param'):
        assert command in out, command
    assert _heavy_imports('study', '--help')[0] == '-'  # the study names need no numpy either
    simulate = _heavy_imports('simulate', '--help')[0].split()
    assert 'matplotlib' not in simulate and 'rclpy' not in simulate  # the engine's command draws nothing, needs no ROS
