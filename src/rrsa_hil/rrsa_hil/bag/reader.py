"""Signals of a recorded run, read back from its bag with rosbags alone (no rclpy).

The per-step loop topics are decoded with the contract's fixed-layout codecs into arrays
indexed by step; the result carries the same signal names as the engine (see
:mod:`rrsa_hil.bag.layout`), so :func:`rrsa_hil.sim.metrics.compute_metrics` gives the same
numbers from a bag as from an in-process run. (The bag's messages themselves are
:func:`rrsa_hil.bag.io.read_messages`'.)
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag2 import Reader

from rrsa_hil.bag.layout import FIELDS, BagRun, Rows, assemble, params_file, params_of
from rrsa_hil.bag.mcap_fast import NotFast, read_fast
from rrsa_hil.errors import HilError
from rrsa_hil.sim.engine import DIVERGENCE_DEFLECTION
from rrsa_hil.sim.metrics import compute_metrics
from rrsa_msgs_py import contract as C

__all__ = ['FIELDS', 'BagRun', 'metrics_of', 'params_file', 'params_of', 'read_bag_messages', 'read_run']


def read_run(path: str | Path) -> BagRun:
    """Decode a run's bag (the fast MCAP path of :mod:`rrsa_hil.bag.mcap_fast` when it applies)."""
    path = Path(path)
    if not path.exists():
        msg = f'bag {path} not found'
        raise HilError(msg)
    if path.is_dir():
        try:
            return read_fast(path)
        except (NotFast, OSError, ValueError, KeyError, IndexError, BufferError, struct.error):
            pass
    return read_bag_messages(path)


def read_bag_messages(path: Path) -> BagRun:
    """Decode a run's bag message by message through rosbags (any storage, refuses foreign layouts)."""
    by_step: dict[str, dict[int, tuple[Any, ...]]] = {t: {} for t in FIELDS}
    counts: dict[str, int] = {}
    events: list[tuple[int, float, float]] = []
    dup = 0
    refused = 0
    damping = C.CODECS[C.TOPIC_DAMPING]
    with Reader(path) as reader:
        for conn, _, raw in reader.messages():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            if conn.topic in FIELDS:
                try:
                    k, *vals = C.CODECS[conn.topic].decode(raw)
                except ValueError:  # other frame/joint names or an off-grid stamp (StampError)
                    refused += 1
                    continue
                box = by_step[conn.topic]
                if k in box:
                    dup += 1
                box[k] = tuple(vals)  # the last message of a step wins
            elif conn.topic == C.TOPIC_DAMPING:
                k, v = damping.decode_named(raw)
                events.append((k, v['damping'], v['previous']))
    rows: dict[str, Rows] = {}
    for topic, box in by_step.items():
        if box:
            ks = sorted(box)
            rows[topic] = (np.array(ks, dtype=np.int64), np.array([box[k] for k in ks], dtype=float))
    return assemble(path, rows, counts, events, dup, refused)


def metrics_of(run: BagRun, static_load: float, current_limit: float | None, weighting: str = 'thesis') -> dict[str, Any]:
    """The metrics JSON of a bag's run (``weighting``: the comfort weighting, thesis|iso2631)."""
    sig = run.signals
    diverged = not all(np.all(np.isfinite(v)) for v in sig.values())
    if 'zs' in sig:
        # The engine's criterion: the run stops at the first step beyond the physical travel.
        out = np.flatnonzero(~(np.abs(sig['zs'] - sig['zu']) < DIVERGENCE_DEFLECTION))
        if len(out):
            diverged = True
            sig = {k: v[: out[0] + 1] for k, v in sig.items()}
    return compute_metrics(sig, run.mode, float(C.STEP_HZ), static_load, current_limit, diverged, weighting)
