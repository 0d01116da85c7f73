"""rosbag2 bags written and read with rosbags (no rclpy needed): MCAP (default) or sqlite3.

Writing
-------
:class:`BagWriter` wraps ``rosbags.rosbag2.Writer`` (bag format **version 9**, what Jazzy's
rosbag2 writes, with offered QoS profiles as a list; MCAP profile ``ros2``, schemas
``ros2msg``, message encoding ``cdr``: the layout ``ros2 bag play`` / ``ros2 bag info`` and the
``mcap`` tooling read)::

    with BagWriter(path, 'mcap', topics=[('/rrsa/measured', 'sensor_msgs/msg/JointState')]) as bag:
        bag.write_raw('/rrsa/measured', t_ns, cdr_bytes)   # bytes from a raw=True subscription
        bag.write('/rrsa/measured', t_ns, rosbags_msg)     # a rosbags message object

* The offered QoS stored per topic defaults to the contract's profile for known topics.
* **Crash safety.** rosbags' MCAP writer has no chunk-size option: it buffers a chunk of
  1 MiB in memory (schemas and channels included) and writes the summary, footer and
  ``metadata.yaml`` only on ``close()``; its sqlite3 writer commits only on ``close()``. So a
  killed recorder would lose up to 1 MiB (MCAP) or everything (sqlite3). BagWriter therefore
  closes the MCAP chunk itself every ``chunk_size`` bytes (default 256 KiB, about 0.2 s of the
  4 kHz graph) or ``flush_interval`` seconds, and flushes the file (``fsync`` optional); for
  sqlite3 it commits at the same points. What was flushed survives a SIGKILL, and
  :func:`recover_bag` rewrites it into a complete bag (index, summary, metadata.yaml).
* **Exceptions.** Leaving the ``with`` block by an exception still *closes* the bag (index and
  metadata written, data kept) and re-raises; ``close()`` is idempotent.
* **Compression**: ``compression='zstd'`` compresses each MCAP chunk (rosbag2's storage-level
  compression; every MCAP reader, rosbags and ``ros2 bag play`` read it). BagWriter's own default
  is off; the recorder and :func:`recover_bag` turn it on (the run's signals compress ~3:1, see the
  README "Speed" section). Message-level or file-level compression are not offered: ``ros2 bag
  play`` handles them but the mcap tools and partial recovery do not.
* **A full disk.** A failed write or flush raises the ``OSError`` (ENOSPC; sqlite3's "database or
  disk is full" becomes one too). :meth:`BagWriter.abandon` then closes the file without a summary,
  cut back to the end of the last successful flush, so that :func:`recover_bag` reads every
  flushed message. :func:`describe_disk` names a path's file system; :func:`expected_bag_bytes`
  is what a run's bag will take (measured rates, :data:`BAG_BYTES_PER_SIM_S`).

Reading
-------
:func:`read_messages` ``-> {topic: [(t_ns, msg), ...]}`` and :func:`iter_messages` use
``rosbags.highlevel.AnyReader`` with the ROS 2 Jazzy typestore (types also come from the bag's
own definitions). Deserialisation tolerates the over-long buffers of
``rclpy.serialization.serialize_message`` (uninitialised tail after messages with empty
sequences, which rosbags alone refuses; see :func:`deserialize_lenient`). :func:`bag_info`
gives types and counts. (The run's signals, as arrays, are :func:`rrsa_hil.bag.reader`'s.)

What this needs of rosbags beyond its public API (flushing the writer's storage, the lenient
deserializer, parsing stored QoS) is in :mod:`rrsa_hil.bag.rosbags_adapter`.
"""

from __future__ import annotations

import errno
import os
import shutil
import sqlite3
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from io import BytesIO
from pathlib import Path
from typing import Any, Final

from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Qos
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore

from rrsa_hil.bag.metadata import STORAGE_SUFFIXES, storage_files
from rrsa_hil.bag.rosbags_adapter import (
    abandon_storage,
    deserialize,
    deserialize_lenient,
    fast_writer,
    flush_storage,
    offered_qos,
    storage_file,
    storage_offset,
)
from rrsa_msgs_py.contract import TOPIC_BY_NAME

