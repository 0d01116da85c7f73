"""Tests of the hydraulic bench plant (rrsa_bench_sim.bench) and the closed-loop bench (PID + plant)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal
from numpy.testing import assert_allclose

from rrsa_bench_sim.bench import (
    OUTPUTS,
    BenchParams,
    BenchPlant,
    discrete_model,
    linear_model,
)
from rrsa_bench_sim.errors import BenchSimParameterError
from rrsa_compensator.controller import (
    ControllerParams,
    closed_loop_bench_zpk,
    frequency_response,
    plant_zpk,
)

DT = 1.0 / 4000.0
DEG = 180.0 / math.pi

# docs/modelling.md with the documented reading of the garbled units (Jm 4e-4, Ap 9.2e-4).
KT, CG, DG, JM = 0.92, 0.01, 3.3617e-7, 4e-4
AP, BETA, VOL = 9.2e-4, 1.4e9, 1e-4
MP, CP, MEQ, CEQ = 12.76, 1000.0, 5.58, 250.0
TAU_BENCH, TAU_QC, KT_RRSA, TAU_GB = 0.125, 0.115, 0.0493, 87.35


def _hand_model(c: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) written from the equations of docs/modelling.md, outputs in OUTPUTS order."""
    m = MP + MEQ
    cr = c * (TAU_QC / TAU_BENCH) ** 2
    k_oil = BETA / VOL
    a = np.array(
        [
            [-CG / JM, -DG / JM, 0.0, 0.0],  # Jm w' = Kt i - cg w - Dg p
            [k_oil * DG, 0.0, 0.0, -k_oil * AP],  # p' = beta/V (Dg w - Ap v)
            [0.0, 0.0, 0.0, 1.0],
            [0.0, AP / m, 0.0, -(CP + CEQ + cr) / m],  # m v' = Ap p - (cp + ceq) v - F_rrsa
        ]
    )
    b = np.array([[KT / JM], [0.0], [0.0], [0.0]])
    acc = a[3]
    cmat = np.array(
        [
            [0.0, 0.0, 1.0 / TAU_BENCH, 0.0],
            [0.0, 0.0, 0.0, 1.0 / TAU_BENCH],
            MEQ * acc + np.array([0.0, 0.0, 0.0, CEQ + cr]),  # F_lc = meq a + ceq v + F_rrsa
            [0.0, 0.0, 0.0, cr],
            [0.0, 0.0, 0.0, c * TAU_QC**2 / (KT_RRSA * TAU_BENCH * TAU_GB)],
        ]
    )
    return a, b, cmat


def plant_response(bench: BenchParams, f_hz: np.ndarray) -> np.ndarray:
    """theta_out / current of the hand-written model, C (jw I - A)^-1 B (no polynomial route)."""
    a, b, c = _hand_model(bench.damping)
    s = 2j * math.pi * np.asarray(f_hz)
    x = np.linalg.solve(s[:, None, None] * np.eye(4)[None] - a[None], np.broadcast_to(b, (len(s), 4, 1)))
    return (c[0] @ x)[:, 0]


def _outputs(plant: BenchPlant) -> list[float]:
    o = plant.output()
    return [o.theta_out, o.omega_out, o.load_cell, o.rrsa_force, o.rrsa_current]


def _drive(plant: BenchPlant, current: np.ndarray) -> np.ndarray:
    ys = np.empty((len(current), 5))
    for k, i in enumerate(current):
        ys[k] = _outputs(plant)
        plant.advance(float(i))
    return ys


def _independent_closed_loop(f_hz: np.ndarray, bench: BenchParams) -> np.ndarray:
    """T = L / (1 + L), L = PID (error in deg) x plant, from the state-space plant."""
    s = 2j * math.pi * f_hz
    pid = (3.0 + 0.1 / s + 0.03 * 600.0 * s / (s + 600.0)) * DEG
    loop = pid * plant_response(bench, f_hz)
    return loop / (1.0 + loop)


# --- closed-loop bench ------------------------------------------------------------------


