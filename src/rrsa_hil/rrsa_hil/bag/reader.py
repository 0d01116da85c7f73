"""Signals of a recorded run, read back from its bag with rosbags alone (no rclpy).

The per-step loop topics are decoded with the contract's fixed-layout codecs into arrays
indexed by step; the result carries the same signal names as the engine (see
:mod:`rrsa_hil.bag.layout`), so :func:`rrsa_hil.sim.metrics.compute_metrics` gives the same
numbers from a bag as from an in-process run. (The bag's messages themselves are
:func:`rrsa_hil.bag.io.read_messages`'.)
"""

from __future__ import annotations

import re
import struct
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag2 import Reader

from rrsa_hil.bag.io import iter_messages
from rrsa_hil.bag.layout import FIELDS, BagRun, Rows, assemble, params_file, params_of
from rrsa_hil.bag.mcap_check import first_damage
from rrsa_hil.bag.mcap_fast import NotFast, read_fast
from rrsa_hil.bag.metadata import bag_path_problem, check_bag_files
from rrsa_hil.errors import HilError
from rrsa_hil.sim.engine import DIVERGENCE_DEFLECTION
from rrsa_hil.sim.metrics import compute_metrics, trip_json
from rrsa_msgs_py import contract as C

__all__ = [
    'FIELDS',
    'BagDamagedError',
    'BagRun',
    'metrics_of',
    'params_file',
    'params_of',
    'read_bag_messages',
    'read_run',
    'read_timing',
    'read_trip',
]


class BagDamagedError(HilError):
    """A bag's MCAP is cut or damaged (the message says where and how to repair it)."""


def _raise_if_damaged(path: Path, *, chunks: bool) -> None:
    """:class:`BagDamagedError` when an MCAP file of bag directory ``path`` is cut or damaged
    (:func:`rrsa_hil.bag.mcap_check.first_damage`; ``chunks``: decompress and CRC every chunk too)."""
    if path.is_dir():
        bad = first_damage(path, chunks=chunks)
        if bad is not None:
            raise BagDamagedError(bad.line(path))


def read_run(path: str | Path) -> BagRun:
    """Decode a run's bag (the fast MCAP path of :mod:`rrsa_hil.bag.mcap_fast` when it applies).

    The MCAP's structure is checked first (magic, records, summary, footer: cheap, no decompression),
    the chunks' CRCs as they are decompressed; a cut or damaged file raises :class:`BagDamagedError`
    with one line naming the byte and the repair (``rrsa bag repair``), whatever metadata.yaml says.
    Then metadata.yaml (:func:`rrsa_hil.bag.metadata.check_bag_files`): a missing or garbage one, or
    one that does not list exactly the storage files of the folder, raises
    :class:`rrsa_hil.bag.metadata.MetadataError` (one line: the file, the field, the repair). A path
    that is a symlink loop (or a symlink to nothing) is named as one.
    """
    path = Path(path)
    problem = bag_path_problem(path)
    if problem is not None:
        msg = f'bag {problem}'
        raise HilError(msg)
    if not path.exists():
        msg = f'bag {path} not found'
        raise HilError(msg)
    _raise_if_damaged(path, chunks=False)
    if path.is_dir():
        check_bag_files(path)  # metadata.yaml a bag's, listing exactly the storage files there
        try:
            return read_fast(path)
        except (NotFast, OSError, ValueError, KeyError, IndexError, BufferError, struct.error):
            pass
        except Exception:
            _raise_if_damaged(path, chunks=True)  # a chunk that does not decompress (ZstdError): say where
            raise
    try:
        return read_bag_messages(path)
    except HilError:
        raise
    except Exception:
        _raise_if_damaged(path, chunks=True)  # rosbags' "Chunk checksum mismatch" and the like
        raise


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


#: The values bench_plant's ERROR /diagnostics status carries on an interlock trip.
TRIP_VALUES = ('trip_cause', 'trip_step', 'trip_time_s')
_TRIP_TEXT = re.compile(r'at step (\d+) \(t = ([0-9.eE+-]+) s\)')


def read_trip(path: str | Path) -> dict[str, Any] | None:
    """The interlock trip recorded in a bag (bench_plant's ERROR /diagnostics status): {cause, step,
    time s}, or None. The cause is ``None`` when the status predates the trip values (text only)."""
    found: dict[str, Any] | None = None
    try:
        for _, _, msg in iter_messages(path, [C.TOPIC_DIAGNOSTICS]):
            for st in msg.status:
                level = int.from_bytes(bytes(st.level), 'little') if isinstance(st.level, bytes | bytearray) else int(st.level)
                if st.name != C.NODE_BENCH_PLANT or level != 2 or 'TRIP:' not in st.message:
                    continue
                values = {v.key: v.value for v in st.values}
                if all(k in values for k in TRIP_VALUES):
                    found = trip_json(values['trip_cause'], int(values['trip_step']), float(values['trip_time_s']))
                elif (m := _TRIP_TEXT.search(st.message)) is not None:
                    found = {'cause': None, 'step': int(m.group(1)), 'time': float(m.group(2))}
    except Exception:  # noqa: BLE001 - an unreadable /diagnostics is no trip; the steps still say incomplete
        return found
    return found


#: Prefix of the recorder's step-timing values in its last /diagnostics status (nodes/recorder.py).
TIMING_PREFIX = 'timing '


def read_timing(path: str | Path) -> dict[str, Any] | None:
    """The step timing the recorder wrote into the bag as it closed it (its last /diagnostics status):
    ``rate``, ``steps``, ``wall_per_step_{p50,p99,max}_us``, ``late_steps``, ``late_fraction``, ...
    (see ``rrsa_msgs_py.pacing.StepTiming``), plus ``complete``; None for a bag without it (an older
    bag, a recorder that was killed)."""
    found: dict[str, Any] | None = None
    try:
        for _, _, msg in iter_messages(path, [C.TOPIC_DIAGNOSTICS]):
            for st in msg.status:
                if st.name != C.NODE_RECORDER:
                    continue
                values = {v.key[len(TIMING_PREFIX) :]: v.value for v in st.values if v.key.startswith(TIMING_PREFIX)}
                if not values:
                    continue
                out: dict[str, Any] = {}
                for k, v in values.items():
                    try:
                        num = float(v)
                    except ValueError:
                        out[k] = v
                        continue
                    out[k] = int(num) if num.is_integer() and k in ('steps', 'late_steps', 'late_over_period') else num
                out['complete'] = {v.key: v.value for v in st.values}.get('complete') == 'True'
                found = out
    except Exception:  # noqa: BLE001 - an unreadable /diagnostics has no timing; the run's figures still stand
        return found
    return found


def metrics_of(
    run: BagRun,
    static_load: float,
    current_limit: float | None,
    weighting: str = 'thesis',
    expected_steps: int | None = None,
    trip: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The metrics JSON of a bag's run (``weighting``: the comfort weighting, thesis|iso2631;
    ``expected_steps``: the steps of the run's duration, None if unknown; ``trip``: :func:`read_trip`)."""
    sig = run.signals
    diverged = not all(np.all(np.isfinite(v)) for v in sig.values())
    if 'zs' in sig:
        # The engine's criterion: the run stops at the first step beyond the physical travel.
        out = np.flatnonzero(~(np.abs(sig['zs'] - sig['zu']) < DIVERGENCE_DEFLECTION))
        if len(out):
            diverged = True
            sig = {k: v[: out[0] + 1] for k, v in sig.items()}
    return compute_metrics(sig, run.mode, float(C.STEP_HZ), static_load, current_limit, diverged, weighting, expected_steps, trip)