#: rosbag2 metadata version written (Jazzy).
BAG_VERSION: Final = 9
DEFAULT_CHUNK_SIZE = 256 * 1024
DEFAULT_FLUSH_INTERVAL = 1.0

_typestore: Any = None


def jazzy_typestore() -> Any:
    """The ROS 2 Jazzy typestore (cached)."""
    global _typestore
    if _typestore is None:
        _typestore = get_typestore(Stores.ROS2_JAZZY)
    return _typestore


def contract_qos(topic: str) -> list[Qos]:
    """Offered QoS of a contract topic as rosbags Qos (empty list for an unknown topic)."""
    spec = TOPIC_BY_NAME.get(topic)
    return [spec.qos_spec.to_rosbags()] if spec is not None else []


TopicArg = tuple[str, str] | tuple[str, str, Any]


class BagWriter:
    """A rosbag2 bag being written (context manager). See the module docstring."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        storage: str = 'mcap',
        topics: Iterable[TopicArg] = (),
        *,
        typestore: Any = None,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        flush_interval: float | None = DEFAULT_FLUSH_INTERVAL,
        fsync: bool = False,
        compression: str | None = None,
        custom_data: dict[str, str] | None = None,
    ) -> None:
        if storage not in ('mcap', 'sqlite3'):
            raise ValueError(f"storage must be 'mcap' or 'sqlite3', got {storage!r}")
        if chunk_size <= 0:
            raise ValueError(f'chunk_size must be > 0, got {chunk_size}')
        self.path = Path(path)
        self.storage_id = storage
        self.typestore = typestore if typestore is not None else jazzy_typestore()
        self.chunk_size = int(chunk_size)
        self.flush_interval = flush_interval
        self.fsync = fsync
        self._writer = Writer(
            self.path,
            version=BAG_VERSION,
            storage_plugin=StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3,
        )
        if compression not in (None, '', 'none'):
            if compression != 'zstd' or storage != 'mcap':
                raise ValueError(f"compression must be None or 'zstd' (mcap only), got {compression!r}")
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        for key, value in (custom_data or {}).items():
            self._writer.set_custom_data(key, value)
        self._connections: dict[str, Any] = {}
        #: topic -> the MCAP fast path of rosbags_adapter.fast_writer (None: the writer's own write).
        self._fast: dict[str, Callable[[int, bytes | memoryview], None] | None] = {}
        self.counts: dict[str, int] = {}
        self._pending = 0  # bytes written since the last flush
        self._last_flush = time.monotonic()
        self._closed = False
        self._writer.open()
        self._file = storage_file(self._writer)
        #: Bytes of the MCAP file known to be on disk (end of the last successful flush).
        self._on_disk = storage_offset(self._writer)
        try:
            for t in topics:
                self.add_topic(*t)
        except BaseException:
            self._writer.close()
            raise

    # -- setup ----------------------------------------------------------------------------------

    def set_custom_data(self, key: str, value: str) -> None:
        """A ``custom_data`` entry of metadata.yaml, known only while recording (written at close)."""
        self._writer.set_custom_data(key, value)

    def add_topic(self, name: str, type_name: str, qos: Any = None) -> Any:
        """Register a topic; ``qos``: None (contract default), a QosSpec, a rosbags Qos or a list."""
        if name in self._connections:
            raise ValueError(f'topic {name} already added')
        if qos is None:
            profiles = contract_qos(name)
        elif isinstance(qos, Qos):
            profiles = [qos]
        elif hasattr(qos, 'to_rosbags'):
            profiles = [qos.to_rosbags()]
        else:
            profiles = list(qos)
        conn = self._writer.add_connection(name, type_name, typestore=self.typestore, offered_qos_profiles=profiles)
        self._connections[name] = conn
        self._fast[name] = fast_writer(self._writer, conn)
        self.counts[name] = 0
        return conn

    @property
    def topics(self) -> list[str]:
        return list(self._connections)

    # -- writing --------------------------------------------------------------------------------

    def write_raw(self, topic: str, t_ns: int, cdr: bytes | bytearray | memoryview) -> None:
        """Write serialized CDR bytes (with the 4-byte encapsulation header) at ``t_ns``."""
        try:
            fast = self._fast[topic]
        except KeyError:
            raise KeyError(f'topic {topic} was not added to the bag') from None
        data = cdr if isinstance(cdr, bytes | memoryview) else bytes(cdr)
        if fast is not None:
            fast(t_ns, data)
        else:
            self._writer.write(self._connections[topic], t_ns, data)
        self.counts[topic] += 1
        self._pending += len(cdr) + 31  # MCAP message record overhead
        if self._pending >= self.chunk_size or (
            self.flush_interval is not None
            and self.counts[topic] % 64 == 0
            and time.monotonic() - self._last_flush >= self.flush_interval
        ):
            self.flush()

    def write(self, topic: str, t_ns: int, msg: Any) -> None:
        """Serialize a rosbags message object with the typestore and write it."""
        conn = self._connections.get(topic)
        if conn is None:
            raise KeyError(f'topic {topic} was not added to the bag')
        self.write_raw(topic, t_ns, self.typestore.serialize_cdr(msg, conn.msgtype))

    def flush(self) -> None:
        """Put everything written so far on disk (MCAP: close the chunk; sqlite3: commit)."""
        if self._closed:
            return
        flush_storage(self._writer, self.fsync)
        self._on_disk = storage_offset(self._writer)
        self._pending = 0
        self._last_flush = time.monotonic()

    # -- closing --------------------------------------------------------------------------------

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Write index, summary and metadata.yaml (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.close()
        except BaseException:
            # A full disk: release the file (an open handle would keep its space taken after a delete).
            abandon_storage(self._writer, None)
            raise

    def abandon(self) -> None:
        """After a failed write (disk full): close without summary or metadata.yaml, the file cut back to
        its last successful flush (what :func:`recover_bag` reads). Never raises; idempotent."""
        if self._closed:
            return
        self._closed = True
        abandon_storage(self._writer, self._on_disk)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def storage_file(self) -> Path:
        """The .mcap / .db3 file inside the bag directory."""
        return self._file if self._file is not None else self.path


# ---------------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------------


def _open(path: str | os.PathLike[str]) -> AnyReader:
    return AnyReader([Path(path)], default_typestore=jazzy_typestore())


def iter_messages(
    path: str | os.PathLike[str],
    topics: Sequence[str] | None = None,
    *,
    raw: bool = False,
    start: int | None = None,
    stop: int | None = None,
) -> Iterator[tuple[str, int, Any]]:
    """``(topic, t_ns, msg)`` in time order; ``raw=True`` yields the CDR bytes instead."""
    with _open(path) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        if not conns:
            return
        for conn, t_ns, data in reader.messages(connections=conns, start=start, stop=stop):
            yield conn.topic, t_ns, (bytes(data) if raw else deserialize(reader, data, conn.msgtype))


def read_messages(
    path: str | os.PathLike[str], topics: Sequence[str] | None = None, *, raw: bool = False
) -> dict[str, list[tuple[int, Any]]]:
    """``{topic: [(t_ns, msg), ...]}`` (every topic of the bag present, possibly empty)."""
    with _open(path) as reader:
        out: dict[str, list[tuple[int, Any]]] = {c.topic: [] for c in reader.connections if topics is None or c.topic in topics}
    for topic, t_ns, msg in iter_messages(path, topics, raw=raw):
        out[topic].append((t_ns, msg))
    return out


def bag_info(path: str | os.PathLike[str]) -> dict[str, tuple[str, int]]:
    """``{topic: (type_name, message count)}``."""
    with _open(path) as reader:
        info: dict[str, tuple[str, int]] = {}
        for c in reader.connections:
            typ, n = info.get(c.topic, (c.msgtype, 0))
            info[c.topic] = (typ, n + c.msgcount)
        return info


# ---------------------------------------------------------------------------------------------
# Recovery of a bag whose writer died (no summary / metadata.yaml)
# ---------------------------------------------------------------------------------------------


#: What a salvage holds: channels ``{id: (topic, type, offered QoS text)}`` and messages ``(channel id, log
#: time ns, data)`` in file order.
Salvage = tuple[dict[int, tuple[str, str, str]], list[tuple[int, int, bytes]]]


def _salvage_mcap(file: Path, end: int | None = None) -> Salvage:
    """The records of ``file``'s first ``end`` bytes (None: all) that are whole: a streaming read that
    stops at the first record it cannot read (a cut tail)."""
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str, str]] = {}
    msgs: list[tuple[int, int, bytes]] = []
    with file.open('rb') as f:
        data = BytesIO(f.read() if end is None else f.read(end))
    try:
        for rec in StreamReader(data, skip_magic=False).records:
            if isinstance(rec, Schema):
                schemas[rec.id] = rec.name
            elif isinstance(rec, Channel):
                qos = rec.metadata.get('offered_qos_profiles', '')
                channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ''), qos)
            elif isinstance(rec, Message) and rec.channel_id in channels:
                msgs.append((rec.channel_id, rec.log_time, bytes(rec.data)))
    except Exception:  # noqa: BLE001, S110 - truncated tail: keep what was complete
        pass
    return channels, msgs


def _salvage_sqlite(file: Path) -> Salvage:
    con = sqlite3.connect(f'file:{file}?mode=ro', uri=True)
    try:
        channels = {
            int(i): (name, typ, qos)
            for i, name, typ, qos in con.execute('SELECT id, name, type, offered_qos_profiles FROM topics')
        }
        msgs = [
            (int(c), int(t), bytes(d)) for c, t, d in con.execute('SELECT topic_id, timestamp, data FROM messages ORDER BY id')
        ]
    finally:
        con.close()
    return channels, msgs


def storage_of(path: str | os.PathLike[str]) -> tuple[str, Path]:
    """(``'mcap'`` | ``'sqlite3'``, the first storage file) of bag directory ``path`` (in reading order,
    :func:`rrsa_hil.bag.metadata.storage_files`); FileNotFoundError without one."""
    files = storage_files(Path(path))
    if not files:
        raise FileNotFoundError(f'no .mcap or .db3 file in {path}')
    return STORAGE_SUFFIXES[files[0].suffix], files[0]


def _merge(parts: Sequence[Salvage]) -> Salvage:
    """One salvage of the salvages of several storage files of a bag (its split files, in reading order):
    a topic's channels (same topic, type and QoS) become one, messages stay in file order."""
    ids: dict[tuple[str, str, str], int] = {}
    channels: dict[int, tuple[str, str, str]] = {}
    msgs: list[tuple[int, int, bytes]] = []
    for part_channels, part_msgs in parts:
        remap = {}
        for cid, chan in part_channels.items():
            new = ids.setdefault(chan, len(ids) + 1)
            channels[new] = chan
            remap[cid] = new
        msgs += [(remap[cid], t, d) for cid, t, d in part_msgs if cid in remap]
    return channels, msgs


