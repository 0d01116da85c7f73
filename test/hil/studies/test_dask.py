"""Studies on a dask.distributed cluster (``rrsa study NAME --scheduler tcp://HOST:PORT``).

A ``LocalCluster`` of 2 worker processes (1 thread each) stands in for the lab's ``dask scheduler``
and ``dask worker`` hosts. The robustness study (11 engine runs) runs through its address and in
local processes: the files must be byte-equal. A worker killed mid-study has its points rerun by the
scheduler (the CSV still has every point, equal to the local one); with no deaths allowed
(``distributed.scheduler.allowed-failures = 0``) the study fails naming the lost points.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from rrsa_hil.studies.common import ClusterError, Log, on_scheduler
from rrsa_hil.studies.registry import study

distributed = pytest.importorskip('distributed')
dask = pytest.importorskip('dask')

pytestmark = pytest.mark.slow

RRSA = Path(sys.executable).with_name('rrsa')
STUDY = 'robustness'
#: Length of the random-road runs, s: short (the files' equality does not need the study's 30 s).
DURATION = 2.0
N_POINTS = 11  # nominal + 5 factors x 2 scales
FILES = ('robustness.csv', 'robustness_deviation.csv', 'robustness.md', 'robustness.png')


def _cluster() -> Any:
    """2 worker processes of 1 thread, as `dask worker ADDR --nworkers 2 --nthreads 1` would give."""
    return distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)


@pytest.fixture(scope='module')
def local_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess[str]]:
    """``rrsa study robustness --workers 2`` (today's local processes)."""
    out = tmp_path_factory.mktemp('local')
    return out, _rrsa(out, '--workers', '2')


def _rrsa(out: Path, *args: str) -> subprocess.CompletedProcess[str]:
    cmd = [str(RRSA), 'study', STUDY, '--out', str(out), '--duration', str(DURATION), *args]
    env = {**os.environ, 'MPLBACKEND': 'Agg'}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180, env=env)
    assert proc.returncode == 0, proc.stderr
    return proc


def _summary(proc: subprocess.CompletedProcess[str]) -> list[str]:
    """Stdout without the wall-time header line."""
    return [line for line in proc.stdout.splitlines() if not line.startswith('== study')]


def _done_lines(stderr: str) -> list[str]:
    """The points of the per-point progress lines ('k/n done: LABEL (t s)'), sorted: they finish in any order."""
    return sorted(
        re.sub(r' \([0-9.]+ s\)$', '', line.split(' done: ', 1)[1]) for line in stderr.splitlines() if ' done: ' in line
    )


def test_cluster_study_writes_the_same_files_as_local_processes(
    local_run: tuple[Path, subprocess.CompletedProcess[str]], tmp_path: Path
) -> None:
    local, local_proc = local_run
    with _cluster() as cluster:
        proc = _rrsa(tmp_path, '--scheduler', cluster.scheduler_address)
    for name in FILES:
        assert (tmp_path / name).read_bytes() == (local / name).read_bytes(), name
    assert _summary(proc) == _summary(local_proc)
    assert f'points on the dask scheduler {cluster.scheduler_address} (2 worker(s), 2 thread(s))' in proc.stderr
    assert len(_done_lines(proc.stderr)) == N_POINTS
    assert _done_lines(proc.stderr) == _done_lines(local_proc.stderr)


class _KillOnFirstResult:
    """A progress stream that, at the first finished point, SIGKILLs a worker process that has points
    assigned (its nanny restarts it, as a lab host's would not)."""

    def __init__(self, client: Any) -> None:
        self.client = client
        self.lines: list[str] = []
        self.killed: list[str] = []

    def write(self, text: str) -> None:
        self.lines.append(text)
        if not self.killed and ' done: ' in text:
            busy = sorted(((len(keys), w) for w, keys in self.client.processing().items() if keys), reverse=True)
            assert busy, 'no worker had a point left to lose'
            worker = busy[0][1]
            pid = self.client.run(os.getpid, workers=[worker])[worker]
            os.kill(pid, signal.SIGKILL)
            self.killed.append(worker)

    def flush(self) -> None:
        pass


