"""A run with --live: a Foxglove WebSocket client sees the channels and the bag's values at the same steps."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import time
from pathlib import Path

import graphkit as gk
import numpy as np
import pytest

from rrsa_hil.bag.reader import read_run
from rrsa_hil.bag.runfiles import STATS_FILE
from rrsa_hil.nodes.live_view import CHANNELS, LOG_TOPIC
from rrsa_hil.tools.live_client import LiveClient
from rrsa_msgs_py import contract as C

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[3]
EVERY = round(C.STEP_HZ / 200.0)


def _descendants(root: int) -> list[tuple[int, str]]:
    """(pid, command line) of every process below ``root`` (the nodes run in process groups of their own)."""
    rows = subprocess.run(['ps', '-ww', '-eo', 'pid=,ppid=,args='], capture_output=True, text=True, check=True).stdout
    procs = [(int(p), int(pp), a) for p, pp, a in (line.split(None, 2) for line in rows.splitlines() if line.strip())]
    found, frontier = [], {root}
    while frontier:
        kids = [(p, a) for p, pp, a in procs if pp in frontier]
        found += kids
        frontier = {p for p, _ in kids}
    return found


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


@pytest.mark.parametrize(
    'extra', [[], ['--compose', 'all', '--rate', '1.0']], ids=['full_speed_processes', 'paced_real_time_composed']
)
def test_a_live_run_serves_the_bags_values_to_a_foxglove_client(
    ros_env: dict[str, str], tmp_path: Path, extra: list[str]
) -> None:
    port = _free_port()
    out = tmp_path / 'run'
    cmd = ['bash', str(ROOT / 'scripts' / 'run_graph.sh'), 'iso_b_70', '--duration', '1.5', '--no-plots', '--out', str(out)]
    cmd += extra
    proc = subprocess.Popen([*cmd, '--live', str(port)], env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        client = LiveClient(f'ws://127.0.0.1:{port}', timeout=60.0)
        client.wait_channels([*CHANNELS, LOG_TOPIC], timeout=30.0)
        client.subscribe(['/live/tracking', '/live/load_cell', LOG_TOPIC])
        # Until the run ends and the run script stops the live view (the server closes the connection).
        client.run(time.monotonic() + 300.0)
        close_code = client.close_code
        client.close()
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    assert json.loads(stdout.strip().splitlines()[-1])['complete'] is True
    assert client.got.channels['/live/tracking']['encoding'] == 'json'
    # The view said goodbye: a close frame with a status (1001, going away), not 1005 or a cut.
    assert close_code in (1000, 1001), close_code
    # The view's log counts what it advertised (the signals' channels and the log's).
    advertised = len(client.got.channels)
    assert advertised == len(CHANNELS) + 1
    assert f'({advertised} channels: ' in (out / 'logs' / 'live_view.log').read_text()
    sig = read_run(out / 'bag').signals
    tracking = client.got.messages['/live/tracking']
    # Best-effort: the first steps may go by before the subscription is matched; most must be there.
    n_due = len(sig['theta_ref']) // EVERY + 1
    assert len(tracking) > n_due // 2, (len(tracking), n_due)
    for log_time, m in tracking:
        k = m['step']
        assert k % EVERY == 0
        assert log_time == k * C.STEP_NS
        assert m['theta_ref'] == sig['theta_ref'][k]
        assert m['theta_out'] == sig['theta_out'][k]
        assert m['error'] == pytest.approx(sig['theta_out'][k] - sig['theta_ref'][k], rel=1e-12, abs=1e-15)
    steps = [m['step'] for _, m in tracking]
    assert steps == sorted(steps)
    for _, m in client.got.messages['/live/load_cell']:
        assert m['force'] == sig['load_cell'][m['step']]
    assert client.got.raw.get(LOG_TOPIC), 'no diagnostics log message'
    assert np.isfinite([m['error'] for _, m in tracking]).all()
    if '--rate' in extra:  # paced: the view watched a run that took its simulated time on the wall clock
        stats = json.loads((out / STATS_FILE).read_text())
        assert stats['wall_s'] >= 1.5 * 0.999 and stats['timing']['rate'] == 1.0


def test_a_live_view_that_dies_mid_run_costs_the_run_nothing(ros_env: dict[str, str], tmp_path: Path) -> None:
    """The live view is killed while the loop runs: the run script says so and the run completes
    (exit 0, every step). A port that is busy before the start is refused in one line instead
    (test/hil/cli/test_bad_input.py)."""
    out = tmp_path / 'run'
    cmd = ['bash', str(ROOT / 'scripts' / 'run_graph.sh'), 'iso_b_70', '--duration', '2', '--no-plots', '--out', str(out)]
    proc = subprocess.Popen(
        [*cmd, '--live', str(_free_port())],
        env=ros_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        gk.wait_step(out, 400, alive=gk.procs_alive([proc]))
        live = [pid for pid, args in _descendants(proc.pid) if args.split()[1:2] and args.split()[1].endswith('/live_view')]
        assert live, f'no live view process under the run script {proc.pid}: {_descendants(proc.pid)}'
        for pid in live:
            os.kill(pid, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    assert proc.returncode == 0, stderr
    metrics = json.loads(stdout.strip().splitlines()[-1])
    assert metrics['complete'] is True
    assert metrics['steps'] == 2 * C.STEP_HZ + 1
    assert 'live view ended' in stderr
