"""Wall-clock pacing: ``--rate`` holds the loop to the wall clock and changes no value."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from rrsa_hil.bag.reader import read_run, read_timing
from rrsa_hil.bag.runfiles import STATS_FILE
from rrsa_hil.config.scenario import load
from rrsa_hil.graph.run import GraphRun
from rrsa_hil.sim.engine import run
from rrsa_msgs_py import contract as C

pytestmark = [pytest.mark.ros, pytest.mark.slow]


# Rates well below what each mode reaches on 2 cores (processes ~0.27, composed ~0.8): the pace holds.
@pytest.mark.parametrize(
    ('compose', 'rate'), [('all', 0.25), (None, 0.1)], ids=['composed_quarter_speed', 'processes_tenth_speed']
)
def test_a_paced_run_takes_its_wall_time_reports_its_timing_and_equals_the_engine(
    ros_env: dict[str, str], tmp_path: Path, compose: str | None, rate: float
) -> None:
    cfg = load('iso_b_70', {'duration': 0.25})
    with GraphRun(cfg, tmp_path / 'run', env=ros_env, quiet=True, compose=compose, rate=rate) as graph:
        code, message = graph.wait(timeout=300)
    assert code == 0, message
    stats = json.loads((graph.out / STATS_FILE).read_text())
    # The schedule is a floor: step k no earlier than k / 4000 / rate s after step 0.
    floor = (cfg.n_steps - 1) * C.DT / rate
    assert stats['wall_s'] >= floor * 0.999, stats
    timing = stats['timing']
    assert timing['rate'] == rate and timing['steps'] == cfg.n_steps
    assert 0 <= timing['late_steps'] <= cfg.n_steps and 0.0 <= timing['late_fraction'] <= 1.0
    assert timing['wall_per_step_p50_us'] > 0.0 and timing['wall_per_step_max_us'] >= timing['wall_per_step_p99_us']
    # The bag says the same as the stats file, and the run is the engine's, value for value.
    in_bag = read_timing(graph.bag)
    assert in_bag is not None and in_bag['complete'] is True
    assert in_bag['late_steps'] == timing['late_steps'] and in_bag['rate'] == rate
    bag = read_run(graph.bag)
    engine = run(cfg)
    for name in ('theta_ref', 'theta_out', 'load_cell', 'koll_current', 'acc_s', 'zr'):
        a, g = engine.signals[name], bag.signals[name]
        assert_allclose(g, a, rtol=1e-9, atol=1e-9 * float(np.max(np.abs(a))), err_msg=name)


def test_an_unpaced_run_reports_its_wall_time_per_step_and_no_deadlines(ros_env: dict[str, str], tmp_path: Path) -> None:
    cfg = load('iso_b_70', {'duration': 0.25})
    with GraphRun(cfg, tmp_path / 'run', env=ros_env, quiet=True, compose='all') as graph:
        code, message = graph.wait(timeout=300)
    assert code == 0, message
    timing = read_timing(graph.bag)
    assert timing is not None and timing['rate'] == 0.0 and timing['steps'] == cfg.n_steps
    assert timing['late_steps'] == 0 and timing['wall_per_step_p50_us'] > 0.0


@pytest.mark.parametrize('rate', ['0', '-1', 'nan', 'inf'])
def test_the_run_script_refuses_a_rate_that_is_not_a_positive_factor(tmp_path: Path, rate: str) -> None:
    res = subprocess.run(
        [sys.executable, '-m', 'rrsa_hil.graph.cli', '--rate', rate, '--duration', '0.1', '--out', str(tmp_path / 'x')],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert res.returncode == 2, res.stderr
    assert '--rate must be a positive factor of real time' in res.stderr
    assert not (tmp_path / 'x').exists()
