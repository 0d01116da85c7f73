"""Signals of a recorded run, read back from its bag with rosbags alone (no rclpy).

The per-step loop topics are decoded with the contract's fixed-layout codecs into arrays
indexed by step; the result carries the same signal names as the engine (see
:mod:`rrsa_hil.sim.engine`), so :func:`rrsa_hil.sim.metrics.compute_metrics` gives the same numbers
from a bag as from an in-process run.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag2 import Reader

from rrsa_hil.errors import HilError
from rrsa_msgs_py import contract as C

#: topic -> signal names of the decoded values (None: not kept).
FIELDS: dict[str, tuple[str | None, ...]] = {
    C.TOPIC_ROAD: ('zr', 'w', None),
    C.TOPIC_REFERENCE: ('theta_ref', None, 'omega_ref', None, None, None),
    C.TOPIC_QC_STATE: ('zs', 'zu', None, 'vs', 'vu', None, 'acc_s', 'acc_u', None, None, None, 'tyre_force'),
    C.TOPIC_MEASURED: ('theta_out', 'omega_out', 'rrsa_torque'),
    C.TOPIC_LOAD_CELL: ('load_cell', None, None, None, None, None),
    C.TOPIC_DAMPER_FORCE: (None, None, 'force', None, None, None),
    C.TOPIC_KOLLMORGEN_CURRENT: ('koll_current', 'koll_request', 'theta_target'),
    C.TOPIC_RRSA_CURRENT: ('rrsa_current', None, None),
    C.TOPIC_POWER_MECH: ('p_mech', 'e_mech', None),
    C.TOPIC_POWER_ELEC: ('p_elec', 'e_elec', None),
    C.TOPIC_POWER_LOSS: ('p_loss', 'e_loss', None),
}


@dataclass
class BagRun:
    """Arrays by signal name (shape (steps,)), message counts by topic, damping events
    ``(effective_step, value, previous)``, steps fully recorded, and the mode."""

    signals: dict[str, np.ndarray]
    counts: dict[str, int]
    damping_events: list[tuple[int, float, float]] = field(default_factory=list)
    steps: int = 0
    mode: str = 'hil'
    duplicates: int = 0
    #: Messages of a per-step topic that are not the contract's layout or stamp (e.g. from a
    #: foreign publisher): every loop receiver refuses them, so they are counted and skipped.
    refused: int = 0


def read_bag(path: str | Path) -> BagRun:
    """Decode a run's bag (the fast MCAP path of :mod:`rrsa_hil.bag.mcap_fast` when it applies)."""
    import struct

    from rrsa_hil.bag.mcap_fast import NotFast, read_fast

    path = Path(path)
    if not path.exists():
        msg = f'bag {path} not found'
        raise HilError(msg)
    if path.is_dir():
        try:
            return read_fast(path)  # type: ignore[no-any-return]
        except (NotFast, OSError, ValueError, KeyError, IndexError, BufferError, struct.error):
            pass
    return read_bag_messages(path)


def read_bag_messages(path: Path) -> BagRun:
    """Decode a run's bag message by message through rosbags (any storage, refuses foreign layouts)."""
    rows: dict[str, dict[int, tuple[Any, ...]]] = {t: {} for t in FIELDS}
    counts: dict[str, int] = {}
    events: list[tuple[int, float, float]] = []
    dup = 0
    refused = 0
    with Reader(path) as reader:
        for conn, _, raw in reader.messages():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            if conn.topic in FIELDS:
                try:
                    k, *vals = C.CODECS[conn.topic].decode(raw)
                except ValueError:  # other frame/joint names or an off-grid stamp (StampError)
                    refused += 1
                    continue
                if k in rows[conn.topic]:
                    dup += 1
                rows[conn.topic][k] = tuple(vals)
            elif conn.topic == C.TOPIC_DAMPING:
                k, value, _, prev = C.CODECS[C.TOPIC_DAMPING].decode(raw)
                events.append((k, value, prev))
    mode = 'hil' if counts.get(C.TOPIC_MEASURED) else 'vehicle'
    present = [t for t in FIELDS if rows[t]]
    steps = min((len(rows[t]) for t in present), default=0)
    sig: dict[str, np.ndarray] = {}
    for topic in present:
        data = rows[topic]
        arr = np.array([data[k] for k in range(steps) if k in data], dtype=float)
        if len(arr) != steps:
            msg = f'bag {path}: topic {topic} has gaps in steps 0..{steps - 1}'
            raise HilError(msg)
        for j, name in enumerate(FIELDS[topic]):
            if name is not None:
                sig[name] = arr[:, j]
    if mode == 'hil' and 'load_cell' in sig:
        sig['force'] = -sig['load_cell'] * _tau_ratio(path)
    return BagRun(sig, counts, sorted(events), steps, mode, dup, refused)


def _tau_ratio(path: Path) -> float:
    """tau_bench / tau_qc of the run (from params.yaml beside the bag, else the defaults)."""
    import yaml

    params = _params_file(path)
    tb, tq = 0.125, 0.115
    if params.is_file():
        data = yaml.safe_load(params.read_text()) or {}
        tb = data.get('bench_plant', {}).get('ros__parameters', {}).get('tau_bench', tb)
        tq = data.get('quarter_car', {}).get('ros__parameters', {}).get('tau_qc', tq)
    return float(tb) / float(tq)


def metrics_of(run: BagRun, static_load: float, current_limit: float | None) -> dict[str, Any]:
    """The metrics JSON of a bag's run."""
    from rrsa_hil.sim.engine import DIVERGENCE_DEFLECTION
    from rrsa_hil.sim.metrics import compute_metrics

    sig = run.signals
    diverged = not all(np.all(np.isfinite(v)) for v in sig.values())
    if 'zs' in sig:
        # The engine's criterion: the run stops at the first step beyond the physical travel.
        out = np.flatnonzero(~(np.abs(sig['zs'] - sig['zu']) < DIVERGENCE_DEFLECTION))
        if len(out):
            diverged = True
            sig = {k: v[: out[0] + 1] for k, v in sig.items()}
    return compute_metrics(sig, run.mode, float(C.STEP_HZ), static_load, current_limit, diverged)


def params_of(path: str | Path) -> Mapping[str, Any]:
    """node -> parameters of the run (params.yaml beside the bag), {} if absent."""
    import yaml

    p = _params_file(Path(path))
    if not p.is_file():
        return {}
    data = yaml.safe_load(p.read_text()) or {}
    return {node: v.get('ros__parameters', {}) for node, v in data.items()}


def _params_file(bag: Path) -> Path:
    """rrsa_params.yaml inside the bag (copied there by the run script), else params.yaml beside it."""
    inside = bag / 'rrsa_params.yaml'
    return inside if inside.is_file() else bag.parent / 'params.yaml'
