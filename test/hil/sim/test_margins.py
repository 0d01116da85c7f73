"""Gain, phase and delay margins of the loop broken at the Kollmorgen current."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from rrsa_bench_sim.bench import BenchPlant
from rrsa_compensator.controller import KollmorgenController
from rrsa_hil.config.run import build_config
from rrsa_hil.sim.engine import run_hil
from rrsa_hil.sim.linear import build_loop
from rrsa_hil.sim.stability import analyse, loop_margins, margins

RRSA = Path(sys.executable).with_name('rrsa')
DT = 1.0 / 4000.0


# --- closed-form cases ------------------------------------------------------------------


@pytest.mark.parametrize('k_gain', [20.0, 400.0, 2000.0])
def test_discrete_integrator_margins_match_the_closed_form(k_gain: float) -> None:
    # L(z) = K T / (z - 1): |L| = K T / (2 sin(w T / 2)), arg L = -(pi/2 + w T/2). Crossover at
    # sin(w T / 2) = K T / 2, PM = pi/2 - w T / 2, delay margin PM / w; phase crossover at Nyquist
    # with |L| = K T / 2, gain margin 2 / (K T) (closed-loop pole 1 - K T leaves the circle there).
    kt = k_gain * DT
    m = loop_margins([[1.0]], [[kt]], [[-1.0]], 0.0, DT)
    wc = 2.0 / DT * math.asin(kt / 2.0)
    pm = math.pi / 2.0 - wc * DT / 2.0
    assert m.closed_loop_stable
    assert len(m.gain_crossovers) == 1
    assert m.gain_crossover_hz == pytest.approx(wc / (2.0 * math.pi), rel=1e-9)
    assert m.phase_margin_deg == pytest.approx(math.degrees(pm), rel=1e-9)
    assert m.delay_margin_s == pytest.approx(pm / wc, rel=1e-9)
    assert m.delay_margin_ms == pytest.approx(1e3 * pm / wc, rel=1e-9)
    assert m.gain_margin == pytest.approx(2.0 / kt, rel=1e-9)
    assert m.phase_crossover_hz == pytest.approx(0.5 / DT, rel=1e-12)
    assert m.lower_gain_margin is None


def test_first_order_lag_with_a_pure_delay_matches_the_closed_form() -> None:
    # L(z) = g (1 - a) z^-3 / (z - a): a low-pass of DC gain g behind 3 steps of delay.
    a_pole, g, n_delay = 0.99, 5.0, 3
    n = n_delay + 1
    a = np.zeros((n, n))
    a[0, 0] = a_pole
    for i in range(1, n):
        a[i, i - 1] = 1.0
    b = np.zeros((n, 1))
    b[0, 0] = g * (1.0 - a_pole)
    c = np.zeros((1, n))
    c[0, -1] = -1.0
    m = loop_margins(a, b, c, 0.0, DT)
    # |L| = 1: |e^{jθ} - a| = g (1 - a), arg L = -(n_delay θ + arg(e^{jθ} - a)).
    cos_t = (1.0 + a_pole**2 - (g * (1.0 - a_pole)) ** 2) / (2.0 * a_pole)
    theta = math.acos(cos_t)
    arg = n_delay * theta + math.atan2(math.sin(theta), math.cos(theta) - a_pole)
    pm = math.pi - arg
    assert m.gain_crossover_hz == pytest.approx(theta / (2.0 * math.pi * DT), rel=1e-9)
    assert m.phase_margin_deg == pytest.approx(math.degrees(pm), rel=1e-9)
    assert m.delay_margin_s == pytest.approx(pm / (theta / DT), rel=1e-9)
    assert m.closed_loop_stable


def test_an_unstable_closed_loop_has_no_delay_margin() -> None:
    m = loop_margins([[1.0]], [[2.5]], [[-1.0]], 0.0, DT)  # closed-loop pole 1 - 2.5 = -1.5
    assert not m.closed_loop_stable
    assert m.delay_margin_s == 0.0


# --- the RRSA loops ---------------------------------------------------------------------


def _cfg(kind: str, damping: float, delay: int = 0) -> dict[str, object]:
    return {'compensator.kind': kind, 'bench_plant.damping': damping, 'compensator.delay_steps': delay}


@pytest.mark.parametrize('kind', ['none', 'inverse', 'model_following'])
def test_bench_loop_goes_unstable_where_the_delay_margin_says(kind: str) -> None:
    # The bench loop's only path passes both delay lines: k steps each way add 2k at the break.
    m = margins(build_loop(build_config(_cfg(kind, 1000.0)), 'bench'))
    assert 20.0 < m.delay_margin_ms < 50.0
    k_in = math.floor(m.delay_margin_steps / 2.0)
    for k, stable in ((k_in, True), (k_in + 1, False)):
        poles = build_loop(build_config(_cfg(kind, 1000.0, k)), 'bench').poles()
        assert bool(np.all(np.abs(poles) < 1.0)) is stable, k


@pytest.mark.parametrize('kind', ['inverse', 'model_following'])
@pytest.mark.parametrize('damping', [1000.0, 2000.0])
def test_hil_delay_margin_is_the_break_point_delay_that_destabilises(kind: str, damping: float) -> None:
    # A delay of the whole break-point margin (round up) in front of the bench input: the loop
    # with the extra z^-n there is unstable, with one step less it is stable.
    loop = build_loop(build_config(_cfg(kind, damping)), 'hil')
    m = margins(loop)
    assert m.closed_loop_stable and 5.0 < m.delay_margin_ms < 30.0
    a, b, c = loop.open_loop()
    n_in = math.floor(m.delay_margin_steps)
    for n, stable in ((n_in, True), (n_in + 1, False)):
        # Open loop followed by an n-step shift register, closed.
        size = a.shape[0] + n
        big = np.zeros((size, size))
        big[: a.shape[0], : a.shape[0]] = a
        big[a.shape[0], : a.shape[0]] = c[0]
        for i in range(1, n):
            big[a.shape[0] + i, a.shape[0] + i - 1] = 1.0
        big[: a.shape[0], size - 1] = b[:, 0]
        keep = [i for i in range(size) if i not in loop.free_states]
        rho = np.max(np.abs(np.linalg.eigvals(big[np.ix_(keep, keep)])))
        assert bool(rho < 1.0) is stable, (n, rho)


def test_uncompensated_hil_loop_reports_its_instability() -> None:
    m = margins(build_loop(build_config(_cfg('none', 2000.0)), 'hil'))
    assert not m.closed_loop_stable
    assert m.delay_margin_s == 0.0
    assert m.phase_margin_deg is not None and m.phase_margin_deg < 0.0


def _bench_oscillation(kind: str, delay: int, seconds: float = 12.0) -> tuple[float, float]:
    """Std of theta_out over the 2nd and the last second of the bench loop after a 5 mrad
    reference pulse (the cores stepped as the engine steps them)."""
    cfg = build_config(_cfg(kind, 1000.0, delay))
    bench, ctrl = BenchPlant(cfg.bench, DT), KollmorgenController(cfg.controller, None, DT)
    n = int(seconds / DT)
    out = np.empty(n)
    for k in range(n):
        ref = 5e-3 if k < 40 else 0.0
        b = bench.output()
        bench.advance(ctrl.step(ref, b.theta_out).current)
        out[k] = b.theta_out
    sec = int(1.0 / DT)
    return float(np.std(out[sec : 2 * sec])), float(np.std(out[-sec:]))


def test_bench_time_runs_decay_just_inside_the_delay_margin_and_grow_just_beyond() -> None:
    m = margins(build_loop(build_config(_cfg('none', 1000.0)), 'bench'))
    k_in = math.floor(m.delay_margin_steps / 2.0)
    early, late = _bench_oscillation('none', k_in - 1)
    assert late < 0.8 * early
    early, late = _bench_oscillation('none', k_in + 2)
    assert late > 1.2 * early


def test_hil_engine_run_beyond_the_delay_limit_trips_and_inside_completes() -> None:
    # The HIL loop with the parameter's delay (k each way): the largest stable k from the linear
    # model; an ISO-B run of 3 s just inside completes, far enough beyond it grows into a trip.
    base = {**_cfg('inverse', 1000.0), 'duration': 3.0, 'road_profile.kind': 'iso', 'road_profile.iso_class': 'B'}

    def stable(k: int) -> bool:
        return bool(np.all(np.abs(build_loop(build_config({**base, 'compensator.delay_steps': k}), 'hil').poles()) < 1.0))

    k_max = 55
    while stable(k_max + 1):
        k_max += 1
    assert stable(k_max) and k_max < 70
    cfg = build_config({**base, 'compensator.delay_steps': k_max})
    inside = run_hil(cfg)
    assert inside.trip is None and not inside.diverged and inside.steps == cfg.n_steps
    beyond = run_hil(build_config({**base, 'compensator.delay_steps': k_max + 10}))
    assert beyond.trip is not None or beyond.diverged


# --- JSON -------------------------------------------------------------------------------


def test_rrsa_stability_json_has_the_margins_and_keeps_the_old_keys() -> None:
    proc = subprocess.run(
        [str(RRSA), 'stability', '--set', 'compensator.kind=model_following', '--set', 'bench_plant.damping=1000', '--json', '-'],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert {'bench', 'hil', 'vehicle', 'natural_frequencies_hz', 'margins', 'delay_steps'} <= set(out)
    for part in ('bench', 'hil'):
        mg = out['margins'][part]
        assert {
            'broken_at',
            'closed_loop_stable',
            'gain_margin',
            'gain_margin_db',
            'lower_gain_margin',
            'phase_margin_deg',
            'gain_crossover_hz',
            'phase_crossover_hz',
            'delay_margin_s',
            'delay_margin_ms',
            'delay_margin_steps',
            'gain_crossovers',
            'phase_crossovers',
        } <= set(mg)
        assert mg['closed_loop_stable'] is out[part]['stable']
        assert_allclose(mg['delay_margin_ms'], 1e3 * mg['delay_margin_s'], rtol=1e-12)
        assert mg['delay_margin_s'] == min(g['delay_margin_s'] for g in mg['gain_crossovers'])
    lib = analyse(build_config(_cfg('model_following', 1000.0)))
    assert_allclose(out['margins']['hil']['delay_margin_s'], lib['margins']['hil']['delay_margin_s'], rtol=1e-12)


# --- the linear model with delay and sensor filters is the loop the engine runs ----------


@pytest.mark.parametrize('kind', ['none', 'model_following'])
def test_linear_loop_with_delay_and_sensor_filters_reproduces_the_engine(kind: str) -> None:
    cfg = build_config(
        {
            'compensator.kind': kind,
            'compensator.delay_steps': 6,
            'bench_plant.damping': 1000.0,
            'bench_plant.encoder_filter_order': 2,
            'bench_plant.encoder_cutoff': 250.0,
            'bench_plant.load_cell_filter_order': 3,
            'bench_plant.load_cell_cutoff': 400.0,
            'quarter_car.unsprung_mass': 320.0,  # stable without compensation too
            'duration': 1.0,
            'road_profile.kind': 'iso',
            'road_profile.iso_class': 'B',
            'seed': 3,
        }
    )
    res = run_hil(cfg)
    assert not res.diverged and res.trip is None
    assert res.metrics['kollmorgen_saturation_fraction'] == 0.0
    loop = build_loop(cfg, 'hil')
    names = ['theta_ref', 'theta_out', 'koll_current', 'load_cell', 'acc_s']
    x = np.zeros(loop.a.shape[0])
    ys = {nm: np.empty(res.steps) for nm in names}
    for k, w in enumerate(res.signals['w']):
        for nm in names:
            c, d = loop.outputs[nm]
            ys[nm][k] = c @ x + d * w
        x = loop.a @ x + loop.b[:, 0] * w
    for nm in names:
        ref = res.signals[nm]
        assert_allclose(ys[nm], ref, rtol=0.0, atol=1e-9 * np.max(np.abs(ref)), err_msg=nm)


def test_defaults_add_no_state_to_the_linear_loop() -> None:
    base = build_loop(build_config({}), 'hil')
    more = build_loop(build_config({'compensator.delay_steps': 4, 'bench_plant.encoder_filter_order': 2}), 'hil')
    assert more.a.shape[0] == base.a.shape[0] + 2 * 4 + 2
