"""Compensation that follows the bench's damping, in the node graph: a scheduled
compensator takes the damping from /bench/damping, an adaptive one from nothing; both equal the
engine to 1e-9 across a mid-run damping change made through the parameter service."""

from __future__ import annotations

from pathlib import Path

import graphkit as gk
import numpy as np
import pytest
from test_graph import SIGNALS_HIL, _assert_signals_equal, _param  # this folder (pytest rootdir-relative import)

from rrsa_hil.bag.reader import read_run
from rrsa_hil.config.scenario import load
from rrsa_hil.graph.run import GraphRun
from rrsa_hil.sim.engine import ParamChange, run

pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.mark.parametrize('kind', ['scheduled', 'adaptive'])
def test_a_following_compensator_in_the_graph_equals_the_engine_across_a_damping_change(
    ros_env: dict[str, str], tmp_path: Path, kind: str
) -> None:
    # Designed at 0 Ns/m, the bench starts at 1000 and goes to 4000 mid-run (one parameter call, ~1 s:
    # 2 s of simulated time, ~8 s of wall time on 2 cores, leave thousands of steps after it).
    cfg = load('iso_b_70', {'duration': 2.0, 'compensator.kind': kind, 'compensator.design_damping': 0.0})
    with GraphRun(cfg, tmp_path / 'run', env=ros_env, quiet=True) as graph:
        gk.wait_started(graph.out / 'logs', 'bench_plant', alive=gk.graph_alive(graph))
        gk.wait_step(graph.out, 1, alive=gk.graph_alive(graph))  # under way: the change lands after step 0
        ok = _param(ros_env, 'set', '/bench_plant', 'damping', '4000.0')
        code, message = graph.wait(timeout=300)
    assert code == 0, message
    assert ok.returncode == 0, ok.stdout + ok.stderr
    bag = read_run(graph.bag)
    assert len(bag.damping_events) == 2
    k_change = bag.damping_events[1][0]
    assert 0 < k_change < cfg.n_steps - 1
    changes = [ParamChange(k_change, 'bench_plant.damping', 4000.0)]
    engine = run(cfg, changes)
    _assert_signals_equal(engine.signals, bag.signals, (*SIGNALS_HIL, 'theta_target'))
    # Not vacuous: the fixed inverse design on the same run commands another current after the change.
    fixed = run(load('iso_b_70', {'duration': 2.0, 'compensator.kind': 'inverse', 'compensator.design_damping': 0.0}), changes)
    after = slice(k_change, None)
    assert np.max(np.abs(fixed.signals['koll_current'][after] - bag.signals['koll_current'][after])) > 1e-3
    log = (graph.out / 'logs' / 'compensator.log').read_text()
    assert 'arrived at step' not in log, log