@pytest.fixture
def killing_client() -> Iterator[tuple[Any, Any]]:
    with _cluster() as cluster, distributed.Client(cluster, set_as_default=False) as client:
        yield cluster, client


def _compute_with_a_kill(cluster: Any, client: Any) -> tuple[Any, _KillOnFirstResult]:
    stream = _KillOnFirstResult(client)
    s = study(STUDY)
    with on_scheduler(cluster.scheduler_address):
        result = s.compute(duration=DURATION, jobs=1, log=Log(STUDY, stream))
    return result, stream


def test_a_killed_workers_points_are_rerun_and_the_csv_has_every_point(
    local_run: tuple[Path, Any], killing_client: tuple[Any, Any], tmp_path: Path
) -> None:
    cluster, client = killing_client
    result, stream = _compute_with_a_kill(cluster, client)
    assert stream.killed
    # The scheduler saw the killed worker's points die with it (and reran them elsewhere).
    assert cluster.scheduler.task_prefixes['run_task'].suspicious >= 1
    study(STUDY).render(result, tmp_path)
    local = local_run[0]
    for name in ('robustness.csv', 'robustness_deviation.csv'):
        assert (tmp_path / name).read_bytes() == (local / name).read_bytes(), name
    assert sum(' done: ' in line for line in stream.lines) == N_POINTS


def test_points_lost_beyond_the_allowed_failures_fail_the_study_naming_them() -> None:
    with (
        dask.config.set({'distributed.scheduler.allowed-failures': 0}),
        _cluster() as cluster,
        distributed.Client(cluster, set_as_default=False) as client,
        pytest.raises(ClusterError) as err,
    ):
        _compute_with_a_kill(cluster, client)
    msg = str(err.value)
    assert re.search(rf'\b\d+ of {N_POINTS} points lost on the dask cluster at {cluster.scheduler_address}: ', msg), msg
    assert re.search(r'(nominal|x 0\.9|x 1\.1) \(its worker died 1 time\(s\)\)', msg), msg


def test_unreachable_scheduler_is_a_clear_error_with_exit_code_2(tmp_path: Path) -> None:
    both = [str(RRSA), 'study', STUDY, '--out', str(tmp_path), '--workers', '2', '--scheduler', 'tcp://127.0.0.1:9']
    proc = subprocess.run(both, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert 'not allowed with argument' in proc.stderr
    bad = [str(RRSA), 'study', STUDY, '--out', str(tmp_path), '--scheduler', 'HOST']
    proc = subprocess.run(bad, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "--scheduler wants tcp://HOST:PORT, got 'HOST'" in proc.stderr
    assert 'Traceback' not in proc.stderr
    proc = subprocess.run(
        [str(RRSA), 'study', STUDY, '--out', str(tmp_path), '--scheduler', 'tcp://127.0.0.1:9'],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert 'cannot reach the dask scheduler at tcp://127.0.0.1:9' in proc.stderr
    assert 'Traceback' not in proc.stderr


def test_ctrl_c_inside_the_cluster_block_silences_the_clients_late_tracebacks(caplog: pytest.LogCaptureFixture) -> None:
    """After Ctrl-C the client's pending gathers fail in its event-loop thread ("Stream is closed"),
    which tornado logs with a traceback per point (seen once in a fresh-clone run's stderr): after the
    block, no such record reaches a handler."""
    import logging

    with _cluster() as cluster:
        try:
            with pytest.raises(KeyboardInterrupt), on_scheduler(cluster.scheduler_address):
                raise KeyboardInterrupt
            caplog.clear()  # not caplog.at_level: it would lift logging.disable for the block
            logging.getLogger('tornado.application').error('Exception in callback: Stream is closed')
            logging.getLogger('distributed.client').error('gather failed')
            assert caplog.records == []
        finally:
            logging.disable(logging.NOTSET)  # the process exits after a Ctrl-C; this test's process goes on
        logging.getLogger('tornado.application').error('logged again after the test')
        assert [r.getMessage() for r in caplog.records] == ['logged again after the test']
