"""Tests of the Kollmorgen PID, the bench compensators and the RRSA strategies (rrsa_compensator)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal
from numpy.testing import assert_allclose

from rrsa_bench_sim.bench import BenchParams, linear_model
from rrsa_compensator.controller import (
    DEG,
    ControllerParams,
    KollmorgenController,
    design,
    frequency_response,
    pid_lti,
    pid_tf,
)
from rrsa_compensator.errors import CompensatorParameterError
from rrsa_compensator.strategies import StrategyParams, strategy_force, strategy_gains
from rrsa_msgs_py.lti import DiscreteLti

DT = 1.0 / 4000.0
NOMINAL = BenchParams(damping=0.0)


def _discrete_response(blk: DiscreteLti, f_hz: np.ndarray) -> np.ndarray:
    """C (zI - A)^-1 B + D at z = exp(j w dt) (SISO)."""
    z = np.exp(2j * math.pi * np.asarray(f_hz, dtype=float) * blk.dt)
    n = blk.n_states
    x = np.linalg.solve(z[:, None, None] * np.eye(n)[None] - blk.a[None], np.broadcast_to(blk.b, (len(z), n, 1)))
    return (blk.c[0] @ x)[:, 0] + blk.d[0, 0]


def _plant(f_hz: np.ndarray, bench: BenchParams = NOMINAL) -> np.ndarray:
    """theta_out / current of the plant, straight from its state space."""
    a, b, c, _ = linear_model(bench)
    s = 2j * math.pi * np.asarray(f_hz, dtype=float)
    x = np.linalg.solve(s[:, None, None] * np.eye(4)[None] - a[None], np.broadcast_to(b, (len(s), 4, 1)))
    return (c[0] @ x)[:, 0]


def _pid_continuous(f_hz: np.ndarray, p: ControllerParams) -> np.ndarray:
    """P + I/s + D N s/(s + N), per rad of error (the PID works in degrees)."""
    s = 2j * math.pi * np.asarray(f_hz, dtype=float)
    n = p.derivative_filter
    return (p.kp + p.ki / s + p.kd * n * s / (s + n)) * DEG


def _closed_loop(f_hz: np.ndarray, p: ControllerParams, bench: BenchParams = NOMINAL) -> np.ndarray:
    loop = _pid_continuous(f_hz, p) * _plant(f_hz, bench)
    return loop / (1.0 + loop)


# --- discrete PID -----------------------------------------------------------------------


def test_discrete_pid_follows_its_difference_equations() -> None:
    p = ControllerParams(kp=3.0, ki=0.1, kd=0.03, derivative_filter=600.0)
    e = np.random.default_rng(2).normal(0.0, 5.0, 2000)
    # Backward Euler integral and filtered derivative, written out independently.
    ui = ud = e_prev = 0.0
    expected = np.empty_like(e)
    for k, ek in enumerate(e):
        ui = ui + p.ki * DT * ek
        ud = (ud + p.kd * p.derivative_filter * (ek - e_prev)) / (1.0 + p.derivative_filter * DT)
        expected[k] = p.kp * ek + ui + ud
        e_prev = ek
    pid = pid_lti(p, DT)
    got = np.array([pid.step([ek])[0] for ek in e])
    assert_allclose(got, expected, rtol=1e-12, atol=1e-12 * np.max(np.abs(expected)))


def test_continuous_pid_transfer_function_is_the_parallel_form_in_degrees() -> None:
    p = ControllerParams()
    f = np.logspace(-2, 3, 50)
    num, den = pid_tf(p)
    s = 2j * math.pi * f
    assert_allclose(np.polyval(num, s) / np.polyval(den, s), _pid_continuous(f, p), rtol=1e-12)


def test_discrete_pid_approaches_the_continuous_pid_at_low_frequency() -> None:
    p = ControllerParams()
    f = np.array([0.01, 0.1, 1.0, 10.0, 100.0])
    err = np.abs(_discrete_response(pid_lti(p, DT), f) * DEG / _pid_continuous(f, p) - 1.0)
    assert np.all(err[:3] < 1e-4)  # up to 1 Hz
    assert err[3] < 1e-2
    assert err[4] > 1e-2  # the backward-Euler derivative filter departs near N = 600 1/s
    assert np.all(np.diff(err[1:]) > 0.0)


# --- saturation and anti-windup ---------------------------------------------------------


def _no_anti_windup(p: ControllerParams, e: np.ndarray) -> np.ndarray:
    """PI with the output clipped but the integral left running (kd = 0)."""
    ui, out = 0.0, np.empty_like(e)
    for k, ek in enumerate(e):
        ui += p.ki * DT * ek
        out[k] = np.clip(p.kp * ek + ui, -p.current_limit, p.current_limit)
    return out


def test_output_is_clipped_at_the_current_limit_with_the_request_reported() -> None:
    p = ControllerParams(kind='none', kp=3.0, ki=0.1, kd=0.0, current_limit=70.0)
    ctrl = KollmorgenController(p, dt=DT)
    s = ctrl.step(40.0 / DEG, 0.0)  # 40 deg of error: 120 A requested
    assert s.saturated and s.current == 70.0
    assert_allclose(s.current_request, 3.0 * 40.0 + 0.1 * DT * 40.0, rtol=1e-9)
    s = ctrl.step(-40.0 / DEG, 0.0)
    assert s.saturated and s.current == -70.0
    s = ctrl.step(10.0 / DEG, 0.0)
    assert not s.saturated and abs(s.current) < 70.0


def test_anti_windup_leaves_saturation_at_once_when_the_error_reverses() -> None:
    p = ControllerParams(kind='none', kp=3.0, ki=50.0, kd=0.0, current_limit=90.0)
    ctrl = KollmorgenController(p, dt=DT)
    e = np.concatenate([np.full(4000, 40.0), np.full(400, -10.0)])  # deg: 1 s saturated, then reversed
    out = np.array([ctrl.step(ek / DEG, 0.0).current for ek in e])
    assert np.all(out[:4000] == 90.0)
    # With clamping the integral held still while saturated: the first reversed step is linear,
    # and the integral has only the 0.1 s after the reversal in it.
    assert_allclose(out[4000], 3.0 * -10.0 + 50.0 * DT * -10.0, rtol=1e-9)
    assert np.all(np.abs(out[4000:]) < 90.0)
    assert_allclose(ctrl.pid.x[0], 50.0 * DT * -10.0 * 400, rtol=1e-9)
    # Without anti-windup the integral wound up to 2000 A and keeps the output pinned for seconds.
    wound = _no_anti_windup(p, e)
    assert np.all(wound[:4000] == 90.0)
    assert np.all(wound[4000:] == 90.0)


def test_the_integral_holds_while_saturated_and_runs_again_below_the_limit() -> None:
    p = ControllerParams(kind='none', kp=3.0, ki=50.0, kd=0.0)
    ctrl = KollmorgenController(p, dt=DT)
    for _ in range(100):
        ctrl.step(10.0 / DEG, 0.0)  # 30 A: linear, the integral grows
    held = ctrl.pid.x[0]
    assert_allclose(held, 50.0 * DT * 10.0 * 100, rtol=1e-9)
    for _ in range(100):
        assert ctrl.step(40.0 / DEG, 0.0).saturated
    assert ctrl.pid.x[0] == held


# --- inverse compensation ---------------------------------------------------------------


@pytest.mark.parametrize('f_cut', [250.0, 500.0])
def test_inverse_compensator_times_bench_is_four_closure_poles_at_f_cut(f_cut: float) -> None:
    p = ControllerParams(kind='inverse', f_cut=f_cut, design_damping=0.0)
    d = design(p, BenchParams(damping=1000.0), DT)  # designed at design_damping, not at 1000
    f = np.logspace(-1, math.log10(200.0), 400)
    ct = frequency_response(*d.continuous['compensator'], f) * _closed_loop(f, p)
    tau = 1.0 / (2.0 * math.pi * f_cut)
    closure = 1.0 / (tau * 2j * math.pi * f + 1.0) ** 4
    assert_allclose(np.abs(ct), np.abs(closure), rtol=1e-6)
    assert_allclose(ct, closure, rtol=1e-6)


def test_inverse_compensated_bench_has_unit_dc_gain() -> None:
    p = ControllerParams(kind='inverse', f_cut=250.0)
    d = design(p, NOMINAL, DT)
    f0 = np.array([1e-6])
    assert_allclose(frequency_response(*d.continuous['compensator'], f0) * _closed_loop(f0, p), 1.0, rtol=1e-6)
    assert d.reference is not None
    # The discrete block (Tustin, then zpk2ss through polynomial coefficients) keeps a near-
    # cancelling pole/zero pair at z = 1 - 8.3e-6 only to a few 1e-4: its DC gain is 0.99944.
    assert_allclose(d.reference.dc_gain()[0, 0], 1.0, rtol=1e-3)


def test_inverse_compensator_is_proper_with_its_poles_at_f_cut_and_the_bench_zeros() -> None:
    d = design(ControllerParams(kind='inverse', f_cut=250.0), NOMINAL, DT)
    zc, pc, _ = d.continuous['compensator']
    _, pt, _ = d.continuous['closed_loop_bench']
    assert len(zc) == len(pc)  # biproper: relative degree 4 of T is closed by the 4 closure poles
    assert np.sum(np.isclose(pc, -2.0 * math.pi * 250.0, rtol=1e-12)) == 4
    assert_allclose(np.sort_complex(zc), np.sort_complex(pt), rtol=1e-12)
    assert np.all(pc.real < 0.0)


# --- model following --------------------------------------------------------------------


def test_model_following_feedforward_times_plant_is_the_desired_bessel() -> None:
    p = ControllerParams(kind='model_following', bessel_frequency=500.0)
    d = design(p, NOMINAL, DT)
    f = np.logspace(-1, 3, 400)
    g_des = frequency_response(*scipy.signal.bessel(4, 2 * math.pi * 500.0, analog=True, norm='phase', output='zpk'), f)
    assert_allclose(frequency_response(*d.continuous['feedforward'], f) * _plant(f), g_des, rtol=1e-6)


def test_desired_response_is_scipys_phase_normalised_fourth_order_bessel() -> None:
    wb = 2.0 * math.pi * 500.0
    d = design(ControllerParams(kind='model_following'), NOMINAL, DT)
    zb, pb, kb = d.continuous['desired']
    _, pr, kr = scipy.signal.bessel(4, wb, analog=True, norm='phase', output='zpk')
    assert len(zb) == 0
    assert_allclose(np.sort_complex(pb), np.sort_complex(pr), rtol=1e-12)
    assert_allclose(kb, kr, rtol=1e-12)
    # scipy's (and MATLAB's) 'phase' normalisation: the high-frequency asymptote is the
    # Butterworth one at Wn (|G| (w/Wn)^4 -> 1, i.e. prod|p| = k = Wn^4), unit DC gain ...
    assert_allclose(np.prod(np.abs(pb)), wb**4, rtol=1e-9)
    h = frequency_response(zb, pb, kb, np.array([0.0, 500.0, 5e6]))
    assert_allclose(h[0], 1.0, rtol=1e-12)
    assert_allclose(abs(h[2]) * (5e6 / 500.0) ** 4, 1.0, rtol=1e-3)
    # ... and the phase at Wn near the midpoint -n pi/4 = -pi of its 0..-2 pi swing. scipy's
    # docstring calls it "the midpoint"; for n = 4 it is -178.15 deg, not exactly -180.
    f = np.linspace(0.0, 500.0, 2001)
    phase = np.unwrap(np.angle(frequency_response(zb, pb, kb, f)))
    assert_allclose(phase[-1], -math.pi, atol=math.radians(2.0))
    assert abs(abs(h[1]) - 1.0 / math.sqrt(2.0)) > 0.1  # not the 'mag' normalisation (-3 dB at Wn)


# --- discretisation ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ('kind', 'block', 'name'),
    [
        ('inverse', 'reference', 'compensator'),
        ('model_following', 'reference', 'desired'),
        ('model_following', 'feedforward', 'feedforward'),
    ],
)
def test_discrete_compensators_match_the_continuous_design_at_10_hz(kind: str, block: str, name: str) -> None:
    d = design(ControllerParams(kind=kind), NOMINAL, DT)
    blk = getattr(d, block)
    f = np.array([1.0, 10.0])
    hd = _discrete_response(blk, f)
    hc = frequency_response(*d.continuous[name], f)
    assert_allclose(hd, hc, rtol=0.01)
    assert_allclose(hd[0], hc[0], rtol=1e-4)


def test_no_compensator_means_the_pid_tracks_theta_ref() -> None:
    d = design(ControllerParams(kind='none'), NOMINAL, DT)
    assert d.reference is None and d.feedforward is None and d.continuous == {}
    ctrl = KollmorgenController(ControllerParams(kind='none'), dt=DT)
    s = ctrl.step(0.01, 0.0)
    assert s.target == 0.01 and s.feedforward == 0.0


def test_set_params_keeps_the_pid_state_and_redesigns_only_when_the_design_changes() -> None:
    p = ControllerParams(kind='inverse', f_cut=250.0)
    ctrl = KollmorgenController(p, dt=DT)
    for _ in range(50):
        ctrl.step(0.01, 0.0)
    x, first = list(ctrl.pid.x), ctrl.design
    ctrl.set_params(p.replace(kp=4.0))
    assert ctrl.pid.x == x and ctrl.design is first
    ctrl.set_params(ctrl.params.replace(f_cut=500.0))
    assert ctrl.pid.x == x and ctrl.design is not first
    _, pc, _ = ctrl.design.continuous['compensator']
    assert np.sum(np.isclose(pc, -2.0 * math.pi * 500.0, rtol=1e-12)) == 4


@pytest.mark.parametrize(
    ('field', 'value', 'reason'),
    [
        ('kind', 'lqr', 'must be one of none, inverse, model_following'),
        ('f_cut', 0.5, 'must be >= 1'),
        ('current_limit', float('nan'), 'must be finite'),
        ('design_damping', 'zero', 'expected a number'),
    ],
)
def test_invalid_compensator_parameters_are_refused_naming_the_field(field: str, value: object, reason: str) -> None:
    with pytest.raises(CompensatorParameterError, match=rf'compensator\.{field}: {reason}'):
        ControllerParams(**{field: value})


# --- RRSA strategies --------------------------------------------------------------------


DEFL, VS, VREL = 0.012, -0.3, 0.45


def test_passive_strategy_force_is_minus_c_times_relative_speed() -> None:
    g = strategy_gains(StrategyParams(strategy='passive', c=2500.0))
    assert_allclose(strategy_force(g, DEFL, VS, VREL), -2500.0 * VREL, rtol=1e-15)


def test_skyhook_force_adds_minus_c_s_times_sprung_speed() -> None:
    g = strategy_gains(StrategyParams(strategy='skyhook', c=1200.0, c_s=10000.0))
    assert_allclose(strategy_force(g, DEFL, VS, VREL), -10000.0 * VS - 1200.0 * VREL, rtol=1e-15)


def test_spring_negation_cancels_the_suspension_spring_and_damps() -> None:
    g = strategy_gains(StrategyParams(strategy='spring_negation', c=500.0, spring_stiffness=43900.0))
    assert_allclose(strategy_force(g, DEFL, VS, VREL), 43900.0 * DEFL - 500.0 * VREL, rtol=1e-15)


def test_strategy_coefficients_broadcast_over_a_batch() -> None:
    c, c_s = np.array([100.0, 1200.0, 3000.0]), np.array([1000.0, 10000.0, 50000.0])
    g = strategy_gains(StrategyParams(strategy='skyhook'), c=c, c_s=c_s)
    assert_allclose(strategy_force(g, DEFL, VS, VREL), -c_s * VS - c * VREL, rtol=1e-15)


def test_an_unknown_strategy_is_refused_naming_the_field() -> None:
    with pytest.raises(CompensatorParameterError, match=r'rrsa_controller\.strategy: must be one of passive'):
        StrategyParams(strategy='groundhook')
