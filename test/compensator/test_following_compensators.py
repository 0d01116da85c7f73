"""Compensators that follow the bench: scheduled, adaptive (ATS), design_model."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.signal as sig
from numpy.testing import assert_allclose

from rrsa_bench_sim.bench import BenchParams
from rrsa_compensator.ats import AtsCompensator, AtsSettings, fit_inverse
from rrsa_compensator.controller import ControllerParams, KollmorgenController, design
from rrsa_compensator.errors import CompensatorParameterError

DT = 1.0 / 4000.0
N = 8000


def _ref(n: int = N, seed: int = 2) -> np.ndarray:
    t = np.arange(n) * DT
    rng = np.random.default_rng(seed)
    return 0.03 * np.sin(2 * np.pi * 1.3 * t) + 0.01 * np.sin(2 * np.pi * 4.7 * t + 1.0) + 1e-4 * rng.standard_normal(n)


def _run(ctrl: KollmorgenController, ref: np.ndarray, switch: tuple[int, float] | None = None) -> dict[str, np.ndarray]:
    meas = 0.9 * np.concatenate([[0.0], ref[:-1]])
    out: dict[str, list[float]] = {'current': [], 'target': [], 'feedforward': []}
    for k, (r, m) in enumerate(zip(ref, meas)):
        if switch is not None and k == switch[0]:
            ctrl.observe_damping(switch[1])
        s = ctrl.step(float(r), float(m))
        for key, val in out.items():
            val.append(float(getattr(s, key)))
    return {k: np.array(v) for k, v in out.items()}


@pytest.mark.parametrize('base', ['inverse', 'model_following'])
def test_a_scheduled_compensator_set_at_the_start_is_the_fixed_design_for_that_damping(base: str) -> None:
    ref = _ref()
    sched = KollmorgenController(ControllerParams(kind='scheduled', base_design=base), None, DT)
    sched.observe_damping(3000.0)
    fixed = KollmorgenController(ControllerParams(kind=base, design_damping=3000.0), None, DT)
    a, b = _run(sched, ref), _run(fixed, ref)
    for key in a:
        assert np.array_equal(a[key], b[key]), key
    assert sched.switches == 1


@pytest.mark.parametrize('base', ['inverse', 'model_following'])
def test_a_scheduled_switch_takes_the_state_the_new_design_would_have_had(base: str) -> None:
    # After a switch 0 -> 4000 Ns/m the compensator's outputs (they depend on theta_ref only) are
    # those of the 4000 Ns/m design run from the start, to the replayed history's accuracy; from
    # rest (schedule_replay 0) they jump.
    ref = _ref()
    k = N // 2
    ideal = _run(KollmorgenController(ControllerParams(kind=base, design_damping=4000.0), None, DT), ref)
    key = 'target' if base == 'inverse' else 'feedforward'
    scale = float(np.max(np.abs(ideal[key])))
    errs = {}
    for replay in (1.0, 0.0):
        ctrl = KollmorgenController(ControllerParams(kind='scheduled', base_design=base, schedule_replay=replay), None, DT)
        ctrl.observe_damping(0.0)
        got = _run(ctrl, ref, (k, 4000.0))
        errs[replay] = float(np.max(np.abs(got[key][k:] - ideal[key][k:]))) / scale
    # Measured: 1.2e-6 (inverse: its slow PID-zero mode) and 0 (model following: Bessel poles only, settled
    # to the bit in 1 s) with the replay; 2.5 from rest.
    assert errs[1.0] < 1e-3, errs
    assert errs[0.0] > 100 * errs[1.0], errs


def test_a_scheduled_compensator_changed_to_while_running_uses_the_damping_last_seen() -> None:
    ctrl = KollmorgenController(ControllerParams(), None, DT)
    ctrl.observe_damping(2500.0)
    ctrl.set_params(ctrl.params.replace(kind='scheduled'))
    want = design(ControllerParams(design_damping=2500.0), BenchParams(), DT).reference
    got = ctrl.design.reference
    assert want is not None and got is not None
    assert np.array_equal(want.a, got.a) and np.array_equal(want.c, got.c)


def test_an_adaptive_compensator_frozen_is_its_linear_block_and_ignores_damping_messages() -> None:
    ref = _ref()
    p = ControllerParams(kind='adaptive', ats_rate=0.0)
    ctrl = KollmorgenController(p, None, DT)
    got = _run(ctrl, ref, (N // 3, 4000.0))
    blk = design(p, BenchParams(), DT).reference
    assert blk is not None
    want = np.array([blk.step([float(r)])[0] for r in ref])
    assert_allclose(got['target'], want, rtol=0, atol=1e-12 * float(np.max(np.abs(want))))
    assert ctrl.switches == 0 and ctrl.damping == 4000.0


def test_ats_initial_coefficients_invert_the_closure_filter_at_low_frequency() -> None:
    # (tau s + 1)^4: a0 = 1, a1 = 4 tau, a2 = 6 tau^2 (Taylor), fitted over 0-20 Hz.
    wc = 2.0 * math.pi * 250.0
    c = fit_inverse(np.zeros(0), np.full(4, -wc), wc**4, 20.0)
    tau = 1.0 / wc
    assert_allclose([c.a0, c.a1, c.a2], [1.0, 4.0 * tau, 6.0 * tau**2], rtol=0.02)


def _closure(fc: float) -> np.ndarray:
    wc = 2.0 * math.pi * fc
    return sig.zpk2sos(*sig.bilinear_zpk(np.zeros(0), np.full(4, -wc), wc**4, 1.0 / DT))


def _track(ats: AtsCompensator, ref: np.ndarray, sos: np.ndarray) -> np.ndarray:
    """u = ATS(ref) into the plant ``sos`` (one step of delay, as the bench), online; the plant's output."""
    zi = np.zeros((sos.shape[0], 2))
    y_prev = 0.0
    out = np.zeros(len(ref))
    for k, r in enumerate(ref):
        u = ats.command(float(r))
        ats.observe(u, y_prev, False)
        out[k] = y_prev
        y, zi = sig.sosfilt(sos, [u], zi=zi)
        y_prev = float(y[0])
    return out


