"""The whole graph with the bench emulator in the loop (``run_graph.sh --bench emulator``): bench_io in
bench_plant's place, driven through its lifecycle by the run script, a real bag read back."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import graphkit as gk
import numpy as np
import pytest
from numpy.testing import assert_allclose

from rrsa_bench_sim import benchlink as bl
from rrsa_bench_sim.emulator import read_log
from rrsa_hil.bag.io import iter_messages
from rrsa_hil.bag.reader import read_run
from rrsa_hil.config.scenario import load
from rrsa_hil.sim.engine import LOOP_SIGNALS_HIL, run
from rrsa_msgs_py import contract as C

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_a_run_against_the_emulator_in_its_lockstep_check_equals_the_engine_to_1e_9(
    ros_env: dict[str, str], tmp_path: Path
) -> None:
    out = tmp_path / 'run'
    cmd = [gk.RUN_GRAPH, 'iso_b_70', '--duration', '0.1', '--bench', 'emulator', '--rate', '0.05', '--lockstep-check']
    r = subprocess.run([*cmd, '--no-plots', '--out', str(out)], env=ros_env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    metrics = json.loads(r.stdout.strip().splitlines()[-1])
    link = metrics['bench_link']
    assert link['misses'] == 0 and link['stale_commands'] == 0 and link['refused'] == {}, link
    assert 'bench link (udp://127.0.0.1:' in r.stderr and 'round trip p50' in r.stderr
    cfg = load('iso_b_70', {'duration': 0.1})
    bag = read_run(out / 'bag')
    n = cfg.n_steps
    for spec in C.topics_for_mode('hil', per_step=True):
        assert bag.counts[spec.name] == n, spec.name
    engine = run(cfg)
    for name in LOOP_SIGNALS_HIL:
        a, g = engine.signals[name], bag.signals[name]
        assert len(a) == len(g) == n, name
        assert_allclose(g, a, rtol=1e-9, atol=1e-9 * float(np.max(np.abs(a))), err_msg=name)
    assert float(np.max(np.abs(engine.signals['koll_current']))) > 0.1  # the loop did move the bench
    # The bag's /bench/link: one per step, no miss, the drive enabled; the emulator's log: each tick
    # applied the command of the tick before.
    links = {C.step_of_stamp(msg.header.stamp): msg.vector for _, _, msg in iter_messages(out / 'bag', [C.TOPIC_BENCH_LINK])}
    # The recorder closes the bag once every per-step topic is complete: /bench/link is not one of them
    # (bench_plant runs have none), so its last message may come after the close.
    assert set(range(n - 1)) <= set(links) <= set(range(n))
    assert all(v.y == 0.0 for v in links.values())
    assert all(int(links[k].z) & bl.Status.ENABLED for k in range(1, n - 1))
    log = read_log(out / 'logs' / 'bench_emulator.csv')
    enabled = [i for i, st in enumerate(log['status']) if int(st) & bl.Status.ENABLED]
    assert enabled, 'the drive was never enabled'
    assert not any(int(st) & (bl.Status.STALE_COMMAND | bl.Status.FAULT_NO_COMMAND) for st in log['status'])
    # The currents the emulator applied are the graph's commands (the engine's), tick after tick.
    koll = engine.signals['koll_current']
    applied = np.array(log['current'])
    nz = np.flatnonzero(applied)
    assert len(nz) > n // 2
    start = nz[0] - int(np.flatnonzero(koll)[0]) - 1
    assert_allclose(applied[start + 1 : start + n], koll[: n - 1], rtol=1e-12, atol=0.0)