@pytest.fixture(scope='module')
def bench_t() -> tuple[np.ndarray, np.ndarray, float]:
    return closed_loop_bench_zpk(ControllerParams(), BenchParams(damping=0.0))


def test_closed_loop_bench_zpk_equals_pid_and_plant_in_feedback(bench_t: tuple) -> None:
    f = np.logspace(-1, 3, 300)
    assert_allclose(frequency_response(*bench_t, f), _independent_closed_loop(f, BenchParams(damping=0.0)), rtol=1e-6)


def test_closed_loop_bench_has_a_minus_3_db_bandwidth_between_6_and_9_hz(bench_t: tuple) -> None:
    f = np.linspace(0.05, 40.0, 40000)
    mag = np.abs(frequency_response(*bench_t, f))
    bandwidth = f[np.argmax(mag < 1.0 / math.sqrt(2.0))]
    assert 6.0 < bandwidth < 9.0
    assert np.all(mag[f < 5.0] > 1.0 / math.sqrt(2.0))


def test_closed_loop_bench_lags_between_105_and_125_degrees_at_the_wheel_hop(bench_t: tuple) -> None:
    f = np.linspace(0.01, 12.5, 5000)
    phase = np.degrees(np.unwrap(np.angle(frequency_response(*bench_t, f))))
    assert -125.0 <= phase[-1] <= -105.0


def test_closed_loop_bench_has_unit_dc_gain(bench_t: tuple) -> None:
    h0 = frequency_response(*bench_t, np.array([0.0]))[0]
    assert_allclose(h0, 1.0, atol=1e-6)
    assert_allclose(abs(frequency_response(*bench_t, np.array([1e-4]))[0]), 1.0, atol=1e-6)


def test_closed_loop_bench_is_minimum_phase_with_relative_degree_4(bench_t: tuple) -> None:
    z, p, _ = bench_t
    assert len(p) - len(z) == 4
    assert np.all(z.real < 0.0)
    assert np.all(p.real < 0.0)


@pytest.mark.parametrize('damping', [0.0, 1000.0, 3000.0])
def test_plant_has_relative_degree_4_no_zeros_and_a_pole_at_the_origin(damping: float) -> None:
    bench = BenchParams(damping=damping)
    z, p, k = plant_zpk(bench)
    assert len(z) == 0 and len(p) == 4
    assert np.min(np.abs(p)) < 1e-9  # the piston position integrates its speed
    assert np.sum(np.abs(p) < 1e-9) == 1
    assert np.all(p[np.abs(p) >= 1e-9].real < 0.0)
    f = np.logspace(-1, 3, 100)
    assert_allclose(frequency_response(z, p, k, f), plant_response(bench, f), rtol=1e-6)
    # Gain K of K / (s (s - p1)(s - p2)(s - p3)): Kt Dg beta/V Ap / (Jm m tau_bench).
    assert_allclose(k, KT * DG * BETA / VOL * AP / (JM * (MP + MEQ) * TAU_BENCH), rtol=1e-12)


# --- the plant model --------------------------------------------------------------------


def test_linear_model_matches_the_equations_written_by_hand() -> None:
    a, b, c, d = linear_model(BenchParams(damping=1700.0))
    ha, hb, hc = _hand_model(1700.0)
    assert_allclose(a, ha, rtol=1e-12)
    assert_allclose(b, hb, rtol=1e-12)
    assert_allclose(c, hc, rtol=1e-12)
    assert not d.any()


