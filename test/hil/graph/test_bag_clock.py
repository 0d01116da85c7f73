"""One clock in a bag: every message's log time is the run's sim time, /parameter_events and
/diagnostics too, so metadata.yaml's starting time and duration are those of the steps recorded.

Two real graph runs through the run script (``python -m rrsa_hil.graph.cli``, what
scripts/run_graph.sh execs): a complete 1 s run paced at 0.25 x real time with a valid
``rrsa param set`` during it (a /parameter_events message), and a 5 s run whose launcher's process
group gets SIGTERM once the recorder's progress file shows 2000 steps.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
import faultkit as fk

from rrsa_hil.bag.io import iter_messages
from rrsa_hil.bag.reader import read_run
from rrsa_hil.bag.runfiles import STATS_FILE
from rrsa_hil.graph.domain import held_domain
from rrsa_msgs_py import contract as C

pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.fixture
def env(tmp_path: Path) -> Iterator[dict[str, str]]:
    with held_domain() as dom:
        yield dict(os.environ, ROS_DOMAIN_ID=str(dom), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
        fk.kill_all(str(tmp_path))


def _launch(out: Path, env: dict[str, str], *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [fk.PYTHON, '-m', 'rrsa_hil.graph.cli', 'iso_b_70', *args, '--out', str(out), '--no-plots'],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def _steps(out: Path) -> int:
    try:
        return int(json.loads((out / STATS_FILE).read_text())['steps'])
    except (OSError, ValueError, KeyError):
        return 0


def _wait_steps(proc: subprocess.Popen[str], out: Path, steps: int, timeout: float = 180.0) -> None:
    t0 = time.monotonic()
    while _steps(out) < steps:
        if proc.poll() is not None or time.monotonic() - t0 > timeout:
            proc.kill()
            pytest.fail(f'the run did not reach step {steps}: {proc.communicate()[1]}')
        time.sleep(0.05)


def _check_one_clock(bag: Path) -> int:
    """metadata.yaml's start 0 and duration the last step's sim time (the latest step any loop topic
    recorded: in a stopped run some run ahead of the steps every topic holds), within one step; every
    log time on the steps' range. Returns the steps every topic holds."""
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    start = int(meta['starting_time']['nanoseconds_since_epoch'])
    duration = int(meta['duration']['nanoseconds'])
    run = read_run(bag)
    assert run.steps > 0 and run.duplicates == 0
    per_step = [t.name for t in C.topics_for_mode('hil', per_step=True)]
    last = (max(run.counts.get(t, 0) for t in per_step) - 1) * C.STEP_NS
    assert 0 <= start <= C.STEP_NS, start
    assert abs(duration - last) <= C.STEP_NS, (duration, last)
    assert duration >= (run.steps - 1) * C.STEP_NS - C.STEP_NS
    for topic in (C.TOPIC_PARAMETER_EVENTS, C.TOPIC_DIAGNOSTICS):
        for _, t_ns, _ in iter_messages(bag, [topic], raw=True):
            assert start <= t_ns <= start + duration, (topic, t_ns)
    return run.steps


def test_a_complete_run_with_a_parameter_set_during_it_has_one_clock(tmp_path: Path, env: dict[str, str]) -> None:
    out = tmp_path / 'run'
    proc = _launch(out, env, '--duration', '1', '--rate', '0.25')
    try:
        _wait_steps(proc, out, 1)
        res = subprocess.run(
            [fk.RRSA, 'param', 'set', '/bench_plant', 'damping', '1200.0', '--timeout', '20'],
            env=env,
            capture_output=True,
            text=True,
            timeout=90,
        )
        code = proc.wait(180)
    finally:
        if proc.poll() is None:
            proc.kill()
        err = proc.communicate()[1]
    assert res.returncode == 0, res.stderr
    assert code == 0, err
    bag = out / 'bag'
    assert sum(1 for _ in iter_messages(bag, [C.TOPIC_PARAMETER_EVENTS], raw=True)) >= 1
    assert _check_one_clock(bag) == round(1.0 * C.STEP_HZ) + 1


def test_a_run_terminated_mid_way_has_one_clock(tmp_path: Path, env: dict[str, str]) -> None:
    out = tmp_path / 'run'
    proc = _launch(out, env, '--duration', '5')
    try:
        _wait_steps(proc, out, 2000)
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(120)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()
    steps = _check_one_clock(out / 'bag')
    assert 2000 <= steps < round(5.0 * C.STEP_HZ) + 1