SETTINGS = AtsSettings(
    window=0.5, update=0.01, filter_hz=100.0, min_ratio=0.2, max_ratio=10.0, rate=5.0, min_motion=1e-4, ridge=1e-3
)


@pytest.mark.slow
def test_ats_adapts_to_a_slower_bench_than_its_model_and_tracks_it() -> None:
    # Coefficients start from a 250 Hz closure; the plant closes at 120 Hz (twice the lag).
    wc = 2.0 * math.pi * 250.0
    c0 = fit_inverse(np.zeros(0), np.full(4, -wc), wc**4, 20.0)
    ref = _ref(4 * N)
    sos = _closure(120.0)
    frozen = _track(AtsCompensator(c0, dataclasses.replace(SETTINGS, rate=0.0), DT), ref, sos)
    ats = AtsCompensator(c0, SETTINGS, DT)
    adapted = _track(ats, ref, sos)
    last = slice(-N, None)

    def j2(y: np.ndarray) -> float:
        return float(np.std(y[last] - ref[last]) / np.std(ref[last]))

    assert ats.updates > 100
    assert 1.5 < ats.ratio[1] < 3.0, ats.state()  # the lead time grows about 250/120
    assert j2(adapted) < 0.2 * j2(frozen), (j2(adapted), j2(frozen))


def test_ats_coefficients_stay_in_their_bounds_and_rate_whatever_the_plant_does() -> None:
    wc = 2.0 * math.pi * 250.0
    c0 = fit_inverse(np.zeros(0), np.full(4, -wc), wc**4, 20.0)
    ats = AtsCompensator(c0, SETTINGS, DT)
    ref = _ref(2 * N)
    history = []
    y1 = 0.0
    for r in ref:  # an inverted plant: no positive coefficients explain it
        u = ats.command(float(r))
        ats.observe(u, -y1, False)
        y1 = u
        history.append(ats.ratio.copy())
    h = np.array(history)
    assert ats.updates > 0
    assert np.all(h >= SETTINGS.min_ratio - 1e-12) and np.all(h <= SETTINGS.max_ratio + 1e-12)
    assert np.max(np.abs(np.diff(h, axis=0))) <= SETTINGS.rate * SETTINGS.update + 1e-12