def test_mppm_damping_law_and_load_cell_follow_the_state() -> None:
    c = 1500.0
    plant = BenchPlant(BenchParams(damping=c), DT)
    rng = np.random.default_rng(3)
    _drive(plant, rng.uniform(-20.0, 20.0, 400))
    _, p, x, v = plant.state
    assert abs(v) > 1e-3  # the piston moves: the check is not on zeros
    o = plant.output()
    f_rrsa = c * (TAU_QC / TAU_BENCH) ** 2 * v
    i_rrsa = c * TAU_QC**2 / (KT_RRSA * TAU_BENCH * TAU_GB) * v
    acc = (AP * p - (CP + CEQ) * v - f_rrsa) / (MP + MEQ)
    assert_allclose(o.rrsa_current, i_rrsa, rtol=1e-12)
    assert_allclose(o.rrsa_force, f_rrsa, rtol=1e-12)
    assert_allclose(o.rrsa_torque, TAU_GB * KT_RRSA * i_rrsa, rtol=1e-12)  # T = tau_gb kT i
    assert_allclose(o.rrsa_force, o.rrsa_torque / TAU_BENCH, rtol=1e-12)  # F = T / tau_bench
    assert_allclose(o.load_cell, MEQ * acc + CEQ * v + f_rrsa, rtol=1e-9)
    assert_allclose([o.theta_out, o.omega_out], [x / TAU_BENCH, v / TAU_BENCH], rtol=1e-12)
    assert_allclose([o.piston, o.piston_speed], [x, v], rtol=1e-12)


def test_damping_gains_are_the_spec_law() -> None:
    p = BenchParams(damping=2000.0)
    assert_allclose(p.damping_gain, 2000.0 * (0.115 / 0.125) ** 2, rtol=1e-12)
    assert_allclose(p.current_gain, 2000.0 * 0.115**2 / (0.0493 * 0.125 * 87.35), rtol=1e-12)
    assert_allclose(p.moving_mass, 12.76 + 5.58, rtol=1e-12)


def test_exact_plant_equals_continuous_lsim_with_held_current() -> None:
    c = 1000.0
    plant = BenchPlant(BenchParams(damping=c), DT)
    current = np.random.default_rng(11).uniform(-30.0, 30.0, 3000)
    ys = _drive(plant, current)
    a, b, cmat = _hand_model(c)
    sys = scipy.signal.StateSpace(a, b, cmat, np.zeros((5, 1)))
    _, yl, _ = scipy.signal.lsim(sys, current, np.arange(len(current)) * DT, interp=False)
    scale = np.max(np.abs(yl), axis=0)
    assert_allclose(ys / scale, yl / scale, rtol=0.0, atol=1e-9)


def _euler_error(dt: float, t_end: float = 0.05) -> float:
    """|theta_out(t_end)| error of forward Euler vs the exact plant for a 1 A current step."""
    n = round(t_end / dt)
    exact = BenchPlant(BenchParams(damping=1000.0), dt)
    euler = BenchPlant(BenchParams(damping=1000.0, integration='euler'), dt)
    ye = _drive(exact, np.ones(n))[-1, 0]
    yf = _drive(euler, np.ones(n))[-1, 0]
    return abs(yf - ye) / abs(ye)


def test_euler_integration_differs_at_the_loop_rate_and_converges_to_the_exact_plant() -> None:
    e_loop, e_10, e_100 = _euler_error(DT), _euler_error(DT / 10), _euler_error(DT / 100)
    assert e_loop > 1e-3  # forward Euler at 4 kHz is visibly off (the 128 Hz oil mode)
    assert e_10 < e_loop / 5.0
    assert e_100 < e_10 / 5.0  # first order: about 10x per decade of step size
    assert e_100 < 1e-3


def test_euler_discretisation_is_i_plus_a_dt() -> None:
    p = BenchParams(damping=500.0, integration='euler')
    a, b, _, _ = linear_model(p)
    lti = discrete_model(p, DT)
    assert_allclose(lti.a, np.eye(4) + a * DT, rtol=1e-15)
    assert_allclose(lti.b, b * DT, rtol=1e-15)


def test_set_params_with_a_new_damping_keeps_the_state_and_uses_the_new_law() -> None:
    plant = BenchPlant(BenchParams(damping=1000.0), DT)
    _drive(plant, np.full(300, 10.0))
    before = plant.state
    new = plant.params.replace(damping=3000.0)
    plant.set_params(new)
    assert plant.state == before
    v = before[3]
    o = plant.output()
    assert_allclose(o.rrsa_force, 3000.0 * (TAU_QC / TAU_BENCH) ** 2 * v, rtol=1e-12)
    plant.advance(10.0)
    lti = discrete_model(new, DT)
    expected = lti.a @ np.array(before) + lti.b[:, 0] * 10.0
    assert_allclose(plant.state, expected, rtol=1e-12)
    assert plant.params.damping == 3000.0


