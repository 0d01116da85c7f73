"""The stability results the lab asked for (rrsa_hil.sim.stability, rrsa stability)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose

from rrsa_hil.config.run import build_config
from rrsa_hil.sim.engine import run_hil
from rrsa_hil.sim.linear import build_loop
from rrsa_hil.sim.stability import analyse

RRSA = Path(sys.executable).with_name('rrsa')


def _hil(**values: Any) -> dict[str, Any]:
    return analyse(build_config({k.replace('__', '.'): v for k, v in values.items()}))['hil']


def _stability(values: dict[str, Any]) -> dict[str, Any]:
    return analyse(build_config(values))


# --- quarter-car frequencies ------------------------------------------------------------


def test_stability_reports_the_jeep_frequencies_1_13_and_12_49_hz() -> None:
    assert_allclose(_stability({})['natural_frequencies_hz'], [1.13, 12.49], rtol=0.01)


def test_stability_reports_1_13_and_4_43_hz_with_a_320_kg_wheel() -> None:
    nf = _stability({'quarter_car.unsprung_mass': 320.0})['natural_frequencies_hz']
    assert_allclose(nf, [1.13, 4.43], rtol=0.01)


# --- uncompensated loop -----------------------------------------------------------------


@pytest.mark.parametrize(('damping', 'growth'), [(1000.0, (0.1, 1.0)), (2000.0, (1.0, 3.0))])
def test_uncompensated_hil_is_unstable_near_13_hz_with_a_40_kg_wheel(damping: float, growth: tuple[float, float]) -> None:
    # study: the unstable mode oscillates near 13 Hz and grows at ~0.24 1/s (1000 Ns/m) and
    # ~1.6 1/s (2000 Ns/m).
    r = _stability({'compensator.kind': 'none', 'bench_plant.damping': damping, 'quarter_car.unsprung_mass': 40.0})
    hil = r['hil']
    assert hil['stable'] is False
    assert growth[0] < hil['max_real_part'] < growth[1]
    assert 12.0 <= hil['dominant_frequency_hz'] <= 14.5
    assert r['bench']['stable'] is True  # the bench alone is fine; the loop with the car is not


def test_uncompensated_growth_rate_rises_with_the_bench_damping() -> None:
    rates = [_hil(compensator__kind='none', bench_plant__damping=c)['max_real_part'] for c in (1000.0, 1500.0, 2000.0)]
    assert rates[0] < rates[1] < rates[2]


@pytest.mark.parametrize('damping', [1000.0, 2000.0])
def test_uncompensated_hil_is_stable_with_a_320_kg_wheel(damping: float) -> None:
    hil = _hil(compensator__kind='none', bench_plant__damping=damping, quarter_car__unsprung_mass=320.0)
    assert hil['stable'] is True
    assert hil['max_real_part'] < 0.0


# --- compensated loop -------------------------------------------------------------------


@pytest.mark.parametrize('f_cut', [250.0, 500.0])
@pytest.mark.parametrize('damping', [1000.0, 2000.0])
def test_inverse_compensation_designed_at_0_stabilises_the_loop(f_cut: float, damping: float) -> None:
    hil = _hil(
        compensator__kind='inverse', compensator__f_cut=f_cut, compensator__design_damping=0.0, bench_plant__damping=damping
    )
    assert hil['stable'] is True
    assert hil['max_real_part'] < 0.0


@pytest.mark.parametrize('damping', [1000.0, 2000.0])
def test_model_following_stabilises_the_loop(damping: float) -> None:
    hil = _hil(compensator__kind='model_following', compensator__design_damping=0.0, bench_plant__damping=damping)
    assert hil['stable'] is True
    assert hil['max_real_part'] < 0.0


def test_model_following_designed_at_0_is_stable_from_0_to_3000_ns_per_m() -> None:
    for damping in np.arange(0.0, 3001.0, 500.0):
        r = _stability(
            {'compensator.kind': 'model_following', 'compensator.design_damping': 0.0, 'bench_plant.damping': float(damping)}
        )
        assert r['hil']['stable'] is True, damping
        assert r['bench']['stable'] is True, damping


@pytest.mark.parametrize('damping', [0.0, 1000.0, 3000.0])
def test_bench_alone_is_stable(damping: float) -> None:
    bench = _stability({'compensator.kind': 'none', 'bench_plant.damping': damping})['bench']
    assert bench['stable'] is True
    assert bench['max_real_part'] < 0.0


def test_poles_are_continuous_equivalents_sorted_by_real_part() -> None:
    hil = _hil(compensator__kind='none', bench_plant__damping=2000.0)
    poles = np.array(hil['poles'])
    assert poles.shape[1] == 2
    assert np.all(np.diff(poles[:, 0]) <= 0.0)
    assert_allclose(poles[0, 0], hil['max_real_part'], rtol=1e-12)
    # 5 qc states minus the road integrator + 4 bench + 3 PID, less the z = 0 PID delay state.
    assert len(poles) == 4 + 4 + 3 - 1


# --- the analysed loop is the loop the engine runs --------------------------------------


# The inverse compensator's discrete block is a companion-form realisation (Tustin, then
# zpk2ss) with a pole at z = 1 - 8.3e-6: its states reach ~1e7 per rad of input and its output
# is a cancellation of ~1e10-sized terms, so two summation orders (the engine's generated code,
# a matrix product here) agree only to ~1e-5. The other loops agree to rounding.
@pytest.mark.parametrize(('kind', 'tol'), [('none', 1e-9), ('inverse', 2e-4), ('model_following', 1e-9)])
def test_linearised_loop_reproduces_the_engine_signals(kind: str, tol: float) -> None:
    cfg = build_config(
        {
            'compensator.kind': kind,
            'bench_plant.damping': 1000.0,
            'duration': 1.0,
            'road_profile.kind': 'iso',
            'road_profile.iso_class': 'B',
            'seed': 3,
        }
    )
    res = run_hil(cfg)
    assert not res.diverged and np.all(res.signals['tyre_force'] > 0.0)
    assert res.metrics['kollmorgen_saturation_fraction'] == 0.0
    loop = build_loop(cfg, 'hil')
    names = ['theta_ref', 'theta_out', 'koll_current', 'load_cell', 'acc_s', 'acc_u']
    x = np.zeros(loop.a.shape[0])
    ys = {nm: np.empty(res.steps) for nm in names}
    for k, w in enumerate(res.signals['w']):
        for nm in names:
            c, d = loop.outputs[nm]
            ys[nm][k] = c @ x + d * w
        x = loop.a @ x + loop.b[:, 0] * w
    for nm in names:
        ref = res.signals[nm]
        assert_allclose(ys[nm], ref, rtol=0.0, atol=tol * np.max(np.abs(ref)), err_msg=nm)


# --- through the command line -----------------------------------------------------------


def test_rrsa_stability_cli_prints_bench_hil_and_frequencies_as_json() -> None:
    proc = subprocess.run(
        [str(RRSA), 'stability', '--set', 'compensator.kind=none', '--set', 'bench_plant.damping=2000', '--json', '-'],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert {'bench', 'hil', 'natural_frequencies_hz'} <= set(out)
    for part in ('bench', 'hil'):
        assert {'poles', 'max_real_part', 'stable'} <= set(out[part])
        assert all(len(p) == 2 for p in out[part]['poles'])
    assert_allclose(out['natural_frequencies_hz'], [1.13, 12.49], rtol=0.01)
    assert out['bench']['stable'] is True
    assert out['hil']['stable'] is False
    assert 1.0 < out['hil']['max_real_part'] < 3.0
    # The same numbers as the library call.
    lib = _stability({'compensator.kind': 'none', 'bench_plant.damping': 2000})
    assert_allclose(out['hil']['max_real_part'], lib['hil']['max_real_part'], rtol=1e-12)