def test_ats_does_not_update_without_motion_or_while_saturated() -> None:
    wc = 2.0 * math.pi * 250.0
    c0 = fit_inverse(np.zeros(0), np.full(4, -wc), wc**4, 20.0)
    still = AtsCompensator(c0, SETTINGS, DT)
    for _ in range(N):
        still.observe(still.command(0.0), 0.0, False)
    saturated = AtsCompensator(c0, SETTINGS, DT)
    for r in _ref():
        saturated.observe(saturated.command(float(r)), float(r), True)
    assert still.updates == 0 and saturated.updates == 0
    assert saturated.state()['rows'] == 0


def test_a_new_ats_fit_is_ramped_into_the_command_over_one_update_period() -> None:
    wc = 2.0 * math.pi * 250.0
    c0 = fit_inverse(np.zeros(0), np.full(4, -wc), wc**4, 20.0)
    ats = AtsCompensator(c0, SETTINGS, DT)
    sos = _closure(120.0)
    zi = np.zeros((sos.shape[0], 2))
    applied, fitted, y = [], [], 0.0
    for r in _ref(2 * N):
        u = ats.command(float(r))
        applied.append(ats.applied.copy())
        fitted.append(ats.coefficients.as_array())
        ats.observe(u, y, False)
        out, zi = sig.sosfilt(sos, [u], zi=zi)
        y = float(out[0])
    a, f = np.array(applied), np.array(fitted)
    assert ats.updates > 100
    every = ats.every
    # The command never jumps to a fit: it moves 1/every of the way per step ...
    step = np.max(np.abs(np.diff(a, axis=0)) / ats.initial.as_array(), axis=0)
    assert np.all(step <= SETTINGS.rate * SETTINGS.update / every + 1e-12), step
    # ... and lands on it exactly one update period after the fit (made after step k's command).
    fits = [k - 1 for k in range(1, len(f)) if not np.array_equal(f[k], f[k - 1])]
    assert fits
    for k in fits[:-1]:
        assert not np.array_equal(a[k + every - 1], f[k + every]), k
        assert np.array_equal(a[k + every], f[k + every]), k


@pytest.mark.slow
def test_adaptive_on_the_model_following_base_beats_that_design_at_its_own_design_point_across_the_sweep() -> None:
    # lazy: the engine lives in rrsa_hil (above this package); only this test needs it
    from rrsa_hil.config.scenario import load
    from rrsa_hil.sim.engine import run

    def j2(kind: str, bench: float) -> tuple[float, float]:
        over = {'duration': 10.0, 'compensator.kind': kind, 'compensator.base_design': 'model_following',
                'bench_plant.damping': bench}  # fmt: skip
        m = run(load('iso_b_70', over)).metrics
        return m['tracking_error_nrms'], m['kollmorgen_saturation_fraction']

    design_point, _ = j2('model_following', 0.0)
    # Measured: model following at 0 Ns/m 2.2 %; adaptive 0.44 / 0.65 / 1.19 % at 0 / 2500 / 5000 Ns/m,
    # current saturated <= 0.03 % of the steps (with the fit stepped in: 1.95-2.96 %, 1-2 % saturated).
    for bench in (0.0, 2500.0, 5000.0):
        got, saturated = j2('adaptive', bench)
        assert got < 0.7 * design_point, (bench, got, design_point)
        assert saturated < 0.002, (bench, saturated)


def _write(path: Path, text: str) -> str:
    path.write_text(text)
    return str(path)


