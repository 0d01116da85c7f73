"""Bench identification (rrsa identify): a perturbed bench is recovered from its run, the nominal one as nominal."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

from rrsa_bench_sim.bench import BenchParams
from rrsa_hil.analysis.identify import (
    DEFAULT_FIT,
    MIN_CURRENT_RMS,
    IdentData,
    IdentifyError,
    IdentifyResult,
    check_excitation,
    fittable,
    identify,
    identify_bag,
    schedule_of,
    simulate,
    write_outputs,
)
from rrsa_hil.cli.main import main
from rrsa_hil.config.scenario import ScenarioError, load, load_params_file
from rrsa_hil.sim.engine import ParamChange, RunResult, run

#: The perturbed bench of docs/identification.md: Jm x1.3, V x2.5, cp x0.7 (bench_plant parameter -> factor on the nominal value).
FACTORS = {'bench_plant.motor_inertia': 1.3, 'bench_plant.oil_volume': 2.5, 'bench_plant.piston_viscous': 0.7}
#: the study's sensor noise (robustness test): +-250 N on the load cell, +-1.5 mm on the piston position.
NOISE = {'bench_plant.load_cell_noise': 250.0, 'bench_plant.position_noise': 1.5e-3}
#: The identification experiment: ISO-C road at 35 km/h, 4 s, the RRSA damping off (at 1000 Ns/m its 846 Ns/m at the
#: piston hide cp: the interval on cp is then +-15 %, see the README).
EXPERIMENT = {'duration': 4.0, 'bench_plant.damping': 0.0}
SCENARIO = 'iso_c_35'
ROOT = Path(__file__).resolve().parents[3]


def perturbed() -> dict[str, float]:
    nominal = BenchParams()
    return {k: getattr(nominal, k.partition('.')[2]) * f for k, f in FACTORS.items()}


def _data(res: RunResult) -> IdentData:
    s = res.signals
    return IdentData(s['koll_current'], s['theta_out'], s['load_cell'], schedule_of(s['damping']))


def _identified(values: dict[str, float]) -> tuple[RunResult, IdentifyResult]:
    res = run(load(SCENARIO, {**EXPERIMENT, **NOISE, **values}))
    assert res.trip is None and not res.diverged
    fixed = load(SCENARIO, EXPERIMENT).bench  # the bench as the lab believes it: the study's nominal values
    return res, identify(_data(res), fixed, DEFAULT_FIT)


@pytest.fixture(scope='module')
def perturbed_fit() -> tuple[RunResult, IdentifyResult]:
    return _identified(perturbed())


def test_the_model_driven_by_the_recorded_current_is_the_bench_of_the_run() -> None:
    # Noise off and a damping change mid-run: the open-loop model reproduces the engine's readings exactly.
    cfg = load('iso_b_70', {'duration': 0.5})
    res = run(cfg, [ParamChange(1000, 'bench_plant.damping', 2500.0)])
    y = simulate(cfg.bench, res.signals['koll_current'], schedule_of(res.signals['damping']))
    for name, row in (('theta_out', 0), ('load_cell', 2)):
        ref = res.signals[name]
        np.testing.assert_allclose(y[:, row], ref, rtol=1e-9, atol=1e-9 * float(np.max(np.abs(ref))), err_msg=name)
    assert schedule_of(res.signals['damping']) == ((0, 1000.0), (1000, 2500.0))


@pytest.mark.slow  # a least-squares fit of a run: seconds each, out of the quick loop
def test_a_perturbed_bench_is_recovered_within_5_percent_with_spec_noise(perturbed_fit: tuple[RunResult, IdentifyResult]) -> None:
    res, ident = perturbed_fit
    assert ident.success
    truth = perturbed()
    for p in ident.params:
        assert abs(p.value / truth[p.name] - 1.0) < 0.05, (p.name, p.value / truth[p.name])
        # The interval is honest: the truth within 3 standard deviations (a 95 % interval misses one time in 20).
        assert abs(np.log(p.value / truth[p.name])) < 3.0 * p.rel_sd, p
        assert p.low < p.value < p.high
        assert p.start == getattr(BenchParams(), p.name.partition('.')[2])  # started at the nominal value
    fits = {o.name: o for o in ident.outputs}
    # Against the measured rotation (its noise included), as MATLAB's compare.
    assert fits['theta_out'].fit > 95.0
    # The load cell's +-250 N noise is ~60 % of its RMS: the fit against the noisy reading is bounded by the noise,
    # the part without it (estimated from the data alone) is not.
    assert fits['load_cell'].fit_denoised > 95.0
    assert fits['load_cell'].noise_rms == pytest.approx(250.0 / np.sqrt(3.0), rel=0.05)
    # And against the truth the test knows: the noise-free readings of the perturbed bench.
    clean = simulate(res.config.bench, res.signals['koll_current'], schedule_of(res.signals['damping']))
    for name, row in (('theta_out', 0), ('load_cell', 2)):
        c = clean[:, row]
        fit = 100.0 * (1.0 - np.linalg.norm(ident.simulated[name] - c) / np.linalg.norm(c - c.mean()))
        assert fit > 95.0, (name, fit)


@pytest.mark.slow  # a least-squares fit of a run: seconds each, out of the quick loop
def test_the_nominal_bench_is_identified_as_nominal() -> None:
    _, ident = _identified({})
    nominal = BenchParams()
    for p in ident.params:
        assert abs(p.value / getattr(nominal, p.name.partition('.')[2]) - 1.0) < 0.05, p
    assert {o.name: o.fit for o in ident.outputs}['theta_out'] > 95.0


@pytest.mark.slow  # a least-squares fit of a run: seconds each, out of the quick loop
def test_outputs_and_the_parameter_file_feed_rrsa_simulate(
    perturbed_fit: tuple[RunResult, IdentifyResult], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _, ident = perturbed_fit
    files = write_outputs(ident, tmp_path / 'ident')
    assert sorted(f.name for f in files) == sorted(
        ['identify.json', 'identify.md', 'bench_params.yaml', 'overlay.png', 'residuals.png']
    )
    for f in files:
        assert f.stat().st_size > 0, f
    doc = json.loads((tmp_path / 'ident' / 'identify.json').read_text())
    assert [p['name'] for p in doc['params']] == list(DEFAULT_FIT)
    assert '95 % interval' in (tmp_path / 'ident' / 'identify.md').read_text()
    params = tmp_path / 'ident' / 'bench_params.yaml'
    data = yaml.safe_load(params.read_text())
    assert set(data) == {'bench_plant'} and set(data['bench_plant']['ros__parameters']) == {
        n.partition('.')[2] for n in DEFAULT_FIT
    }
    over = load_params_file(params)
    cfg = load(SCENARIO, over)
    assert cfg.bench.motor_inertia == ident.values()['bench_plant.motor_inertia']
    # rrsa simulate --params FILE: the file's values, --set still wins.
    code = main(['simulate', '--scenario', 'sine_1hz_10mm', '--duration', '0.05', '--quiet', '--params', str(params)])
    assert code == 0
    assert json.loads(capsys.readouterr().out)['complete'] is True


@pytest.mark.slow  # a least-squares fit of a run: seconds each, out of the quick loop
def test_rrsa_identify_reads_a_csv_export(
    perturbed_fit: tuple[RunResult, IdentifyResult], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # The columns of rrsa analyze's signals.csv (a real bench's export renamed to them works the same).
    res, ident = perturbed_fit
    s = res.signals
    csv = tmp_path / 'signals.csv'
    cols = ['koll_current', 'theta_out', 'load_cell', 'damping']
    data = np.column_stack([res.t, *(s[c] for c in cols)])
    np.savetxt(csv, data, fmt=['%.5f'] + ['%.17g'] * len(cols), delimiter=',', header=','.join(['t_s', *cols]), comments='')
    code = main(['identify', str(csv), '--out', str(tmp_path / 'out')])
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    assert [p['value'] for p in doc['params']] == pytest.approx([p.value for p in ident.params], rel=1e-6)
    assert 'no parameter file' in ' '.join(doc['notes'])
    csv.write_text('t_s,theta_out,load_cell\n0,0,0\n')
    with pytest.raises(IdentifyError, match='no column koll_current or current'):
        identify_bag(csv)


def test_a_bad_parameter_file_is_refused_naming_the_key(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / 'bad.yaml'
    bad.write_text(yaml.safe_dump({'bench_plant': {'ros__parameters': {'motor_inertiaa': 1e-3}}}))
    with pytest.raises(ScenarioError, match=r'bench_plant\.motor_inertiaa'):
        load_params_file(bad)
    bad.write_text(yaml.safe_dump({'bench': {'motor_inertia': 1e-3}}))
    with pytest.raises(ScenarioError, match="unknown node 'bench'"):
        load_params_file(bad)
    # The short form node: {parameter: value} is accepted; a value out of range is refused naming the file and the key.
    bad.write_text(yaml.safe_dump({'bench_plant': {'motor_inertia': -1.0}}))
    with pytest.raises(ScenarioError, match=rf'^parameter file {bad}: invalid parameter bench_plant\.motor_inertia'):
        load_params_file(bad)
    bad.write_text(yaml.safe_dump({'bench_plant': {'motor_inertia': 2e-3}}))
    assert load_params_file(bad) == {'bench_plant.motor_inertia': 2e-3}
    bad.write_text(yaml.safe_dump({'bench_plant': {'motor_inertia': -1.0}}))
    code = main(['simulate', '--scenario', 'sine_1hz_10mm', '--duration', '0.05', '--params', str(bad)])
    assert code == 2
    assert 'motor_inertia' in capsys.readouterr().err


def test_fit_names_are_checked() -> None:
    assert set(DEFAULT_FIT) <= set(fittable())
    assert 'bench_plant.damping' not in fittable()
    data = IdentData(np.zeros(100), np.zeros(100), np.zeros(100), ((0, 0.0),))
    with pytest.raises(IdentifyError, match='cannot fit'):
        identify(data, BenchParams(), ['bench_plant.motor_inertiaa'])


@pytest.mark.ros
@pytest.mark.slow
def test_rrsa_identify_recovers_the_perturbed_bench_from_a_graph_bag(ros_env: dict[str, str], tmp_path: Path) -> None:
    # lazy: the graph runner only for this test (rclpy-free test module otherwise)
    from rrsa_hil.graph.run import GraphRun

    cfg = load(SCENARIO, {**EXPERIMENT, **NOISE, **perturbed()})
    with GraphRun(cfg, tmp_path / 'run', env=ros_env, quiet=True) as graph:
        code, message = graph.wait(timeout=300)
    assert code == 0, message
    out = tmp_path / 'ident'
    proc = subprocess.run(
        [str(ROOT / '.venv' / 'bin' / 'rrsa'), 'identify', str(graph.bag), '--out', str(out), '--json', str(out / 'r.json')],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / 'identify.json').read_text())
    truth = perturbed()
    for p in doc['params']:
        assert abs(p['value'] / truth[p['name']] - 1.0) < 0.05, p
        assert p['recorded'] == pytest.approx(truth[p['name']])  # the run's params file, reported beside the fit
        assert p['start'] == getattr(BenchParams(), p['name'].partition('.')[2])
    fits = {o['name']: o for o in doc['outputs']}
    assert fits['theta_out']['fit'] > 95.0 and fits['load_cell']['fit_denoised'] > 95.0
    # The parameter file it wrote runs the twin.
    params = out / 'bench_params.yaml'
    assert load(SCENARIO, load_params_file(params)).bench.oil_volume == pytest.approx(doc['params'][1]['value'])


# --- excitation: a run that does not move the bench is no identification -----------------------------


def _sine_data(n: int = 400) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(n) / 4000.0
    return np.sin(2 * np.pi * 20 * t), 0.01 * np.sin(2 * np.pi * 20 * t), 100.0 * np.cos(2 * np.pi * 20 * t)


def test_a_run_whose_current_is_all_zeros_is_refused_naming_the_current_its_rms_and_the_minimum() -> None:
    _, theta, force = _sine_data()
    with pytest.raises(IdentifyError) as info:
        identify(IdentData(np.zeros(400), theta, force, ((0, 0.0),)), BenchParams())
    msg = str(info.value)
    assert 'too little excitation: /kollmorgen/current (koll_current) RMS 0 A, at least 0.1 A needed' in msg
    assert '\n' not in msg and 'no parameters written' in msg


def test_a_current_just_below_the_minimum_is_refused_and_one_at_it_is_not() -> None:
    current, theta, force = _sine_data()
    scale = MIN_CURRENT_RMS / float(np.sqrt(np.mean(current**2)))
    with pytest.raises(IdentifyError, match=r'RMS 0\.099 A, at least 0\.1 A'):
        check_excitation(IdentData(0.99 * scale * current, theta, force, ((0, 0.0),)))
    check_excitation(IdentData(1.0001 * scale * current, theta, force, ((0, 0.0),)))


def test_a_sensor_that_reads_a_constant_or_a_value_that_is_not_finite_is_refused_naming_it() -> None:
    current, theta, force = _sine_data()
    with pytest.raises(IdentifyError, match=r'/rrsa/measured \(theta_out\) varies by RMS 0 rad \(constant at 0\.5 rad\)'):
        check_excitation(IdentData(current, np.full(400, 0.5), force, ((0, 0.0),)), 'bag B')
    bad = force.copy()
    bad[17] = np.nan
    with pytest.raises(IdentifyError, match=r'^bag B: /bench/load_cell \(load_cell\) is not finite at step 17 \(1 steps\)'):
        check_excitation(IdentData(current, theta, bad, ((0, 0.0),)), 'bag B')


def test_rrsa_identify_of_a_run_without_excitation_exits_2_and_writes_no_parameters(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    csv = tmp_path / 'signals.csv'
    csv.write_text('koll_current,theta_out,load_cell\n' + '0,0.1,5\n0,0.2,6\n' * 100)
    out = tmp_path / 'ident'
    assert main(['identify', str(csv), '--out', str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f'CSV {csv}: too little excitation' in err[0], err
    assert not (out / 'bench_params.yaml').exists() and list(out.iterdir()) == []


@pytest.mark.slow  # a least-squares fit of a run: seconds each, out of the quick loop
def test_an_interval_that_is_not_finite_is_never_called_success(tmp_path: Path) -> None:
    # beta and V enter the model only as beta/V: fitting both leaves their ratio's direction undetermined.
    cfg = load(SCENARIO, {**EXPERIMENT, **NOISE, 'duration': 0.25})
    res = run(cfg)
    ident = identify(_data(res), cfg.bench, ['bench_plant.bulk_modulus', 'bench_plant.oil_volume'])
    assert not ident.success
    assert 'is not finite: this run does not determine them' in ident.message
    assert all(p.high == np.inf for p in ident.params), ident.params
    files = write_outputs(ident, tmp_path / 'ident')
    assert 'bench_params.yaml' not in {f.name for f in files}
    assert not (tmp_path / 'ident' / 'bench_params.yaml').exists()
    assert 'NOT converged' in (tmp_path / 'ident' / 'identify.md').read_text()
