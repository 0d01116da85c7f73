"""Tests of the 2-DOF quarter car (rrsa_qcm.quarter_car) against analytic values."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
import scipy.signal
from numpy.testing import assert_allclose

from rrsa_qcm.errors import QcmParameterError
from rrsa_qcm.quarter_car import (
    PRESETS,
    G,
    QuarterCar,
    QuarterCarParams,
    continuous_model,
    natural_frequencies,
    preset,
)

DT = 1.0 / 4000.0


def _undamped_frequencies_hz(p: QuarterCarParams) -> np.ndarray:
    """Independent route: generalised eigenproblem K phi = w^2 M phi of the 2-DOF system."""
    ms, mu, ks, kt = p.sprung_mass, p.unsprung_mass, p.spring_stiffness, p.tyre_stiffness
    m = np.diag([ms, mu])
    k = np.array([[ks, -ks], [-ks, ks + kt]])
    w2 = scipy.linalg.eigh(k, m, eigvals_only=True)
    return np.sqrt(np.sort(w2)) / (2.0 * math.pi)


def _run(qc: QuarterCar, n: int, zr: float = 0.0, w: float = 0.0, force: float = 0.0) -> list:
    return [qc.step(zr, w, force) for _ in range(n)]


# --- natural frequencies ----------------------------------------------------------------


def test_jeep_body_mode_is_1_13_hz_and_wheel_hop_is_12_49_hz() -> None:
    nf = natural_frequencies(preset('jeep'))
    assert_allclose([nf.body_hz, nf.wheel_hz], [1.13, 12.49], rtol=0.01)


def test_jeep_with_a_320_kg_unsprung_mass_has_modes_at_1_13_and_4_43_hz() -> None:
    nf = natural_frequencies(preset('jeep').replace(unsprung_mass=320.0))
    assert_allclose([nf.body_hz, nf.wheel_hz], [1.13, 4.43], rtol=0.01)


@pytest.mark.parametrize('vehicle', ['jeep', 'stelvio'])
def test_natural_frequencies_solve_the_characteristic_equation(vehicle: str) -> None:
    p = preset(vehicle)
    nf = natural_frequencies(p)
    assert_allclose([nf.body_hz, nf.wheel_hz], _undamped_frequencies_hz(p), rtol=1e-9)


def test_stelvio_frequencies_match_the_closed_form_roots() -> None:
    # ms mu w^4 - (kt ms + ks (ms + mu)) w^2 + ks kt = 0 with the Stelvio values of docs/modelling.md.
    ms, mu, ks, kt = 521.75, 55.0, 43900.0, 255e3
    b = kt * ms + ks * (ms + mu)
    disc = math.sqrt(b * b - 4.0 * ms * mu * ks * kt)
    w_lo = math.sqrt((b - disc) / (2.0 * ms * mu))
    w_hi = math.sqrt((b + disc) / (2.0 * ms * mu))
    nf = natural_frequencies(preset('stelvio'))
    assert_allclose([nf.body_hz, nf.wheel_hz], [w_lo / (2 * math.pi), w_hi / (2 * math.pi)], rtol=1e-9)
    # Sanity of the closed form itself: a ~1.4 Hz body and a ~11.5 Hz wheel.
    assert 1.3 < nf.body_hz < 1.5
    assert 11.0 < nf.wheel_hz < 12.0


def test_discrete_undamped_jeep_oscillates_exactly_at_the_natural_frequencies() -> None:
    # ZOH maps the continuous poles exactly: angle(z) / (2 pi dt) are the natural frequencies.
    qc = QuarterCar(preset('jeep'), DT)
    ad = qc._contact.a[:4, :4]  # the road height (5th state) is an input integrator
    z = np.linalg.eigvals(ad)
    f = np.sort(np.abs(np.angle(z)))[::2] / (2.0 * math.pi * DT)
    nf = natural_frequencies(preset('jeep'))
    assert_allclose(f, [nf.body_hz, nf.wheel_hz], rtol=1e-9)
    assert_allclose(np.abs(z), 1.0, atol=1e-12)  # undamped: on the unit circle


# --- static deflection ------------------------------------------------------------------


def test_a_constant_damper_force_deflects_the_suspension_by_f_over_ks() -> None:
    # F acts on the sprung mass (+F up) and on the unsprung mass (-F): an internal force pair.
    # Static balance: ks (zs - zu) = F on the body; on the wheel ks (zs - zu) - F - kt zu = 0,
    # so zu = 0 (the tyre load does not change) and zs = F / ks.
    p = preset('jeep').replace(passive_damping=3000.0, tyre_damping=50.0)
    qc = QuarterCar(p, DT)
    force = 800.0
    _run(qc, 8 * 4000, force=force)
    s = qc.step(0.0, 0.0, force)
    assert_allclose(s.deflection, force / p.spring_stiffness, rtol=1e-7)
    assert_allclose(s.zu, 0.0, atol=1e-10)
    assert_allclose(s.tyre_force, p.static_load, rtol=1e-9)
    assert_allclose([s.vs, s.vu, s.acc_s, s.acc_u], 0.0, atol=1e-8)


def test_a_raised_road_lifts_both_masses_by_the_same_height_at_the_static_wheel_load() -> None:
    p = preset('stelvio').replace(passive_damping=3000.0)
    qc = QuarterCar(p, DT)
    h = 0.02
    qc.step(0.0, h / DT, 0.0)  # a one-sample ramp up to h, then a level road
    _run(qc, 8 * 4000, zr=h)
    s = qc.step(h, 0.0, 0.0)
    assert_allclose([s.zs, s.zu], [h, h], rtol=1e-7)
    assert_allclose(s.tyre_force, p.static_load, rtol=1e-7)


# --- exact discretisation ---------------------------------------------------------------


def test_discrete_free_response_equals_the_continuous_matrix_exponential() -> None:
    p = preset('jeep').replace(passive_damping=500.0, tyre_damping=10.0)
    a, _ = continuous_model(p, contact=True)
    x0 = np.array([0.01, -0.05, -0.002, 0.08, 0.0])
    qc = QuarterCar(p, DT)
    qc.reset(list(x0))
    n = 2000
    disc = np.empty((n, 5))
    for k in range(n):
        disc[k] = qc.x
        s = qc.step(0.0, 0.0, 0.0)
        assert s.tyre_force > 0.0  # stays in contact: one linear model throughout
    cont = np.array([scipy.linalg.expm(a * k * DT) @ x0 for k in range(n)])
    scale = np.max(np.abs(cont), axis=0)
    scale[4] = 1.0
    assert_allclose(disc, cont, rtol=0.0, atol=1e-9 * scale.max())
    assert_allclose(disc[:, :4] / scale[:4], cont[:, :4] / scale[:4], rtol=0.0, atol=1e-9)


def test_discrete_forced_response_equals_lsim_with_zero_order_hold_inputs() -> None:
    p = preset('stelvio')
    a, b = continuous_model(p, contact=True)
    rng = np.random.default_rng(7)
    n = 3000
    w = rng.normal(0.0, 0.05, n)  # road velocity, m/s, held over each step
    f = rng.normal(0.0, 300.0, n)  # damper force, N, held over each step
    zr = np.concatenate([[0.0], np.cumsum(w * DT)])
    qc = QuarterCar(p, DT)
    disc = np.empty((n, 5))
    for k in range(n):
        disc[k] = qc.x
        s = qc.step(zr[k], w[k], f[k])
        assert s.tyre_force > 0.0
    sys = scipy.signal.StateSpace(a, b[:, :2], np.eye(5), np.zeros((5, 2)))
    _, y, _ = scipy.signal.lsim(sys, np.column_stack([w, f]), np.arange(n) * DT, interp=False)
    scale = np.max(np.abs(y), axis=0)
    assert_allclose(disc / scale, y / scale, rtol=0.0, atol=1e-9)


def test_step_reports_accelerations_from_the_equations_of_motion() -> None:
    p = preset('stelvio').replace(passive_damping=700.0)
    qc = QuarterCar(p, DT)
    x0 = [0.01, 0.2, -0.003, -0.4, 0.001]
    qc.reset(x0)
    zr, w, force = 0.001, 0.3, 250.0
    s = qc.step(zr, w, force)
    zs, vs, zu, vu, _ = x0
    susp = p.spring_stiffness * (zs - zu) + p.passive_damping * (vs - vu)
    ft = p.static_load + p.tyre_stiffness * (zr - zu) + p.tyre_damping * (w - vu)
    assert_allclose(s.acc_s, (-susp + force) / p.sprung_mass, rtol=1e-12)
    assert_allclose(s.acc_u, (susp - force + ft - p.static_load) / p.unsprung_mass, rtol=1e-12)
    assert_allclose(s.tyre_force, ft, rtol=1e-12)
    assert_allclose([s.v_rel, s.deflection], [vs - vu, zs - zu], rtol=1e-12)
    assert_allclose(qc.theta_ref, (qc.x[0] - qc.x[2]) / p.tau_qc, rtol=1e-12)


# --- tyre lift-off ----------------------------------------------------------------------


def test_a_road_dropped_away_by_0_2_m_lifts_the_wheel_off_then_it_lands_again() -> None:
    p = preset('jeep').replace(passive_damping=2000.0)
    qc = QuarterCar(p, DT)
    drop, force = -0.2, 300.0
    lifted = _run(qc, 40, zr=drop, force=force)  # the first 10 ms: the wheel falls
    for s in lifted:
        assert s.tyre_force == 0.0
        susp = p.spring_stiffness * (s.zs - s.zu) + p.passive_damping * (s.vs - s.vu)
        # No road force: mu zu'' = ks (zs - zu) + cs (zs' - zu') - F - Fz0.
        assert_allclose(s.acc_u, (susp - force - p.static_load) / p.unsprung_mass, rtol=1e-12)
    first = lifted[0]
    assert_allclose(first.acc_u, -(p.static_load + force) / p.unsprung_mass, rtol=1e-12)
    assert_allclose(first.acc_u, -G * (p.sprung_mass + p.unsprung_mass + force / G) / p.unsprung_mass, rtol=1e-12)
    # The fall follows the lifted (no-tyre) continuous model exactly: x(t) = expm over the
    # augmented system with the constant input [w, F, 1] (the 1 carries -Fz0).
    a_l, b_l = continuous_model(p, contact=False)
    aug = np.zeros((6, 6))
    aug[:5, :5] = a_l
    aug[:5, 5] = b_l @ np.array([0.0, force, 1.0])
    x_t = scipy.linalg.expm(aug * 40 * DT) @ np.array([0.0, 0.0, 0.0, 0.0, drop, 1.0])
    assert_allclose(qc.x[:4], x_t[:4], rtol=1e-9, atol=1e-12)
    assert qc.x[2] < -0.005  # it fell 5 mm in 10 ms
    # The wheel lands on the lowered road and everything settles on it, back in contact.
    later = _run(qc, 12 * 4000, zr=drop, force=0.0)
    ft = np.array([s.tyre_force for s in later])
    landed = int(np.argmax(ft > 0.0))
    assert 0 < landed < 4000
    assert np.all(ft[-4000:] > 0.0)
    s = later[-1]
    assert_allclose([s.zs, s.zu], [drop, drop], rtol=1e-6)
    assert_allclose(s.tyre_force, p.static_load, rtol=1e-6)


def test_contact_resumes_with_the_linear_tyre_force_when_the_road_comes_back() -> None:
    p = preset('jeep').replace(tyre_damping=10.0)
    qc = QuarterCar(p, DT)
    _run(qc, 20, zr=-0.2)
    zu, vu = qc.x[2], qc.x[3]
    s = qc.step(0.0, 0.0, 0.0)
    expected = p.static_load + p.tyre_stiffness * (0.0 - zu) + p.tyre_damping * (0.0 - vu)
    assert expected > p.static_load  # the wheel is below the road: the tyre is compressed
    assert_allclose(s.tyre_force, expected, rtol=1e-12)


def test_batched_steps_resolve_lift_off_per_configuration() -> None:
    p = preset('jeep')
    single = [QuarterCar(p, DT) for _ in range(2)]
    batch = QuarterCar(p, DT)
    batch.reset([np.zeros(2) for _ in range(5)])
    roads = np.array([0.0, -0.2])
    for _ in range(30):
        sb = batch.step(roads, np.zeros(2), np.zeros(2))
        ss = [qc.step(float(r), 0.0, 0.0) for qc, r in zip(single, roads)]
    assert sb.tyre_force[1] == 0.0 and sb.tyre_force[0] > 0.0
    assert_allclose(sb.zu, [s.zu for s in ss], rtol=1e-12, atol=1e-15)
    assert_allclose(sb.acc_u, [s.acc_u for s in ss], rtol=1e-12, atol=1e-12)


# --- presets and parameters -------------------------------------------------------------


def test_jeep_preset_holds_the_hil_study_values() -> None:
    p = preset('jeep')
    assert p == QuarterCarParams()
    assert (
        p.sprung_mass,
        p.unsprung_mass,
        p.spring_stiffness,
        p.passive_damping,
        p.tyre_stiffness,
        p.tyre_damping,
        p.tau_qc,
    ) == (416.5, 40.0, 23256.0, 0.0, 223e3, 0.0, 0.115)
    assert_allclose(p.static_load, (416.5 + 40.0) * 9.81, rtol=1e-12)


def test_stelvio_preset_holds_the_control_strategy_study_values() -> None:
    p = preset('stelvio')
    assert (
        p.sprung_mass,
        p.unsprung_mass,
        p.spring_stiffness,
        p.passive_damping,
        p.tyre_stiffness,
        p.tyre_damping,
        p.tau_qc,
    ) == (521.75, 55.0, 43900.0, 0.0, 255e3, 50.0, 0.115)
    assert set(PRESETS) == {'jeep', 'stelvio'}


def test_an_unknown_vehicle_is_refused_naming_the_choices() -> None:
    with pytest.raises(QcmParameterError, match=r'invalid parameter vehicle: must be one of jeep, stelvio'):
        preset('fiat')


@pytest.mark.parametrize(
    ('field', 'value', 'reason'),
    [
        ('unsprung_mass', 0.0, 'must be >= 1'),
        ('unsprung_mass', -40.0, 'must be >= 1'),
        ('unsprung_mass', float('nan'), 'must be finite'),
        ('unsprung_mass', 'heavy', 'expected a number'),
        ('unsprung_mass', True, 'expected a number'),
        ('sprung_mass', float('inf'), 'must be finite'),
        ('spring_stiffness', -1.0, 'must be >= 0'),
        ('tyre_stiffness', 2e8, 'must be <= 1e\\+08'),
        ('tau_qc', 1e-4, 'must be > 0.0001'),
    ],
)
def test_invalid_quarter_car_parameters_are_refused_naming_the_field(field: str, value: object, reason: str) -> None:
    with pytest.raises(QcmParameterError, match=rf'quarter_car\.{field}: {reason}'):
        QuarterCarParams(**{field: value})


def test_replace_refuses_an_unknown_quarter_car_parameter() -> None:
    with pytest.raises(QcmParameterError, match=r'quarter_car\.wheel_mass: unknown parameter'):
        preset('jeep').replace(wheel_mass=40.0)


def test_replace_validates_the_new_value() -> None:
    with pytest.raises(QcmParameterError, match=r'quarter_car\.unsprung_mass'):
        preset('jeep').replace(unsprung_mass=0.5)