def test_design_model_designs_on_the_calibration_the_file_gives(tmp_path: Path) -> None:
    jm = BenchParams().motor_inertia * 1.3
    f = _write(
        tmp_path / 'bench.yaml', f'bench_plant:\n  ros__parameters:\n    motor_inertia: {jm!r}\nquarter_car:\n  tau_qc: 0.1\n'
    )
    p = ControllerParams(design_model=f)
    ctrl = KollmorgenController(p, None, DT)
    assert ctrl.bench.motor_inertia == jm
    nominal = KollmorgenController(ControllerParams(), None, DT)
    assert nominal.design.reference is not None and ctrl.design.reference is not None
    assert not np.allclose(ctrl.design.reference.dc_gain(), 0.0)
    assert not np.array_equal(ctrl.design.reference.a, nominal.design.reference.a)
    short = _write(tmp_path / 'short.yaml', f'bench_plant:\n  motor_inertia: {jm!r}\n')
    assert KollmorgenController(ControllerParams(design_model=short), None, DT).bench.motor_inertia == jm


@pytest.mark.parametrize(
    ('text', 'match'),
    [
        (None, r'compensator\.design_model.*not found'),
        ('bench_plant: [1, 2\n', r'compensator\.design_model.*not valid YAML'),
        ('quarter_car:\n  tau_qc: 0.1\n', r'compensator\.design_model.*no bench_plant section'),
        ('bench_plant:\n  motor_inertai: 1.0\n', r'compensator\.design_model.*motor_inertai.*unknown'),
        ('bench_plant:\n  motor_inertia: -1.0\n', r'compensator\.design_model.*motor_inertia'),
    ],
)
def test_a_bad_design_model_file_is_refused_naming_the_parameter(tmp_path: Path, text: str | None, match: str) -> None:
    path = tmp_path / 'x.yaml'
    if text is not None:
        path.write_text(text)
    with pytest.raises(CompensatorParameterError, match=match):
        ControllerParams(design_model=str(path))


def test_designing_on_the_benchs_calibration_restores_the_tracking(tmp_path: Path) -> None:
    # lazy: the engine lives in rrsa_hil (above this package); only this test needs it
    from rrsa_hil.config.scenario import load
    from rrsa_hil.sim.engine import run

    b = BenchParams()
    pert = {'motor_inertia': b.motor_inertia * 1.3, 'oil_volume': b.oil_volume * 2.5, 'piston_viscous': b.piston_viscous * 0.7}
    f = _write(tmp_path / 'bench.yaml', 'bench_plant:\n' + ''.join(f'  {k}: {v!r}\n' for k, v in pert.items()))
    over = {f'bench_plant.{k}': v for k, v in pert.items()}
    j2 = {}
    for dm in ('', f):
        r = run(load('iso_b_70', {'duration': 5.0, 'compensator.kind': 'inverse', 'compensator.design_model': dm, **over}))
        j2[dm] = r.metrics['tracking_error_nrms']
    # Measured: 10.65 % designed on the nominal bench, 4.80 % on the bench's own calibration.
    assert j2[f] < 0.5 * j2[''], j2


def test_runtime_changes_of_schedule_replay_and_ats_band_take_effect() -> None:
    ctrl = KollmorgenController(ControllerParams(kind='scheduled', schedule_replay=0.01), None, DT)
    ctrl.set_params(ctrl.params.replace(schedule_replay=0.5))
    assert ctrl._history.maxlen == 2000
    ada = KollmorgenController(ControllerParams(kind='adaptive'), None, DT)
    assert ada.ats is not None
    a1 = ada.ats.initial.a1
    ada.set_params(ada.params.replace(ats_band=5.0))
    assert ada.ats is not None and ada.ats.initial.a1 != a1


def test_a_relative_design_model_is_taken_from_where_the_run_starts(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # lazy: the run configuration lives in rrsa_hil (above this package)
    from rrsa_hil.config.run import build_config

    _write(tmp_path / 'cal.yaml', 'bench_plant:\n  motor_inertia: 0.001\n')
    monkeypatch.chdir(tmp_path)
    cfg = build_config({'compensator.design_model': 'cal.yaml'})
    assert cfg.controller.design_model == str(tmp_path / 'cal.yaml')
