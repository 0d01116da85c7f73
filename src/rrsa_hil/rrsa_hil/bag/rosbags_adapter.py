"""Every use of rosbags' non-public API, in one place.

Written for **rosbags 0.11.9** (pinned in requirements.txt); :data:`ROSBAGS_VERSION` names it and
a test checks the installed version against it, so an upgrade starts here. The rest of
``rrsa_hil`` uses only rosbags' public API (``rosbags.rosbag2.Writer`` / ``Reader``,
``rosbags.highlevel.AnyReader``, ``rosbags.typesys``, ``rosbags.interfaces``).

What this module relies on, and why:

* **The writer's storage plugin** (``Writer.storage``: ``McapWriter`` / ``Sqlite3Writer`` of
  ``rosbags.rosbag2.storage_mcap`` / ``storage_sqlite3``). rosbags has no flush: its MCAP writer
  buffers a chunk of 1 MiB and writes the summary only on ``close()``, its sqlite3 writer
  commits only on ``close()``. :func:`flush_storage` closes the pending MCAP chunk
  (``.chunk.bio``, ``.close_chunk()``) and flushes the file (``.bio``), or commits the sqlite3
  connection (``.conn``), so that what a killed recorder wrote survives. :func:`storage_file` is
  the plugin's ``.path`` (the .mcap / .db3 file). :func:`storage_offset` is the MCAP file's
  position (``.bio.tell()``) after a flush, what is safely on disk; :func:`abandon_storage` closes
  the plugin's file without summary after a failed write (disk full), cut back to that offset.
* **The message definition's CDR deserializer** (``Typestore.get_msgdef(...)`` and its
  ``Msgdef.deserialize_cdr_le`` / ``_be`` and ``cls``): :func:`deserialize_lenient` reads a
  message and ignores trailing bytes, which ``deserialize_cdr`` refuses beyond 3 (rclpy's
  ``serialize_message`` leaves up to tens of bytes of tail after empty sequences). AnyReader
  reports that refusal as an error whose text contains ``size mismatch``; :func:`deserialize`
  falls back on that text.
* ``rosbags.rosbag2.metadata.parse_qos``: the offered QoS profiles stored as YAML text in a
  bag's topic metadata back into ``Qos`` objects (recovery of a crashed bag).
* ``rosbags.rosbag2.storage_mcap.decompress``: rosbags' chunk decompression (zstd, lz4; checks
  size and CRC), for the fast MCAP reader.
"""

from __future__ import annotations

import contextlib
import errno
import itertools
import os
import sqlite3
import struct
import types
import zlib
from collections import defaultdict
from collections.abc import Callable, Sequence
from importlib.metadata import version
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Qos
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import CompressionMode
from rosbags.rosbag2.metadata import parse_qos
from rosbags.rosbag2.storage_mcap import McapWriter, PendingChunk, decompress
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from rosbags.serde import SerdeError

#: The rosbags release this module was written against (requirements.txt pins it).
ROSBAGS_VERSION = '0.11.9'


def installed_version() -> str:
    """The rosbags version installed (compare with :data:`ROSBAGS_VERSION`)."""
    return version('rosbags')


#: An MCAP Message record's header: opcode, record length, channel id, sequence, log time, publish time.
_MCAP_MESSAGE = struct.Struct('<BQHIQQ')
_MCAP_MESSAGE_FIELDS = _MCAP_MESSAGE.size - 9  # what the record length counts besides the data


def fast_writer(writer: Writer, connection: Any) -> Callable[[int, bytes | memoryview], None] | None:
    """``write(timestamp_ns, data)`` of ``connection`` that does what ``Writer.write`` and
    ``McapWriter.write`` do (same records, same indexes, same bytes), in one ``struct.pack``
    instead of a ``BytesIO`` and five small writes per message: ~1 us instead of ~5 us, for a
    recorder taking 14 messages a step. None where it does not apply (sqlite3 storage, per-message
    compression): use ``writer.write`` then. rosbags 0.11.9 internals (``storage.chunk``,
    ``channel_stats``, ``counts``), checked by the test of :data:`ROSBAGS_VERSION` and by a test that
    the bytes are identical."""
    storage = writer.storage
    if not isinstance(storage, McapWriter) or writer.compression_mode == CompressionMode.MESSAGE:
        return None
    if 'close_chunk' not in vars(storage):
        storage.close_chunk = types.MethodType(_close_chunk, storage)  # type: ignore[method-assign]
    cid = connection.id
    pack = _MCAP_MESSAGE.pack
    extra = _MCAP_MESSAGE_FIELDS
    stats = storage.channel_stats
    counts = writer.counts

    def write(timestamp: int, data: bytes | memoryview) -> None:
        if timestamp < storage.message_start_time:
            storage.message_start_time = timestamp
        if timestamp > storage.message_end_time:
            storage.message_end_time = timestamp
        stats[cid] += 1
        chunk = storage.chunk
        if timestamp < chunk.message_start_time:
            chunk.message_start_time = timestamp
        if timestamp > chunk.message_end_time:
            chunk.message_end_time = timestamp
        bio = chunk.bio
        chunk.msgs[cid].append((timestamp, bio.tell()))
        bio.write(pack(0x05, extra + len(data), cid, 0, timestamp, timestamp))
        bio.write(data)
        if bio.tell() > 2**20:
            storage.close_chunk()
        counts[cid] += 1
        if timestamp < writer.min_timestamp:
            writer.min_timestamp = timestamp
        if timestamp > writer.max_timestamp:
            writer.max_timestamp = timestamp

    return write


