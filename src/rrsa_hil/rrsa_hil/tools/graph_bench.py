"""Graph speed figures for scripts/bench.sh: lockstep steps per second over a 10 s scenario."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

from rrsa_hil.config.scenario import load
from rrsa_hil.graph.runner import GraphRun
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
    rt = measure_roundtrip_us()
    out['rclpy_roundtrip_us'] = rt['median_us']
    out['rclpy_roundtrip_detail'] = rt
    return out
