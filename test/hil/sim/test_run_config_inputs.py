"""A run's configuration checks the files it names before anything starts: the road file, line by line."""

from __future__ import annotations

from pathlib import Path

import pytest

from rrsa_hil.config.run import build_config
from rrsa_hil.config.scenario import ScenarioError, load, load_params_file
from rrsa_hil.errors import HilParameterError


def test_a_run_configuration_refuses_a_road_file_with_a_nan_naming_its_line(tmp_path: Path) -> None:
    bad = tmp_path / 'nan.csv'
    bad.write_text('time_s,z_m\n0,0\nnan,0.01\n2,0\n')
    with pytest.raises(HilParameterError, match=r"road file '.*nan.csv': NaN or infinite value at line 3"):
        build_config({'road_profile.kind': 'file', 'road_profile.file': str(bad), 'duration': 1.0})


def test_a_scenario_with_a_road_shorter_than_its_duration_is_refused_naming_the_scenario_and_the_file(tmp_path: Path) -> None:
    road = tmp_path / 'r.csv'
    road.write_text('time_s,z_m\n0,0\n1.5,0.01\n')
    with pytest.raises(ScenarioError, match=r"^scenario iso_b_70: road file '.*r.csv': ends at t = 1.5 s \(line 3\)"):
        load('iso_b_70', {'road_profile.kind': 'file', 'road_profile.file': str(road), 'duration': 2.0})


def test_a_relative_road_file_is_recorded_by_its_absolute_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / 'good.csv').write_text('time_s,z_m\n0,0\n2,0.01\n')
    monkeypatch.chdir(tmp_path)
    cfg = build_config({'road_profile.kind': 'file', 'road_profile.file': 'good.csv', 'duration': 1.0})
    assert cfg.road.file == str((tmp_path / 'good.csv').resolve())  # the nodes may start in another folder


@pytest.mark.parametrize(
    ('text', 'expected'),
    [
        ('duration: .nan\n', 'invalid parameter duration: must be a number in (0, 3600] s, got nan (line 1)'),
        ('name: x\nmode: car\n', "invalid parameter mode: must be hil or vehicle, got 'car' (line 2)"),
        (
            'parameters:\n  bench_plant:\n    damping: -5\n',
            'invalid parameter bench_plant.damping: must be >= 0 Ns/m, got -5 (line 3)',
        ),
        ('parameters:\n  bench_plant:\n\n    dampin: 1\n', "unknown parameter 'bench_plant.dampin'; bench_plant has: "),
        ('duration: 1\ncolour: red\n', "unknown field 'colour' (allowed: "),
    ],
    ids=['nan-duration', 'unknown-mode', 'negative-damping', 'unknown-parameter', 'unknown-field'],
)
def test_a_bad_scenario_value_is_refused_naming_the_file_and_its_line(tmp_path: Path, text: str, expected: str) -> None:
    path = tmp_path / 's.yaml'
    path.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load(str(path))
    msg = str(info.value)
    assert msg.startswith(f'scenario {path}: {expected}'), msg
    assert msg.endswith(f'(line {text.count(chr(10))})'), msg  # the last line holds the culprit in each case


def test_a_bad_parameter_file_value_is_refused_naming_its_line(tmp_path: Path) -> None:
    path = tmp_path / 'p.yaml'
    path.write_text('# calibrated\nbench_plant:\n  ros__parameters:\n    motor_inertia: 0.01\n    damping: abc\n')
    with pytest.raises(ScenarioError) as info:
        load_params_file(path)
    assert str(info.value) == (
        f"parameter file {path}: invalid parameter bench_plant.damping: expected a number, got str 'abc' (line 5)"
    )
