"""``rrsa study`` and Ctrl-C: it stops at once (the worker processes ignore SIGINT, the study's
process stops its pool), exits 130 with one line and no traceback, and keeps the points finished
so far in ``points_done.csv`` / ``incomplete.json``, marked incomplete there and on the terminal.

The study runs in a session of its own and SIGINT goes to its process group, as a terminal's
Ctrl-C does (workers included). Locally and on a dask.distributed cluster (a LocalCluster of 2
worker processes in the test's own process group: Ctrl-C of the study does not reach it).
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

pytestmark = pytest.mark.slow

RRSA = Path(sys.executable).with_name('rrsa')
STUDY = 'robustness'  # 11 engine runs
#: Runs long enough that Ctrl-C lands with points still running, s.
DURATION = 20.0
#: The stop is well under 1 s (0.3 s measured); the bound is a point's run (6 to 14 s here), so that a study that finished
#: its running points first fails, with room for a loaded 2-core machine.
STOP_LIMIT_S = 2.0


def _interrupted(out: Path, *args: str) -> tuple[subprocess.Popen[str], str, float, int]:
    """Start the study, SIGINT its process group once a point is done, and wait for its end:
    (process, stderr, seconds from the signal to its exit, points done when signalled)."""
    cmd = [str(RRSA), 'study', STUDY, '--out', str(out), '--duration', str(DURATION), *args]
    env = {**os.environ, 'MPLBACKEND': 'Agg', 'PYTHONUNBUFFERED': '1'}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    lines: list[str] = []
    first = threading.Event()

    def read() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            lines.append(line)
            if ' done: ' in line:
                first.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert first.wait(600), f'no point finished: {"".join(lines)[-2000:]}'
        done_then = sum(' done: ' in line for line in lines)
        t0 = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout=120)
        stop_s = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
    reader.join(timeout=30)
    return proc, ''.join(lines), stop_s, done_then


def _check(out: Path, proc: subprocess.Popen[str], err: str, stop_s: float, done_then: int) -> None:
    assert proc.returncode == 130, err[-3000:]
    assert 'Traceback' not in err, err[-3000:]
    assert err.strip().splitlines()[-1] == 'rrsa: interrupted', err[-2000:]
    assert stop_s < STOP_LIMIT_S, f'the study took {stop_s:.2f} s to stop'
    done = sum(' done: ' in line for line in err.splitlines())
    assert done >= done_then >= 1
    assert done < 11, 'the study finished every point: the signal came too late to test anything'
    said = [line for line in err.splitlines() if 'INTERRUPTED' in line]
    assert len(said) == 1 and 'INCOMPLETE' in said[0] and f'{done} point(s) finished' in said[0], said
    info: dict[str, Any] = json.loads((out / 'incomplete.json').read_text())
    assert info['complete'] is False and info['points_done'] == done and info['study'] == STUDY
    with open(out / 'points_done.csv', newline='') as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == done
    assert all(r['study_complete'] == 'false' for r in rows)
    # Each row is a finished engine run: complete, every step of the duration, a finite comfort figure.
    for r in rows:
        assert r['complete'] == 'true' and int(r['steps']) == round(DURATION * 4000) + 1, r
        assert float(r['comfort_rms']) > 0.0
    # Nothing of the complete study's files (they would claim a result the study did not reach).
    assert not (out / 'robustness.csv').exists()


def test_ctrl_c_stops_a_local_study_at_once_and_keeps_its_finished_points_marked_incomplete(tmp_path: Path) -> None:
    out = tmp_path / 'study'
    proc, err, stop_s, done_then = _interrupted(out, '--jobs', '2')
    print(f'local study stopped {stop_s:.2f} s after SIGINT')
    _check(out, proc, err, stop_s, done_then)
    # The worker processes went with it (a zombie waiting for init to reap it has ended).
    time.sleep(1.0)
    ps = subprocess.run(['ps', '-o', 'pid=,stat=,args=', '-s', str(proc.pid)], capture_output=True, text=True)
    alive = [line for line in ps.stdout.splitlines() if line.split()[1][0] != 'Z']
    assert not alive, ps.stdout


def test_ctrl_c_stops_a_study_on_dask_at_once_and_keeps_its_finished_points_marked_incomplete(tmp_path: Path) -> None:
    distributed = pytest.importorskip('distributed')
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        out = tmp_path / 'study'
        proc, err, stop_s, done_then = _interrupted(out, '--scheduler', cluster.scheduler_address)
    print(f'dask study stopped {stop_s:.2f} s after SIGINT')
    _check(out, proc, err, stop_s, done_then)