def salvage(
    path: str | os.PathLike[str], ends: Mapping[str, int] | None = None, files: Sequence[Path] | None = None
) -> tuple[str, Salvage]:
    """(storage kind, what can be read) of bag directory ``path``: every storage file of it in reading
    order (:func:`rrsa_hil.bag.metadata.storage_files`: the listed ones in their order, then the others),
    merged (``files``: these, in this order, instead); an MCAP file named in ``ends`` up to that byte
    (else as far as it reads), sqlite3 files their committed rows."""
    files = list(files) if files is not None else storage_files(Path(path))
    if not files:
        raise FileNotFoundError(f'no .mcap or .db3 file in {path}')
    storage = STORAGE_SUFFIXES[files[0].suffix]
    ends = ends or {}
    parts = [_salvage_mcap(f, ends.get(f.name)) if storage == 'mcap' else _salvage_sqlite(f) for f in files]
    return storage, parts[0] if len(parts) == 1 else _merge(parts)


def write_salvage(dst: Path, storage: str, found: Salvage, custom_data: dict[str, str] | None = None) -> Path:
    """A complete bag at ``dst`` (zstd chunks for MCAP) of ``found``'s messages; ``custom_data`` goes into
    its metadata.yaml."""
    channels, msgs = found
    with BagWriter(
        dst, storage, flush_interval=None, compression='zstd' if storage == 'mcap' else None, custom_data=custom_data
    ) as bag:
        names: dict[int, str] = {}
        for cid, (topic, typ, qos_text) in channels.items():
            if topic not in bag.topics:
                bag.add_topic(topic, typ, offered_qos(qos_text))
            names[cid] = topic
        for cid, t_ns, data in msgs:
            bag.write_raw(names[cid], t_ns, data)
    return dst