#: One channel's part of a block of records: (channel id, log times ns, offsets of its records), int64 (m,).
BlockIndex = Sequence[tuple[int, np.ndarray, np.ndarray]]


def fast_block_writer(writer: Writer) -> Callable[[bytes | memoryview, BlockIndex], None] | None:
    """``write(records, index)`` that appends many MCAP Message records at once to ``writer``'s
    pending chunk: ``records`` are whole records (opcode, length, channel id, sequence 0, log time,
    publish time, data: what :func:`fast_writer` packs one by one), ``index`` is ``[(channel id, log
    times, offsets of its records in records)]`` (int64 arrays). The chunk's message indexes (kept as
    one uint64 (m, 2) array per part, packed by :func:`_close_chunk`), the channel and writer counts and
    the time ranges are kept as :func:`fast_writer` keeps them, so the file is what writing the records
    one by one in ``records``' order makes. None where :func:`fast_writer` is None."""
    storage = writer.storage
    if not isinstance(storage, McapWriter) or writer.compression_mode == CompressionMode.MESSAGE:
        return None
    if 'close_chunk' not in vars(storage):
        storage.close_chunk = types.MethodType(_close_chunk, storage)  # type: ignore[method-assign]
    stats = storage.channel_stats
    counts = writer.counts

    def write(records: bytes | memoryview, index: BlockIndex) -> None:
        chunk = storage.chunk
        bio = chunk.bio
        base = bio.tell()
        for cid, times, offsets in index:
            m = len(times)
            if not m:
                continue
            lo, hi = int(times.min()), int(times.max())
            storage.message_start_time = min(storage.message_start_time, lo)
            storage.message_end_time = max(storage.message_end_time, hi)
            chunk.message_start_time = min(chunk.message_start_time, lo)
            chunk.message_end_time = max(chunk.message_end_time, hi)
            writer.min_timestamp = min(writer.min_timestamp, lo)
            writer.max_timestamp = max(writer.max_timestamp, hi)
            entries = np.empty((m, 2), dtype='<u8')
            entries[:, 0] = times
            entries[:, 1] = offsets + base
            chunk.msgs[cid].append(entries)  # type: ignore[arg-type]  # see _message_index
            stats[cid] += m
            counts[cid] += m
        bio.write(records)
        if bio.tell() > 2**20:
            storage.close_chunk()

    return write


def _message_index(cid: int, msgs: list[Any]) -> bytes:
    """The MessageIndex record body of one channel: ``msgs`` holds (log time, offset) tuples (one
    message each, :func:`fast_writer`) and uint64 (m, 2) arrays (a block's part, :func:`fast_block_writer`)."""
    if all(type(e) is tuple for e in msgs):
        n = len(msgs)
        return struct.pack(f'<HI{2 * n}Q', cid, n * 16, *itertools.chain.from_iterable(msgs))
    parts: list[bytes] = []
    run: list[tuple[int, int]] = []
    n = 0
    for e in msgs:
        if type(e) is tuple:
            run.append(e)
            continue
        if run:
            parts.append(struct.pack(f'<{2 * len(run)}Q', *itertools.chain.from_iterable(run)))
            n += len(run)
            run = []
        parts.append(e.tobytes())
        n += len(e)
    if run:
        parts.append(struct.pack(f'<{2 * len(run)}Q', *itertools.chain.from_iterable(run)))
        n += len(run)
    return struct.pack('<HI', cid, n * 16) + b''.join(parts)


def _close_chunk(self: McapWriter) -> None:
    """``McapWriter.close_chunk`` with the message indexes packed in one ``struct.pack`` per channel
    (rosbags writes two 8-byte integers per message through ``BytesIO``, ~1 us each: a ~3 ms stall
    of the recorder's loop per 256 KiB chunk, which a paced composed run felt as late steps).
    The bytes are rosbags' own (checked by a test) but for the chunk's CRC of its records, which
    rosbags leaves 0 and this fills in (every MCAP reader, rosbags' too, checks it)."""
    chunk = self.chunk
    raw = chunk.bio.getvalue()
    compressed = self.compressor(raw)
    name = self.compression.encode()
    # rosbags stores 0 (no CRC); the CRC lets a reader and a repair tell a damaged chunk (a flipped bit
    # inside zstd literals decompresses without error) from a whole one. ~0.1 ms per 256 KiB chunk.
    head = struct.pack('<QQQI', chunk.message_start_time, chunk.message_end_time, len(raw), zlib.crc32(raw))
    body = head + struct.pack('<I', len(name)) + name + struct.pack('<Q', len(compressed)) + compressed
    chunk_start = self.bio.tell()
    self.bio.write(struct.pack('<BQ', 0x06, len(body)))
    self.bio.write(body)
    chunk_end = self.bio.tell()
    offsets: list[tuple[int, int]] = []
    for cid, msgs in chunk.msgs.items():
        offsets.append((cid, self.bio.tell()))
        index = _message_index(cid, msgs)
        self.bio.write(struct.pack('<BQ', 0x07, len(index)))
        self.bio.write(index)
    rec = BytesIO()
    rec.write(
        struct.pack(
            '<QQQQI', chunk.message_start_time, chunk.message_end_time, chunk_start, chunk_end - chunk_start, len(offsets) * 10
        )
    )
    for cid, offset in offsets:
        rec.write(struct.pack('<HQ', cid, offset))
    rec.write(struct.pack('<Q', self.bio.tell() - chunk_end))
    rec.write(struct.pack('<I', len(name)) + name)
    rec.write(struct.pack('<QQ', len(compressed), len(raw)))
    self.chunks.append(rec)
    self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))


