"""How the Kollmorgen current scales with the unsprung mass (robustness), from the
spectral predictor, and the bench calibration sweep's building block.

The current is the plant inverse applied to the measured rotation; the unsprung mass enters only
through the quarter car. Around the wheel hop (white road velocity, rigid bench inertia) the
current scales as mu^-0.5; above it the wheel follows the road as kt zr / (mu w^2), so 1/mu.
"""

from __future__ import annotations

import math
from typing import Any

import pytest
from numpy.testing import assert_allclose

from rrsa_bench_sim.bench import BenchParams
from rrsa_hil.config import scenario
from rrsa_hil.sim.spectral import predict
from rrsa_hil.studies.calibration import SPEC_READING, calibration_point, oil_mode_hz
from rrsa_hil.studies.robustness import elasticity

pytestmark = pytest.mark.slow

#: A soft oil column (V 30x the study's): oil mode near 23 Hz, the current dominated by f_cut's band.
SOFT = {'bench_plant.oil_volume': 3e-3}


def _current(cal: dict[str, float], **ov: Any) -> float:
    cfg = scenario.load('iso_b_70', {**cal, 'compensator.design_damping': 0.0, **ov})
    return float(predict(cfg, cfg.bench, points=6000)['kollmorgen_current_rms'])  # designed on this bench


def _mu_elasticity(cal: dict[str, float]) -> float:
    i0 = _current(cal)
    return elasticity({s: _current(cal, **{'quarter_car.unsprung_mass': 40.0 * s}) / i0 - 1.0 for s in (0.9, 1.1)})


def test_elasticity_of_a_power_law_is_its_exponent() -> None:
    dev = {s: s**-1.5 - 1.0 for s in (0.9, 1.1)}
    assert_allclose(elasticity(dev), -1.5, rtol=1e-12)


def test_current_scales_near_mu_to_the_minus_0_4_with_spec_s_bench() -> None:
    """Wheel-hop dominated: between the rigid-inertia -0.5 and a flatter mix with the body mode."""
    assert -0.5 < _mu_elasticity({}) < -0.25


def test_current_scales_as_one_over_mu_with_a_soft_oil_column() -> None:
    """The band above the wheel hop dominates: elasticity -1 within 0.1."""
    assert_allclose(_mu_elasticity(SOFT), -1.0, atol=0.1)


def test_spec_reading_oil_mode_is_128_hz_and_a_30x_volume_brings_it_near_23_hz() -> None:
    """Oil stiffness beta Ap^2 / V against the piston + RRSA mass (the 3000 kg motor side barely moves)."""
    p = BenchParams()
    analytic = math.sqrt(p.bulk_modulus * p.piston_area**2 / p.oil_volume / p.moving_mass) / (2.0 * math.pi)
    assert_allclose(oil_mode_hz(p), analytic, rtol=0.01)
    assert_allclose(oil_mode_hz(p), 128.0, rtol=0.01)
    # Softer column: the piston-side damping (cp + ceq, zeta about 0.23) lowers the damped frequency by 2.7 %.
    assert_allclose(oil_mode_hz(p.replace(oil_volume=3e-3)), 128.0 / math.sqrt(30.0), rtol=0.03)


@pytest.fixture(scope='module')
def spec_point() -> dict[str, Any]:
    return calibration_point(dict(SPEC_READING))


def test_calibration_point_of_spec_s_reading_has_spec_s_bench_and_stability_pattern(spec_point: dict[str, Any]) -> None:
    assert spec_point['stability_pattern']
    assert_allclose(spec_point['bench_bandwidth_hz'], 7.14, rtol=0.02)
    assert_allclose(spec_point['bench_phase_12_5hz_deg'], -115.0, atol=2.0)
    assert 0.1 < spec_point['growth_1000_per_s'] < 1.0 and 1.0 < spec_point['growth_2000_per_s'] < 3.0


def test_calibration_point_of_spec_s_reading_equals_the_direct_prediction(spec_point: dict[str, Any]) -> None:
    assert_allclose(spec_point['kollmorgen_current_rms'], _current({}), rtol=1e-12)
    mu = max(abs(_current({}, **{'quarter_car.unsprung_mass': 40.0 * s}) / _current({}) - 1.0) for s in (0.9, 1.1))
    assert_allclose(spec_point['mu_dev_pct'], 100.0 * mu, rtol=1e-9)
    assert spec_point['mp_dev_pct'] < 0.1 and spec_point['cp_dev_pct'] < 0.1 and spec_point['cg_dev_pct'] < 1.0


def test_calibration_point_designs_the_compensator_on_the_calibrated_bench() -> None:
    """With a soft oil column the calibrated design draws far more current than the nominal one
    would (which is mismatched to that bench): the sweep must use the former."""
    point = calibration_point({**SPEC_READING, **SOFT})
    cfg = scenario.load('iso_b_70', {**SOFT, 'compensator.design_damping': 0.0})
    matched = predict(cfg, cfg.bench, points=6000)['kollmorgen_current_rms']
    nominal = predict(cfg, None, points=6000)['kollmorgen_current_rms']
    assert_allclose(point['kollmorgen_current_rms'], matched, rtol=1e-12)
    assert matched > 2.0 * nominal
    assert point['bench_stable'] and point['stability_pattern'] and not point['within_drive_limit']