# --- sensor noise -----------------------------------------------------------------------


def _noise(seed: int, n: int = 20000) -> np.ndarray:
    plant = BenchPlant(BenchParams(damping=1000.0, load_cell_noise=250.0, position_noise=1.5e-3, noise_seed=seed), DT)
    return _drive(plant, np.zeros(n))  # at rest: the readings are the noise alone


def test_sensor_noise_is_uniform_within_the_stated_bounds() -> None:
    ys = _noise(5)
    lc, pos = ys[:, 2], ys[:, 0] * TAU_BENCH
    assert np.all(np.abs(lc) <= 250.0) and np.all(np.abs(pos) <= 1.5e-3)
    assert lc.max() > 245.0 and lc.min() < -245.0
    assert pos.max() > 1.47e-3 and pos.min() < -1.47e-3
    # Uniform on [-a, a]: standard deviation a / sqrt(3), mean 0.
    assert_allclose([lc.std(), pos.std()], [250.0 / math.sqrt(3), 1.5e-3 / math.sqrt(3)], rtol=0.03)
    assert abs(lc.mean()) < 5.0
    assert not ys[:, 1].any() and not ys[:, 3].any()  # speed and RRSA force are noise-free


def test_the_same_noise_seed_reproduces_the_noise_and_another_seed_does_not() -> None:
    a, b, c = _noise(5, 2000), _noise(5, 2000), _noise(6, 2000)
    assert np.array_equal(a, b)
    assert not np.allclose(a[:, 2], c[:, 2])


def test_noise_is_drawn_once_per_step_and_restarts_on_reset() -> None:
    plant = BenchPlant(BenchParams(load_cell_noise=250.0, noise_seed=9), DT)
    first = plant.output().load_cell
    assert plant.output().load_cell == first
    plant.advance(0.0)
    second = plant.output().load_cell
    assert second != first
    plant.reset()
    assert plant.output().load_cell == first


def test_no_noise_by_default() -> None:
    ys = _drive(BenchPlant(BenchParams(), DT), np.zeros(100))
    assert not ys.any()


# --- parameters -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ('value', 'reason'),
    [
        (-1.0, 'must be >= 0'),
        (float('nan'), 'must be finite'),
        ('abc', 'expected a number'),
        (3e4, 'must be <= 20000'),
    ],
)
def test_invalid_damping_is_refused_naming_bench_plant_damping(value: object, reason: str) -> None:
    with pytest.raises(BenchSimParameterError, match=rf'invalid parameter bench_plant\.damping: {reason}'):
        BenchParams(damping=value)


def test_invalid_noise_and_integration_are_refused_naming_the_field() -> None:
    with pytest.raises(BenchSimParameterError, match=r'bench_plant\.load_cell_noise: must be >= 0'):
        BenchParams(load_cell_noise=-1.0)
    with pytest.raises(BenchSimParameterError, match=r'bench_plant\.integration: must be one of exact, tustin, euler'):
        BenchParams(integration='rk4')


def test_outputs_are_named_in_row_order() -> None:
    assert OUTPUTS == ('theta_out', 'omega_out', 'load_cell', 'rrsa_force', 'rrsa_current')


@pytest.mark.filterwarnings('ignore::scipy.signal.BadCoefficients')  # freqresp goes through a tf
@pytest.mark.parametrize('output', OUTPUTS)
def test_plant_frequency_response_matches_the_state_space_of_each_output(output: str) -> None:
    from rrsa_bench_sim.bench import frequency_response as bench_response

    bench = BenchParams(damping=1200.0)
    a, b, c = _hand_model(bench.damping)
    f = np.logspace(-1, 3, 120)
    s = 2j * math.pi * f
    x = np.linalg.solve(s[:, None, None] * np.eye(4)[None] - a[None], np.broadcast_to(b, (len(s), 4, 1)))
    expected = (c[OUTPUTS.index(output)] @ x)[:, 0]
    assert_allclose(bench_response(bench, f, output), expected, rtol=1e-6)
