"""Transport delay between compensator and bench (compensator.delay_steps)."""

from __future__ import annotations

import numpy as np
import pytest

from rrsa_compensator.controller import ControllerParams, KollmorgenController
from rrsa_compensator.errors import CompensatorParameterError

DT = 1.0 / 4000.0
N = 3000


def _signals(seed: int = 4) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(N) * DT
    ref = 0.02 * np.sin(2 * np.pi * 3.0 * t) + 0.002 * rng.standard_normal(N)
    meas = 0.018 * np.sin(2 * np.pi * 3.0 * t - 0.3) + 0.002 * rng.standard_normal(N)
    return ref, meas


def _run(ctrl: KollmorgenController, ref: np.ndarray, meas: np.ndarray) -> dict[str, np.ndarray]:
    out: dict[str, list[float]] = {'current': [], 'current_request': [], 'saturated': [], 'target': [], 'feedforward': []}
    for r, m in zip(ref, meas):
        s = ctrl.step(float(r), float(m))
        for key, val in out.items():
            val.append(float(getattr(s, key)))
    return {k: np.array(v) for k, v in out.items()}


def test_default_is_no_delay() -> None:
    assert ControllerParams().delay_steps == 0


@pytest.mark.parametrize('kind', ['none', 'inverse', 'model_following'])
@pytest.mark.parametrize('k', [1, 7])
def test_a_delayed_controller_is_the_undelayed_one_on_shifted_signals(kind: str, k: int) -> None:
    # Delay k: the controller sees theta_out k steps late and its command reaches the bench k
    # steps late. The same as the undelayed controller fed theta_out[n - k], its command shifted
    # by k, with rest (0) before the start.
    ref, meas = _signals()
    # A low current limit so that saturation and anti-windup are inside the comparison.
    p0 = ControllerParams(kind=kind, current_limit=5.0)
    delayed = _run(KollmorgenController(p0.replace(delay_steps=k), None, DT), ref, meas)
    meas_late = np.concatenate([np.zeros(k), meas[:-k]])
    plain = _run(KollmorgenController(p0, None, DT), ref, meas_late)
    assert np.any(plain['saturated'] > 0.0)
    for key in ('current', 'current_request', 'saturated'):
        expected = np.concatenate([np.zeros(k), plain[key][:-k]])
        assert np.array_equal(delayed[key], expected), key
    for key in ('target', 'feedforward'):  # this step's, not delayed
        assert np.array_equal(delayed[key], plain[key]), key


def test_reset_empties_the_delay_lines() -> None:
    ref, meas = _signals()
    ctrl = KollmorgenController(ControllerParams(delay_steps=5), None, DT)
    first = _run(ctrl, ref, meas)
    ctrl.reset()
    again = _run(ctrl, ref, meas)
    assert np.array_equal(first['current'], again['current'])


def test_delay_steps_is_read_only_and_validated() -> None:
    spec = ControllerParams.specs()['delay_steps'][1]
    assert spec.read_only
    ctrl = KollmorgenController(ControllerParams(), None, DT)
    with pytest.raises(CompensatorParameterError, match='read-only'):
        ctrl.set_params(ControllerParams(delay_steps=3))
    with pytest.raises(CompensatorParameterError):
        ControllerParams(delay_steps=-1)
    with pytest.raises(CompensatorParameterError):
        ControllerParams(delay_steps=1.5)  # type: ignore[arg-type]
