"""scripts/bench.sh: its options (argparse), and its helper processes end with it however it ends.

The helpers are the graph runs' nodes (they watch the bench's pid, ``RRSA_LAUNCHER_PID``), the paced
run's outside reader and the round-trip peers (the kernel's parent-death signal,
:func:`rrsa_hil.graph.processes.die_with_parent`), and the domain queries.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from pathlib import Path

import graphkit as gk
import pytest

from rrsa_msgs_py.envvars import LAUNCHER_PID_ENV

BENCH = str(gk.ROOT / 'scripts' / 'bench.sh')


def _bench_env() -> dict[str, str]:
    """No ROS_DOMAIN_ID: the bench's graph runs pick and lock a free domain of their own."""
    env = {k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'}
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return env


def test_bench_help_lists_its_options_and_runs_nothing() -> None:
    r = subprocess.run(['bash', BENCH, '--help'], capture_output=True, text=True, timeout=600, env=_bench_env())
    assert r.returncode == 0, r.stderr[-2000:]
    for flag in ('--no-graph', '--quick', '--paced-duration', '--out', '--profile', '--help'):
        assert flag in r.stdout, f'{flag} not in the help:\n{r.stdout}'
    assert 'hil_realtime_factor' not in r.stdout
    assert 'Traceback' not in r.stderr


@pytest.mark.parametrize(
    ('args', 'named'),
    [
        (['--bogus'], '--bogus'),
        (['--paced-duration', 'abc'], '--paced-duration'),
        (['--paced-duration', '-1'], '--paced-duration'),
    ],
)
def test_bench_refuses_an_unknown_flag_or_a_bad_value_in_one_line_with_exit_2(args: list[str], named: str) -> None:
    r = subprocess.run(['bash', BENCH, *args], capture_output=True, text=True, timeout=600, env=_bench_env())
    assert r.returncode == 2, r.stderr[-2000:]
    last = r.stderr.strip().splitlines()[-1]
    assert named in last and 'error' in last, r.stderr[-2000:]
    assert 'Traceback' not in r.stderr
    assert r.stdout == ''


def _stat(pid: int) -> tuple[int, int, str] | None:
    """(ppid, start time in clock ticks, state) of ``pid``, None once it is gone."""
    try:
        text = Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return None
    fields = text[text.rindex(')') + 2 :].split()
    return int(fields[1]), int(fields[19]), fields[0]


def _cmdline(pid: int) -> str:
    try:
        return Path(f'/proc/{pid}/cmdline').read_bytes().replace(b'\0', b' ').decode(errors='replace')
    except OSError:
        return ''


def _launched_by(pid: int) -> list[int]:
    """Processes whose environment names ``pid`` as their launcher (the graph runs' nodes)."""
    mark = f'{LAUNCHER_PID_ENV}={pid}'.encode()
    found = []
    for d in os.listdir('/proc'):
        if d.isdigit():
            try:
                env = Path(f'/proc/{d}/environ').read_bytes().split(b'\0')
            except OSError:
                continue
            if mark in env:
                found.append(int(d))
    return found


def _descendants(root: int) -> dict[int, int]:
    """pid -> start time of every live process below ``root`` (by parent pid)."""
    stats = {int(d): s for d in os.listdir('/proc') if d.isdigit() and (s := _stat(int(d))) is not None}
    below: dict[int, int] = {}
    frontier = [root]
    while frontier:
        parent = frontier.pop()
        for pid, (ppid, start, _) in stats.items():
            if ppid == parent and pid not in below:
                below[pid] = start
                frontier.append(pid)
    return below


def _running(pid: int, start: int) -> bool:
    """Whether process ``pid`` started at ``start`` still runs (a zombie has ended)."""
    st = _stat(pid)
    return st is not None and st[1] == start and st[2] != 'Z'


@pytest.mark.slow
@pytest.mark.ros
def test_sigkill_of_the_bench_during_its_paced_run_leaves_no_process_of_it_5_s_later(tmp_path: Path) -> None:
    bench = subprocess.Popen(
        ['bash', BENCH, '--quick', '--paced-duration', '60', '--out', str(tmp_path / 'bench')],
        env=_bench_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    seen: dict[int, int] = {}
    try:
        # The paced run is under way once its outside reader and the graph's nodes are up.
        deadline = time.monotonic() + 600
        while True:
            seen.update(_descendants(bench.pid))
            reader = [p for p in seen if 'bench_outside_reader' in _cmdline(p) and _running(p, seen[p])]
            if reader and _launched_by(bench.pid):
                break
            assert bench.poll() is None, f'the bench ended first: exit {bench.returncode}'
            assert time.monotonic() < deadline, 'the paced run did not start within 600 s'
            time.sleep(0.2)
        seen.update(_descendants(bench.pid))
        nodes = _launched_by(bench.pid)
        os.kill(bench.pid, signal.SIGKILL)
        bench.wait(timeout=30)
        time.sleep(5.0)  # the promise: nothing of the bench runs 5 s after its SIGKILL
        left = {p: _cmdline(p)[:120] for p, start in seen.items() if _running(p, start)}
        left.update({p: _cmdline(p)[:120] for p in _launched_by(bench.pid)})
        assert not left, f'processes of the killed bench still run 5 s later: {left}'
        assert reader[0] in seen and nodes, 'the test saw neither the reader nor the nodes'
    finally:
        with_pids = [p for p, start in seen.items() if _running(p, start)] + _launched_by(bench.pid)
        for p in with_pids:  # only processes this test's bench started
            with contextlib.suppress(ProcessLookupError):
                os.kill(p, signal.SIGKILL)
        if bench.poll() is None:
            os.killpg(bench.pid, signal.SIGKILL)
            bench.wait(timeout=30)


@pytest.mark.slow
@pytest.mark.ros
def test_ctrl_c_of_the_bench_ends_it_with_one_line_and_exit_130_without_a_traceback(tmp_path: Path) -> None:
    bench = subprocess.Popen(
        ['bash', BENCH, '--quick', '--paced-duration', '60', '--out', str(tmp_path / 'bench')],
        env=_bench_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 600
        while not _launched_by(bench.pid):  # inside its first graph run
            assert bench.poll() is None, f'the bench ended first: exit {bench.returncode}'
            assert time.monotonic() < deadline, 'no graph run of the bench within 600 s'
            time.sleep(0.2)
        os.killpg(bench.pid, signal.SIGINT)
        out, err = bench.communicate(timeout=60)
    finally:
        if bench.poll() is None:
            os.killpg(bench.pid, signal.SIGKILL)
            bench.wait(timeout=30)
    assert bench.returncode == 130, err[-3000:]
    assert 'Traceback' not in err, err[-3000:]
    assert err.strip().splitlines()[-1] == 'bench: interrupted', err[-3000:]
    assert out == ''
