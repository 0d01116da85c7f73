"""Recovery of a bag whose recorder died before closing it (SIGKILL, power loss).

What the recorder guarantees (see :mod:`rrsa_hil.recorder_node`): every 0.25 s of wall
clock it closes its MCAP chunk and flushes the file (sqlite3: commits), so a crash loses at
most the messages received in the last 0.25 s. Such a bag has no summary, footer or
``metadata.yaml``, which rosbags (and ``ros2 bag play``) need. :func:`repair_bag` reads the
records that made it to disk (MCAP: a streaming read that stops at the truncated tail;
sqlite3: the committed rows), writes a complete bag in place, and keeps the original file
beside it as ``<bag>.partial/``: nothing is lost.
"""

from __future__ import annotations

import shutil
import sqlite3
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from .errors import HilError


@dataclass(frozen=True)
class Repair:
    """Outcome: messages recovered per topic, the original kept at ``partial``, storage kind."""

    counts: dict[str, int]
    partial: Path
    storage: str


def needs_repair(bag: Path) -> bool:
    """True when the bag directory has a storage file but no metadata.yaml."""
    return bag.is_dir() and not (bag / 'metadata.yaml').exists() and any(
        p.suffix in ('.mcap', '.db3') for p in bag.iterdir())


def _mcap_messages(path: Path) -> Iterator[tuple[str, str, int, bytes]]:
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    with path.open('rb') as fh:
        try:
            for rec in StreamReader(fh).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Channel):
                    channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ''))
                elif isinstance(rec, Message) and rec.channel_id in channels:
                    topic, typ = channels[rec.channel_id]
                    yield topic, typ, rec.log_time, bytes(rec.data)
        except (McapError, EOFError, ValueError, OSError):
            return  # the truncated tail of a crashed recording


def _sqlite_messages(path: Path) -> Iterator[tuple[str, str, int, bytes]]:
    con = sqlite3.connect(f'file:{path}?mode=ro', uri=True)
    try:
        topics = {tid: (name, typ) for tid, name, typ in con.execute('SELECT id, name, type FROM topics')}
        for tid, ts, data in con.execute('SELECT topic_id, timestamp, data FROM messages ORDER BY timestamp'):
            name, typ = topics[tid]
            yield name, typ, int(ts), bytes(data)
    finally:
        con.close()


def repair_bag(bag: Path) -> Repair:
    """Rewrite a crashed bag as a complete one (same storage kind), keeping the original."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    files = [p for p in bag.iterdir() if p.suffix in ('.mcap', '.db3')]
    if not files:
        msg = f'bag {bag}: no .mcap or .db3 file to recover'
        raise HilError(msg)
    src = files[0]
    storage = 'mcap' if src.suffix == '.mcap' else 'sqlite3'
    partial = bag.with_name(bag.name + '.partial')
    if partial.exists():
        shutil.rmtree(partial)
    bag.rename(partial)
    src = partial / src.name
    messages = _mcap_messages(src) if storage == 'mcap' else _sqlite_messages(src)
    typestore = get_typestore(Stores.ROS2_JAZZY)
    counts: dict[str, int] = {}
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    with Writer(bag, version=9, storage_plugin=plugin) as writer:
        conns = {}
        for topic, typ, t_ns, data in messages:
            conn = conns.get(topic)
            if conn is None:
                conn = conns[topic] = writer.add_connection(topic, typ, typestore=typestore)
                counts[topic] = 0
            writer.write(conn, t_ns, data)
            counts[topic] += 1
    for extra in partial.iterdir():
        if extra.suffix not in ('.mcap', '.db3', '.yaml') or extra.name == 'rrsa_params.yaml':
            shutil.copy(extra, bag / extra.name)
    return Repair(counts, partial, storage)