def flush_storage(writer: Writer, fsync: bool = False) -> None:
    """Put everything ``writer`` (open) has written on disk: MCAP: close the pending chunk and
    flush the file (``os.fsync`` too with ``fsync``); sqlite3: commit."""
    st = writer.storage
    if isinstance(st, McapWriter):
        if st.chunk.bio.tell():
            st.close_chunk()
        st.bio.flush()
        if fsync:
            os.fsync(st.bio.fileno())
    elif isinstance(st, Sqlite3Writer):
        try:
            st.conn.commit()
        except sqlite3.OperationalError as exc:
            # sqlite3 reports a full disk as its own error: make it the OSError a full MCAP file gives.
            if 'full' not in str(exc):
                raise
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(st.path)) from exc


def storage_offset(writer: Writer) -> int | None:
    """Bytes of the MCAP file ``writer`` has written so far (right after :func:`flush_storage`: what is on
    disk, a whole number of records); None for sqlite3 or a closed writer."""
    st = writer.storage
    return st.bio.tell() if isinstance(st, McapWriter) else None


def abandon_storage(writer: Writer, keep: int | None) -> None:
    """Close ``writer``'s storage after a failed write, without summary, index or metadata.yaml (they would
    fail too): MCAP: its file is closed and cut back to ``keep`` bytes (the end of the last complete flush,
    dropping a half-written chunk); sqlite3: the connection is closed (committed rows stay). Never raises."""
    st = writer.storage
    if isinstance(st, McapWriter):
        path = Path(st.path)
        with contextlib.suppress(OSError, ValueError):
            st.bio.close()  # its buffered tail may not fit either
        if keep is not None:
            with contextlib.suppress(OSError):
                os.truncate(path, keep)
    elif isinstance(st, Sqlite3Writer):
        with contextlib.suppress(sqlite3.Error):
            st.conn.close()


def storage_file(writer: Writer) -> Path | None:
    """The .mcap / .db3 file ``writer`` (open) writes, None when it is closed."""
    st = writer.storage
    return Path(st.path) if isinstance(st, McapWriter | Sqlite3Writer) else None


def deserialize_lenient(typestore: Any, raw: bytes | memoryview, msgtype: str) -> Any:
    """CDR -> rosbags message, ignoring trailing bytes after the message.

    ``rclpy.serialization.serialize_message`` returns a buffer of the *estimated* size: up to
    tens of bytes of uninitialised tail after messages with empty sequences (JointState with
    an empty array, every ParameterEvent); ``deserialize_cdr`` refuses more than 3. (Bytes
    taken from the wire by a ``raw=True`` subscription are exact and read normally.)
    """
    buf = memoryview(raw)
    if len(buf) < 4 or bytes(buf[:2]) not in (b'\x00\x00', b'\x00\x01'):
        msg = f'Invalid or unsupported CDR encapsulation for {msgtype!r}.'
        raise SerdeError(msg)
    md = typestore.get_msgdef(msgtype)
    func = md.deserialize_cdr_le if buf[1] else md.deserialize_cdr_be
    msg, _pos = func(buf[4:], 0, md.cls, typestore)
    return msg


def deserialize(reader: AnyReader, raw: bytes | memoryview, msgtype: str) -> Any:
    """A message of ``reader``'s bag; rclpy's over-long buffers too (:func:`deserialize_lenient`)."""
    try:
        return reader.deserialize(bytes(raw), msgtype)
    except Exception as exc:  # AnyReaderError wrapping SerdeError
        if 'size mismatch' not in str(exc):
            raise
        return deserialize_lenient(reader.typestore, raw, msgtype)


def offered_qos(text: str) -> list[Qos] | None:
    """Offered QoS profiles from a bag's topic metadata (YAML text); None when unreadable."""
    try:
        return parse_qos(text) if text else None
    except Exception:  # noqa: BLE001 - a crashed bag's metadata may be cut short: no QoS then
        return None


def decompress_chunk(data: bytes, compression: str, size: int, crc: int) -> bytes:
    """An MCAP chunk's records: ``data`` decompressed (``compression``: 'zstd', 'lz4'), its
    ``size`` and CRC (0: none) checked."""
    return decompress(data, compression, size, crc)
