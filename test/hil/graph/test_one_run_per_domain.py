"""One run per ROS domain on a host, and a bag of the run's own messages only.

Two runs started at the same moment on the same ``--domain``: the domain's lock (flock of
/tmp/rrsa-domain-N.lock, then one record lock per node) is taken before any check of the domain, so
exactly one runs and the other is refused in one line naming the first's pid and ``--out`` (exit 2).
The test holds the domain itself (the conftest fixture): its runs are its own processes, to which
the hold is handed; among them the node records decide, the path two launchers of one holder take.

A foreign node publishing on the run's topics (a stray ``/bench/damping`` of another process on the
run's domain): the recorder drops its messages (by the writer's GID, against the graph), names it
once in its log and counts it in its stats.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import graphkit as gk
import pytest

from rrsa_hil.bag.reader import read_run
from rrsa_hil.bag.runfiles import STATS_FILE
from rrsa_msgs_py import contract as C

RUN_GRAPH = gk.RUN_GRAPH


def _run(out: Path, env: dict[str, str], damping: float, duration: float = 1.0, rate: float = 0.0) -> subprocess.Popen[str]:
    cmd = ['bash', RUN_GRAPH, 'iso_b_70', '--duration', str(duration), '--out', str(out), '--no-plots']
    cmd += ['--rate', str(rate)] if rate else []
    cmd += ['--domain', env['ROS_DOMAIN_ID'], '--set', f'bench_plant.damping={damping:g}']
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


def _finish(p: subprocess.Popen[str], timeout: float = 600) -> tuple[int, str]:
    try:
        _, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
    return p.returncode, err


@pytest.mark.ros
@pytest.mark.slow
def test_two_runs_started_at_once_on_one_domain_one_runs_and_the_other_is_refused_naming_it(
    ros_env: dict[str, str], tmp_path: Path
) -> None:
    a_out, b_out = tmp_path / 'a', tmp_path / 'b'
    a, b = _run(a_out, ros_env, 1000), _run(b_out, ros_env, 3000)
    (ca, ea), (cb, eb) = _finish(a), _finish(b)
    assert sorted([ca, cb]) == [0, 2], (ca, ea[-2000:], cb, eb[-2000:])
    (win, win_out, win_c), (lose_err, lose_out) = ((a, a_out, 1000), (eb, b_out)) if ca == 0 else ((b, b_out, 3000), (ea, a_out))
    last = lose_err.strip().splitlines()[-1]
    assert f'ROS domain {ros_env["ROS_DOMAIN_ID"]}' in last, lose_err[-2000:]
    assert f'pid {win.pid} --out {win_out}' in last, lose_err[-2000:]
    assert 'Traceback' not in lose_err
    # The refused run started nothing and left its folder as it found it (not there).
    assert not lose_out.exists()
    # The bag of the one that ran: its own damping only, its own nodes' parameter events only.
    run = read_run(win_out / 'bag')
    assert run.steps == 4001
    assert [e[1] for e in run.damping_events] == [pytest.approx(win_c, abs=1e-9)], run.damping_events
    stats = json.loads((win_out / STATS_FILE).read_text())
    assert stats['foreign_messages'] == 0 and stats['foreign_publishers'] == []


_STRAY = r"""
import sys, time, rclpy, rclpy.parameter
from rrsa_msgs_py import contract as C
rclpy.init()
node = rclpy.create_node('stray_damping')
node.declare_parameter('x', 0)
spec = C.topic(C.TOPIC_DAMPING)
pub = node.create_publisher(spec.msg_class, spec.name, C.qos_profile(spec.qos_spec))
codec = C.CODECS[C.TOPIC_DAMPING]
print('READY', flush=True)
k = 0
while True:  # until the test ends it: one stray damping event of 7777 Ns/m and a parameter event every 20 ms
    pub.publish(codec.encode(k, damping=7777.0, step=float(k), previous=1500.0))
    node.set_parameters([rclpy.parameter.Parameter('x', value=k)])
    k = (k + 1) % 4000
    time.sleep(0.02)
