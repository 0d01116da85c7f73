"""Graph speed figures for scripts/bench.sh: lockstep steps per second over a 10 s scenario."""

from __future__ import annotations

import json
import os
import socket
import tempfile
import threading
from pathlib import Path
from typing import Any

from rrsa_hil.config.scenario import load
from rrsa_hil.graph.runner import GraphRun
from rrsa_hil.tools.live_client import LiveClient, LiveClientError
from rrsa_hil.tools.roundtrip import measure_roundtrip_us


def graph_figures(duration: float = 10.0) -> dict[str, Any]:
    """graph_steps_per_second, graph_realtime_factor (HIL iso_b_70) and rclpy_roundtrip_us."""
    out: dict[str, Any] = {}
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    with tempfile.TemporaryDirectory() as tmp:
        cfg = load('iso_b_70', {'duration': duration})
        with GraphRun(cfg, Path(tmp) / 'run', env=env, quiet=True) as run:
            code, message = run.wait(timeout=max(600.0, duration * 400.0))
        stats = json.loads((Path(tmp) / 'run' / 'logs' / 'recorder_stats.json').read_text())
        out['graph_steps_per_second'] = stats['steps_per_second']
        out['graph_realtime_factor'] = stats['realtime_factor']
        out['graph_run_ok'] = code == 0
    out.update(live_overhead(duration, out['graph_steps_per_second']))
    rt = measure_roundtrip_us()
    out['rclpy_roundtrip_us'] = rt['median_us']
    out['rclpy_roundtrip_detail'] = rt
    return out


def _watch(port: int, stop: threading.Event, got: dict[str, int]) -> None:
    """A Foxglove client subscribed to every channel of the live view, reading until ``stop``."""
    try:
        client = LiveClient(f'ws://127.0.0.1:{port}', timeout=60.0)
        client.wait_channels(['/live/tracking'], timeout=60.0)
        client.subscribe(sorted(client.got.channels))
        while not stop.is_set() and client.poll(0.2):
            pass
        got['messages'] = sum(len(m) for m in client.got.messages.values())
        client.close()
    except LiveClientError:
        got['messages'] = -1


def live_overhead(duration: float, base_steps_per_second: float) -> dict[str, Any]:
    """graph_live_overhead: 1 - (steps/s with --live and one client connected) / (steps/s without)."""
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        port = int(sock.getsockname()[1])
    stop = threading.Event()
    got: dict[str, int] = {}
    with tempfile.TemporaryDirectory() as tmp:
        cfg = load('iso_b_70', {'duration': duration})
        watcher = threading.Thread(target=_watch, args=(port, stop, got), daemon=True)
        with GraphRun(cfg, Path(tmp) / 'run', env=env, quiet=True, live_port=port) as run:
            watcher.start()
            code, _ = run.wait(timeout=max(600.0, duration * 400.0))
            stop.set()
            watcher.join(timeout=5.0)
        stats = json.loads((Path(tmp) / 'run' / 'logs' / 'recorder_stats.json').read_text())
    live = float(stats['steps_per_second'])
    return {
        'graph_live_steps_per_second': live,
        'graph_live_overhead': 1.0 - live / base_steps_per_second,
        'graph_live_client_messages': got.get('messages', 0),
        'graph_live_run_ok': code == 0,
    }
