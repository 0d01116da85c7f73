"""No run outlives its launcher: whatever ends the launcher, every node of its run ends.

* A SIGKILL of the launcher (an OOM kill) cannot be caught: the nodes see their parent gone (the
  kernel's parent-death signal, and their watch of the launcher's pid) and stop as on SIGTERM;
  the recorder closes the bag.
* A SIGHUP (a closed terminal, a dropped ssh session) stops the run as Ctrl-C does (exit 130).
* While a run is alive, a second launcher on its domain refuses to start and names the nodes it
  found, and a second launcher on its ``--out`` refuses too (one line, exit 2 each); a launcher
  that picked that domain itself says so and moves on to another.
* A node whose run is complete leaves by itself (exit 0).

The nodes run in sessions of their own (``start_new_session``): a signal to the launcher never
reaches them, and they are found afterwards with ``ps`` by the test's tmp path (on their command
line through the params file). Every process a test starts is killed at its end (``_reap``).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import faultkit as fk
import graphkit as gk

from rrsa_hil.bag.reader import read_run
from rrsa_hil.config.scenario import load
from rrsa_hil.graph import run as runner
from rrsa_hil.graph.domain import pick_domain
from rrsa_hil.graph.run import GraphRun
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.envvars import LAUNCHER_PID_ENV
from rrsa_msgs_py.lockstep import PARENT_PID_ENV, ParentWatch

#: Seconds after the launcher's end by which no process of its run may be left (the launcher's promise).
NO_ORPHAN_S = 15.0


@pytest.fixture(autouse=True)
def _reap(tmp_path: Path) -> Iterator[None]:
    """Safety net when a test fails half-way: no process of the test outlives it."""
    yield
    fk.kill_all(str(tmp_path))


def launch(out: Path, env: dict[str, str], *args: str) -> subprocess.Popen[str]:
    """The run script (what scripts/run_graph.sh execs), in a session of its own (as from a terminal)."""
    return subprocess.Popen(
        [fk.PYTHON, '-P', '-m', 'rrsa_hil.graph.cli', 'iso_b_70', *args, '--out', str(out), '--no-plots'],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def wait_running(proc: subprocess.Popen[str], out: Path, timeout: float = 90.0) -> None:
    """Until the loop runs: road_profile started and the recorder has some hundred steps."""
    alive = gk.procs_alive([proc])
    gk.wait_started(out / 'logs', C.NODE_ROAD_PROFILE, timeout=timeout, alive=alive)
    gk.wait_step(out, 300, timeout, alive=alive)


def assert_no_process_left(marker: Path, within: float = NO_ORPHAN_S) -> float:
    """No live process mentions ``marker`` within ``within`` s; the seconds it took."""
    t0 = time.monotonic()
    while fk.processes_with(str(marker)):
        if time.monotonic() - t0 > within:
            raise AssertionError(f'processes left {within:.0f} s after the launcher ended: {fk.processes_with(str(marker))}')
        time.sleep(0.2)
    return time.monotonic() - t0


def assert_bag_closed(bag: Path) -> None:
    """The recorder closed the bag itself (no repair needed) and it holds steps of the run."""
    assert (bag / 'metadata.yaml').is_file(), f'the recorder did not close {bag}'
    run_ = read_run(bag)
    assert run_.steps > 0


@pytest.mark.ros
@pytest.mark.slow
def test_a_sigkill_of_the_launcher_leaves_no_process_of_the_run_and_the_bag_closed(
    tmp_path: Path, ros_env: dict[str, str]
) -> None:
    out = tmp_path / 'run'
    proc = launch(out, ros_env, '--duration', '30')
    try:
        wait_running(proc, out)
        assert fk.processes_with(str(out / 'params.yaml')), 'no node running'
        proc.kill()  # SIGKILL: the launcher stops nothing itself
        proc.communicate(timeout=30)
        took = assert_no_process_left(tmp_path)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert took < NO_ORPHAN_S
    assert_bag_closed(out / 'bag')


@pytest.mark.ros
@pytest.mark.slow
def test_a_sighup_stops_the_run_like_ctrl_c_and_a_second_run_on_its_domain_or_out_is_refused(
    tmp_path: Path, ros_env: dict[str, str], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / 'run'
    proc = launch(out, ros_env, '--duration', '30')
    try:
        wait_running(proc, out)
        # Same --out (even with --force): refused while the first run holds it.
        same_out = subprocess.run(
            [fk.PYTHON, '-P', '-m', 'rrsa_hil.graph.cli', '--duration', '1', '--out', str(out), '--force', '--no-plots'],
            env=ros_env,
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        # Same domain (ROS_DOMAIN_ID set), another --out: refused by the domain's lock (the test hands
        # its domain to both runs; the first run's node records keep the second out), naming the first run.
        same_domain = subprocess.run(
            [fk.PYTHON, '-P', '-m', 'rrsa_hil.graph.cli', '--duration', '1', '--out', str(tmp_path / 'other'), '--no-plots'],
            env=ros_env,
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        # A domain the launcher picked itself where nodes of a run that holds no lock are alive (here:
        # the lock is bypassed, a file of its own stands in for the domain's): it says so and moves on.
        busy = int(ros_env['ROS_DOMAIN_ID'])
        stand_in = tmp_path / 'stand-in.lock'
        stand_in.touch()
        picks = iter([(busy, open(stand_in, 'r+'))])  # noqa: SIM115 - closed by _take_domain
        monkeypatch.setattr(runner, 'pick_domain', lambda: next(picks, None) or pick_domain(gk.TEST_DOMAINS))
        unset = {k: v for k, v in ros_env.items() if k != 'ROS_DOMAIN_ID'}
        picker = GraphRun(load('iso_b_70', {'duration': 1.0}), tmp_path / 'picked', env=unset)
        try:
            picker._take_domain()
            moved_to = int(picker.env['ROS_DOMAIN_ID'])
        finally:
            if picker._lock is not None:
                picker._lock.close()
        proc.send_signal(signal.SIGHUP)
        _, err = proc.communicate(timeout=60)
        code = proc.returncode
        took = assert_no_process_left(tmp_path)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    first = (f'ROS domain {busy}: recorder runs there already', f'in the run of pid {proc.pid} --out {out}')
    for res, words in ((same_out, ('in use by another run',)), (same_domain, first)):
        errors = [line for line in res.stderr.splitlines() if line.startswith('run_graph: error: ')]
        assert res.returncode == 2 and len(errors) == 1, res.stderr
        assert all(w in errors[0] for w in words) and 'Traceback' not in res.stderr, res.stderr
    assert not (tmp_path / 'other').exists()  # the refused run left nothing behind
    assert moved_to != busy
    said = capsys.readouterr().err
    assert f'ROS domain {busy} has nodes of another run alive' in said and f'ROS_DOMAIN_ID={moved_to} (picked)' in said, said
    assert code == 130, err
    assert 'interrupted (SIGHUP)' in err and 'Traceback' not in err, err
    assert took < NO_ORPHAN_S
    assert_bag_closed(out / 'bag')
    assert (out / 'bag' / 'rrsa_params.yaml').is_file()


@pytest.mark.ros
@pytest.mark.slow
def test_a_node_whose_run_is_complete_leaves_by_itself(tmp_path: Path, ros_env: dict[str, str]) -> None:
    cfg = load('iso_b_70', {'duration': 0.3})
    with GraphRun(cfg, tmp_path / 'run', env=ros_env, quiet=True) as graph:
        code, message = graph.wait(timeout=300)
        assert code == 0, message
        # Nobody stops them here: each loop node leaves once its last output is acknowledged.
        for p in graph.procs[1:]:
            assert p.popen.wait(timeout=20) == 0, p.name
            assert fk.log_has(tmp_path / 'run' / 'logs' / f'{p.name}.log', 'run complete'), p.name


def test_the_parent_watch_sees_the_launcher_gone_killed_or_a_zombie() -> None:
    assert PARENT_PID_ENV == LAUNCHER_PID_ENV
    for reap in (True, False):
        stand_in = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])
        try:
            watch = ParentWatch(env={PARENT_PID_ENV: str(stand_in.pid)})
            assert watch.gone() is None
            stand_in.kill()
            if reap:
                stand_in.wait()
            else:  # killed, not reaped yet: a zombie is gone too
                fk.wait_for(lambda pid=stand_in.pid: _state(pid) == 'Z', 5, 'the zombie')
            assert watch.gone() == f'launcher process {stand_in.pid} is gone'
        finally:
            stand_in.kill()
            stand_in.wait()


def test_a_process_started_through_a_shell_stops_when_the_launcher_is_gone(tmp_path: Path) -> None:
    """The node's own parent (a shell, ``ros2 run``) outlives the launcher: the pid watch ends it."""
    child = (
        'import signal, sys, time\n'
        'from rrsa_msgs_py.lockstep import ParentWatch\n'
        "signal.signal(signal.SIGTERM, lambda *a: (print('SIGTERM', flush=True), sys.exit(0)))\n"
        'ParentWatch(period=0.1).start()\n'
        "print('READY', flush=True)\n"
        'time.sleep(60)\n'
    )
    stand_in = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])
    env = dict(os.environ, **{PARENT_PID_ENV: str(stand_in.pid)})
    shell = subprocess.Popen(
        ['sh', '-c', f'{sys.executable} -c "$0"; echo shell-done', child], env=env, stdout=subprocess.PIPE, text=True
    )
    try:
        assert shell.stdout is not None and shell.stdout.readline().strip() == 'READY'
        stand_in.kill()
        stand_in.wait()
        out, _ = shell.communicate(timeout=10)
        assert out.split() == ['SIGTERM', 'shell-done']
    finally:
        for p in (stand_in, shell):
            if p.poll() is None:
                p.kill()
                p.wait()


def _state(pid: int) -> str:
    stat = Path(f'/proc/{pid}/stat').read_text()
    return stat[stat.rfind(')') + 2]
