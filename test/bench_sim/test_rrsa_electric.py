"""RRSA machine model: current formula, ideal and loss-map models, loss-map CSV, parameters."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rrsa_bench_sim.errors import BenchSimError, BenchSimParameterError
from rrsa_bench_sim.rrsa_electric import (
    LossMap,
    RrsaMachine,
    RrsaParams,
    model_loss,
)

KT, TAU_GB, TAU_QC = 0.0493, 87.35, 0.115


# --------------------------------------------------------------------------- kinematics


def test_current_formula_by_hand() -> None:
    m = RrsaMachine()
    # 1000 N * 0.115 m/rad / (87.35 * 0.0493 Nm/A) = 26.7047... A
    assert m.current_for_force(1000.0) == pytest.approx(115.0 / (87.35 * 0.0493), rel=1e-12)
    assert m.current_for_force(1000.0) == pytest.approx(26.70472, rel=1e-6)
    f = np.array([[-500.0, 0.0], [250.0, 2000.0]])
    i = m.current_for_force(f)
    assert i.shape == (2, 2)
    np.testing.assert_allclose(i, f * TAU_QC / (TAU_GB * KT), rtol=1e-12)
    assert m.machine_speed(0.1) == pytest.approx(0.1 * TAU_GB / TAU_QC)
    assert m.machine_torque(1000.0) == pytest.approx(1000.0 * TAU_QC / TAU_GB)
    # Torque = kT * current.
    assert m.machine_torque(1000.0) == pytest.approx(KT * m.current_for_force(1000.0))


def test_ideal_model_is_transparent() -> None:
    m = RrsaMachine(RrsaParams(inertia=1e-4, friction_torque=0.1, viscous=1e-3))
    rng = np.random.default_rng(3)
    f = rng.uniform(-3000.0, 3000.0, 500)
    v = rng.uniform(-2.0, 2.0, 500)
    a = rng.uniform(-50.0, 50.0, 500)
    np.testing.assert_array_equal(m.delivered_force(f, v, a), f)
    np.testing.assert_array_equal(m.saturated_force(f, v), f)
    pw = m.power(f, v)
    np.testing.assert_array_equal(pw.p_elec, -pw.p_mech)
    np.testing.assert_array_equal(pw.p_loss, 0.0)
    np.testing.assert_allclose(pw.p_mech, -f * v)
    assert m.loss_map is None
    assert math.isinf(m.max_force(5.0))
    assert m.delivered_force(100.0, 0.2) == 100.0


def test_power_sign_conventions() -> None:
    m = RrsaMachine(RrsaParams(model='loss_map'))
    c, v = 2500.0, 0.3
    passive = m.power(-c * v, v)  # a damper: force on the sprung mass opposes v_rel
    assert passive.p_mech == pytest.approx(c * v * v)
    assert passive.p_mech > 0.0  # absorbed from the suspension
    assert passive.p_loss > 0.0
    assert passive.p_elec == pytest.approx(-passive.p_mech + passive.p_loss)
    assert passive.p_elec < 0.0  # regenerating into the battery
    assert passive.current < 0.0 and passive.torque < 0.0 and passive.speed > 0.0
    active = m.power(+c * v, v)  # pushing along the motion: motor mode
    assert active.p_mech == pytest.approx(-c * v * v)
    assert active.p_elec > -active.p_mech > 0.0  # the battery pays the work plus the losses


# --------------------------------------------------------------------------- refined model


def test_torque_saturation_and_field_weakening() -> None:
    p = RrsaParams(model='loss_map')
    m = RrsaMachine(p)
    ratio = TAU_GB / TAU_QC
    f_max = p.t_max * ratio
    # Below base speed (750 rad/s): t_max.
    v_low = 0.5 * p.base_speed / ratio
    assert m.max_force(v_low) == pytest.approx(f_max)
    assert m.saturated_force(5000.0, v_low) == pytest.approx(f_max)
    assert m.saturated_force(-5000.0, -v_low) == pytest.approx(-f_max)
    assert m.saturated_force(500.0, v_low) == pytest.approx(500.0)
    # Above base speed: |T| <= p_max / |w|.
    v_high = 2.0 * p.base_speed / ratio
    w_high = v_high * ratio
    assert m.loss_map is not None
    assert m.loss_map.max_torque(w_high) == pytest.approx(p.p_max / w_high)
    assert m.loss_map.max_torque(-w_high) == pytest.approx(p.p_max / w_high)
    assert m.loss_map.max_torque(0.0) == p.t_max
    f_sat = m.saturated_force(-5000.0, v_high)
    assert f_sat == pytest.approx(-p.p_max / w_high * ratio)
    assert abs(f_sat * v_high) == pytest.approx(p.p_max)  # at the power limit
    fs = m.saturated_force(np.full(4, 5000.0), np.array([0.0, v_low, v_high, -v_high]))
    np.testing.assert_allclose(fs, [f_max, f_max, f_max / 2, f_max / 2])


def test_delivered_force_inertia_friction_viscous() -> None:
    p = RrsaParams.refined()
    m = RrsaMachine(p)
    ratio = TAU_GB / TAU_QC
    assert m.reflected_mass == pytest.approx(p.inertia * ratio**2)
    assert m.reflected_mass == pytest.approx(6.6, rel=0.01)
    assert m.viscous_damping == pytest.approx(295.0, rel=0.01)
    f_cmd, v, a = -800.0, 0.2, 15.0
    expected = f_cmd - m.reflected_mass * a - p.friction_torque * ratio - p.viscous * ratio**2 * v
    assert m.delivered_force(f_cmd, v, a) == pytest.approx(expected)
    # Friction opposes the relative motion and vanishes at rest.
    assert m.delivered_force(0.0, -0.2) == pytest.approx(m.friction_force + m.viscous_damping * 0.2)
    assert m.delivered_force(0.0, 0.0, 0.0) == 0.0
    out = m.delivered_force(np.zeros((3, 2)), 0.1)
    assert out.shape == (3, 2)


# --------------------------------------------------------------------------- loss map


def test_loss_map_from_model_nodes_and_between() -> None:
    p = RrsaParams(model='loss_map')
    lm = LossMap.from_model(p)
    assert lm.values.shape == (41, 41)
    assert lm.torque[0] == -p.t_max and lm.torque[-1] == p.t_max
    assert lm.speed[-1] == p.map_speed_max
    tt, ww = np.meshgrid(lm.torque, lm.speed, indexing='ij')
    np.testing.assert_array_equal(lm.loss(tt, ww), model_loss(p, tt, ww))
    # Between nodes: within 2 % where the loss is substantial (off the T = 0 and w = 0 cells).
    rng = np.random.default_rng(7)
    t = rng.choice([-1.0, 1.0], 4000) * rng.uniform(0.4, p.t_max, 4000)
    w = rng.choice([-1.0, 1.0], 4000) * rng.uniform(50.0, p.map_speed_max, 4000)
    np.testing.assert_allclose(lm.loss(t, w), model_loss(p, t, w), rtol=0.02)
    # Everywhere off the w = 0 cell the error is bounded by the curvature terms h^2/4.
    t = rng.uniform(-p.t_max, p.t_max, 4000)
    ht, hw = np.diff(lm.torque)[0], np.diff(lm.speed)[0]
    bound = (1.5 * p.r_phase / p.kt**2 * ht**2 + p.k_eddy * hw**2) / 4.0
    assert np.max(np.abs(lm.loss(t, w) - model_loss(p, t, w))) <= bound * (1 + 1e-9)
    # Scalar fast path equals the interpolator; outside the grid: clipped to the edge.
    assert lm.loss(0.37, 123.0) == pytest.approx(lm.loss(np.array([0.37]), np.array([123.0]))[0])
    assert lm.loss(10.0, 5000.0) == pytest.approx(lm.values[-1, -1])
    assert lm.loss(np.array([10.0]), np.array([5000.0]))[0] == pytest.approx(lm.values[-1, -1])


def test_loss_map_model_in_machine_power() -> None:
    p = RrsaParams(model='loss_map')
    m = RrsaMachine(p)
    f, v = np.array([-1000.0, 600.0]), np.array([0.3, -0.2])
    pw = m.power(f, v)
    np.testing.assert_allclose(pw.p_loss, model_loss(p, f * TAU_QC / TAU_GB, v * TAU_GB / TAU_QC), rtol=0.02)
    np.testing.assert_allclose(pw.p_elec, f * v + pw.p_loss)


def test_loss_map_csv_round_trip(tmp_path: Path) -> None:
    p = RrsaParams(model='loss_map', r_phase=0.12)
    lm = LossMap.from_model(p, n_t=9, n_w=7)
    path = tmp_path / 'map.csv'
    lm.to_csv(path)
    back = LossMap.from_csv(path, t_max=p.t_max, p_max=p.p_max)
    np.testing.assert_array_equal(back.torque, lm.torque)
    np.testing.assert_array_equal(back.speed, lm.speed)
    np.testing.assert_array_equal(back.values, lm.values)
    assert path.read_text().splitlines()[0] == 'torque_nm,speed_rad_s,loss_w'
    # Through the parameters: the machine loads the file.
    m = RrsaMachine(p.replace(loss_map_file=str(path)))
    assert m.loss_map is not None
    np.testing.assert_array_equal(m.loss_map.values, lm.values)
    # Row order and extra columns do not matter.
    rows = path.read_text().splitlines()
    shuffled = ['note,' + rows[0]] + [f'x,{r}' for r in reversed(rows[1:])]
    path2 = tmp_path / 'shuffled.csv'
    path2.write_text('\n'.join(shuffled) + '\n')
    np.testing.assert_array_equal(LossMap.from_csv(path2).values, lm.values)


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / 'bad_map.csv'
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ('text', 'match'),
    [
        ('torque_nm,speed_rad_s\n0,0\n', 'missing column loss_w'),
        ('torque_nm,speed_rad_s,loss_w\n0,0,1\n0,1,1\n1,0,1\n', 'not a full rectangular grid'),
        ('torque_nm,speed_rad_s,loss_w\n0,0,1\n0,1,nan\n1,0,1\n1,1,1\n', 'loss_w is not finite'),
        ('torque_nm,speed_rad_s,loss_w\n0,0,1\n0,1,abc\n1,0,1\n1,1,1\n', 'loss_w is not a number'),
        ('torque_nm,speed_rad_s,loss_w\n0,0,1\n0,0,2\n1,0,1\n1,1,1\n', 'duplicate point'),
        ('torque_nm,speed_rad_s,loss_w\n0,0,1\n0,1,1\n', 'at least 2 torques'),
        ('torque_nm,speed_rad_s,loss_w\n0,0,1\n0,1,-1\n1,0,1\n1,1,1\n', 'negative loss'),
        ('torque_nm,speed_rad_s,loss_w\n0,0\n', 'missing value for loss_w'),
        ('', 'empty file'),
    ],
)
def test_malformed_csv_raises(tmp_path: Path, text: str, match: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(BenchSimError, match=match) as info:
        LossMap.from_csv(path)
    assert 'bad_map.csv' in str(info.value)


def test_missing_csv_file_raises_naming_it(tmp_path: Path) -> None:
    path = tmp_path / 'nope.csv'
    with pytest.raises(BenchSimError, match='loss map .*nope.csv not found'):
        RrsaMachine(RrsaParams(model='loss_map', loss_map_file=str(path)))


def test_loss_map_constructor_checks() -> None:
    with pytest.raises(BenchSimError, match='strictly increasing'):
        LossMap([0.0, 0.0], [0.0, 1.0], np.ones((2, 2)))
    with pytest.raises(BenchSimError, match='shape'):
        LossMap([0.0, 1.0], [0.0, 1.0], np.ones((2, 3)))
    with pytest.raises(BenchSimError, match='at least 2 x 2'):
        LossMap.from_model(RrsaParams(), n_t=1)


# --------------------------------------------------------------------------- parameters


@pytest.mark.parametrize(
    ('field', 'value', 'match'),
    [
        ('r_phase', -0.1, r'power_monitor\.r_phase: must be >= 0'),
        ('r_phase', math.nan, r'power_monitor\.r_phase: must be finite'),
        ('kt', 0.0, r'power_monitor\.kt: must be > 0'),
        ('tau_gb', math.inf, r'power_monitor\.tau_gb: must be finite'),
        ('inertia', -1e-5, r'power_monitor\.inertia'),
        ('p_max', 0.0, r'power_monitor\.p_max'),
        ('model', 'magic', r'power_monitor\.model: must be one of ideal, loss_map'),
    ],
)
def test_invalid_params_raise(field: str, value: object, match: str) -> None:
    with pytest.raises(BenchSimParameterError, match=match):
        RrsaParams(**{field: value})
    with pytest.raises(BenchSimParameterError, match=match):
        RrsaParams().replace(**{field: value})


def test_param_defaults_and_specs() -> None:
    p = RrsaParams()
    assert (p.kt, p.tau_gb, p.tau_qc, p.model) == (KT, TAU_GB, TAU_QC, 'ideal')
    assert (p.inertia, p.friction_torque, p.viscous) == (0.0, 0.0, 0.0)
    assert p.base_speed == pytest.approx(750.0)
    specs = RrsaParams.specs()
    assert specs['r_phase'][1].units == 'ohm'
    assert specs['model'][1].choices == ('ideal', 'loss_map')
    assert RrsaParams.refined().model == 'loss_map'