def recover_bag(path: str | os.PathLike[str], out: str | os.PathLike[str] | None = None) -> Path:
    """Rewrite what a dead writer left in bag ``path`` into a complete bag; returns its path.

    ``out`` defaults to ``<path>-recovered``. A bag that already has metadata.yaml is returned
    unchanged (:func:`rrsa_hil.bag.repair.repair_bag` also rebuilds a cut or damaged file that has
    one). Messages of a partly written MCAP chunk are lost (only flushed ones survive).
    """
    src = Path(path)
    if (src / 'metadata.yaml').exists():
        return src
    storage, found = salvage(src)
    return write_salvage(Path(out) if out is not None else src.with_name(src.name + '-recovered'), storage, found)


# ---------------------------------------------------------------------------------------------
# Disk space
# ---------------------------------------------------------------------------------------------

#: Bag bytes per simulated second, measured on a 10 s HIL run of the graph (iso_b_70, README "Speed":
#: 5.56 MB/s uncompressed, 1.85 MB/s with zstd chunks), rounded up: ``(mode, compressed)`` -> bytes/s.
#: Vehicle mode records fewer topics and is given the HIL figures; sqlite3 is taken as uncompressed MCAP.
BAG_BYTES_PER_SIM_S: Final[dict[tuple[str, bool], float]] = {
    ('hil', False): 5.6e6,
    ('hil', True): 1.9e6,
    ('vehicle', False): 5.6e6,
    ('vehicle', True): 1.9e6,
}
#: Margin on the measured rate (the signals of another scenario may compress less).
BAG_SIZE_SAFETY: Final = 1.5