"""


@pytest.mark.ros
@pytest.mark.slow
def test_a_foreign_publisher_on_the_run_topics_is_not_recorded_and_the_recorder_names_it(
    ros_env: dict[str, str], tmp_path: Path
) -> None:
    stray = subprocess.Popen([sys.executable, '-c', _STRAY], env=ros_env, stdout=subprocess.PIPE, text=True)
    try:
        assert stray.stdout is not None and 'READY' in stray.stdout.readline()
        out = tmp_path / 'run'
        proc = _run(out, ros_env, 1000, duration=2.0, rate=0.25)
        # One parameter event of the run's own (another bench parameter: no damping event), mid-run.
        gk.wait_until(
            lambda: (gk.progress(out) or 0) >= 1, 'step 1 recorded', lambda: str(gk.progress(out)), 300, gk.procs_alive([proc])
        )
        cmd = [gk.RRSA, 'param', 'set', '/bench_plant', 'interlocks', 'false', '--timeout', '20']
        res = subprocess.run(cmd, env=ros_env, capture_output=True, text=True, timeout=90)
        assert res.returncode == 0, res.stderr
        code, err = _finish(proc)
    finally:
        stray.kill()
        stray.wait(timeout=30)
    assert code == 0, err[-3000:]
    run = read_run(out / 'bag')
    assert run.steps == 8001
    # Only bench_plant's own event (its damping at step 0); no 7777 of the stray publisher.
    assert [e[1] for e in run.damping_events] == [pytest.approx(1000.0, abs=1e-9)], run.damping_events
    stats = json.loads((out / STATS_FILE).read_text())
    assert stats['foreign_messages'] > 0
    assert '/stray_damping on /bench/damping' in stats['foreign_publishers'], stats
    log = (out / 'logs' / 'recorder.log').read_text()
    named = [line for line in log.splitlines() if 'stray_damping' in line and 'not recorded' in line]
    # One line per foreign writer and topic: its /bench/damping (and its /parameter_events, if any came).
    assert len([n for n in named if C.TOPIC_DAMPING in n]) == 1, named
    # The stray node's /parameter_events are not in the bag either.
    from rcl_interfaces.msg import ParameterEvent  # lazy: the test's own read of the raw events
    from rclpy.serialization import deserialize_message  # lazy: as above
    from rosbags.rosbag2 import Reader  # lazy: as above

    with Reader(out / 'bag') as reader:
        conns = [c for c in reader.connections if c.topic == C.TOPIC_PARAMETER_EVENTS]
        nodes = {deserialize_message(bytes(raw), ParameterEvent).node for _, _, raw in reader.messages(connections=conns)}
    assert nodes == {'/bench_plant'}, nodes


_HOLDER = r"""
import sys, time
from rrsa_hil.graph.domain import held_domain
with held_domain(range(int(sys.argv[1]), int(sys.argv[2])), wait=float(sys.argv[3])) as dom:
    print(dom, flush=True)
    sys.stdin.read()  # until the test closes our stdin
"""


def test_a_run_on_a_domain_another_process_holds_is_refused_in_one_line_naming_that_process(tmp_path: Path) -> None:
    """The flock itself: a process that is not the run's ancestor holds the domain (another run, test or
    checkout): the run script is refused before it starts anything, exit 2."""
    ids = gk.TEST_DOMAINS
    holder = subprocess.Popen(
        [sys.executable, '-c', _HOLDER, str(ids.start), str(ids.stop), str(gk.DOMAIN_WAIT)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        assert holder.stdout is not None
        dom = holder.stdout.readline().strip()
        env = gk.domain_environ(int(dom))
        out = tmp_path / 'run'
        r = subprocess.run(
            ['bash', RUN_GRAPH, 'iso_b_70', '--duration', '1', '--out', str(out), '--no-plots'],
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        holder.communicate(input='', timeout=30)
    assert r.returncode == 2, r.stderr[-2000:]
    lines = r.stderr.strip().splitlines()
    assert f'ROS domain {dom} is held on this host by pid {holder.pid} ' in lines[-1], r.stderr
    assert 'Traceback' not in r.stderr
    assert not out.exists()