def expected_bag_bytes(mode: str, duration: float, compressed: bool) -> float:
    """What a run's bag will take on disk, bytes: ``duration`` (simulated s) at the measured rate of
    :data:`BAG_BYTES_PER_SIM_S` (no margin: see :data:`BAG_SIZE_SAFETY`)."""
    return BAG_BYTES_PER_SIM_S[(mode if mode in ('hil', 'vehicle') else 'hil', compressed)] * max(0.0, duration)


def existing_parent(path: str | os.PathLike[str]) -> Path:
    """``path`` itself, or its nearest ancestor that exists (where a new ``path`` would be created)."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def mount_point(path: str | os.PathLike[str]) -> Path:
    """The mount point of the file system that holds ``path`` (or would hold it)."""
    p = existing_parent(path).resolve()
    while not os.path.ismount(p) and p != p.parent:
        p = p.parent
    return p


def describe_disk(path: str | os.PathLike[str]) -> str:
    """``path``'s file system in words: ``'/mnt/x (tmpfs, 1.2 MB free of 20.0 MB)'``."""
    mnt = mount_point(path)
    kind = ''
    try:
        for line in Path('/proc/mounts').read_text().splitlines():
            f = line.split()
            if len(f) >= 3 and f[1] == str(mnt):
                kind = f[2]  # the last entry for a mount point is the one in effect
    except OSError:
        pass
    try:
        du = shutil.disk_usage(mnt)
        space = f'{du.free / 1e6:.1f} MB free of {du.total / 1e6:.1f} MB'
    except OSError:
        space = 'size unknown'
    return f'{mnt} ({kind + ", " if kind else ""}{space})'


def is_disk_full(exc: BaseException) -> bool:
    """True for the OSErrors of a full disk or quota (ENOSPC, EDQUOT)."""
    return isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT)


__all__ = [
    'BAG_BYTES_PER_SIM_S',
    'BAG_SIZE_SAFETY',
    'BAG_VERSION',
    'BagWriter',
    'SerdeError',
    'bag_info',
    'contract_qos',
    'describe_disk',
    'deserialize_lenient',
    'existing_parent',
    'expected_bag_bytes',
    'is_disk_full',
    'iter_messages',
    'jazzy_typestore',
    'mount_point',
    'read_messages',
    'recover_bag',
    'salvage',
    'storage_of',
    'write_salvage',
]
