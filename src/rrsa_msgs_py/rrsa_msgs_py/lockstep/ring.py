"""The step ring: the loop's per-step values handed to the recorder without a message (pure: numpy + stdlib).

The loop thread writes the values of each loop topic at each step into preallocated memory; the
recorder (a thread of the loop's process, or another process through shared memory) takes the
committed steps in batches, encodes them (:mod:`rrsa_msgs_py.contract.batch`) and writes the bag.
One writer and one reader, no lock (single producer, single consumer):

* **Memory** (one buffer: a ``bytearray`` in process, a :class:`multiprocessing.shared_memory.SharedMemory`
  across processes): a header of int64 counters, the ring's spec as JSON, then per slot (``capacity``
  slots; step k lives in slot ``k % capacity``) the wall time of its commit (float64), one presence
  byte per topic, and per topic a float64 row of its fields (the topic's codec field order).
* **Writer** (the loop): :meth:`StepRing.put` ``(topic_id, k, *values)`` stores one topic's values at
  step k (a road sample may be put ahead of its step; a topic not put at a step is absent there: a
  node that tripped); :meth:`StepRing.commit` ``(k, t)`` then publishes step k (steps in order, from
  0). The writer writes data, then the presence byte, then the ``committed`` counter; it never
  allocates beyond the small ints and floats of its arguments (``struct.pack_into`` into the buffer).
* **Reader** (the recorder): :meth:`StepRing.take` returns a :class:`StepBatch` of committed steps
  not yet released (views into the ring, contiguous: a batch stops at the wrap), :meth:`StepRing.release`
  hands those slots back (their presence cleared first, then the ``released`` counter moved).
* **A full ring** (the writer at a step ``k >= released + capacity``): with ``on_full='wait'`` (full
  speed) the writer waits for the reader, polling every 0.2-1 ms, bounded by ``wait_timeout_s`` and a
  stop check (:class:`RingStopped`, :class:`RingTimeout`, :class:`RingClosed` when the reader has
  gone), and counts its waits. With ``on_full='overflow'`` (paced: the loop must not wait) the ring
  **latches** overflowed: that step and every later one is dropped and counted (``overflow_step``,
  ``dropped_steps``, per topic ``dropped``), the steps before it stay whole, and the loop ends the run
  incomplete with that reason. Both outcomes are in the header, so the reader sees them too.

Ordering: counters are aligned int64s, each written by one side only, after the data they cover.
In one process the GIL orders the two threads' stores; across processes the stores of one side are
seen in order on x86-64 (total store order; the lab PC's architecture): a port to a weakly ordered
CPU would need a fence here.
"""

from __future__ import annotations

import contextlib
import json
import math
import struct
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from multiprocessing import resource_tracker, shared_memory
from typing import Any, Literal

import numpy as np

from .. import contract as C

#: Magic number of a ring's header ("RRSARING").
MAGIC = int.from_bytes(b'RRSARING', 'little')
#: Layout version of the header (bumped when it changes).
VERSION = 1
#: Header size in bytes (int64 slots: see the ``_H_*`` offsets).
HEADER_BYTES = 512
#: Bytes reserved for the spec (JSON) after the header.
SPEC_BYTES = 4096
#: Most topics a ring holds (per-topic drop counters live in the header).
MAX_TOPICS = 32
#: Default capacity: 8192 steps, 2.05 s of the 4 kHz loop.
DEFAULT_CAPACITY = 8192
#: Default bound of one wait for the reader on a full ring, s.
DEFAULT_WAIT_TIMEOUT_S = 10.0

# Header int64 slots. The writer's and the reader's counters sit on cache lines of their own.
_H_MAGIC, _H_VERSION, _H_CAPACITY, _H_TOPICS, _H_SPEC_LEN = 0, 1, 2, 3, 4
_H_COMMITTED = 8  # writer: steps 0..committed-1 are committed
_H_RELEASED = 16  # reader: steps 0..released-1 are released (their slots free)
_H_READER_CLOSED = 17  # reader: 1 once it stopped taking (the writer must not wait for it)
_H_WRITER_CLOSED = 24  # writer: 1 once it will commit no more steps
_H_OVERFLOW_STEP = 25  # writer: first step the ring could not hold (-1: none)
_H_DROPPED_STEPS = 26  # writer: steps committed after the overflow (not in the ring)
_H_WAITS = 27  # writer: times it waited for the reader
_H_WAIT_NS = 28  # writer: total time waited, ns
_H_MAX_WAIT_NS = 29  # writer: longest wait, ns
_H_START_NS = 30  # writer: wall time step 0 was released, ns (0: not given)
_H_DROPPED = 32  # writer: per topic, values dropped (32 slots)

OnFull = Literal['wait', 'overflow']


class RingError(RuntimeError):
    """The ring was used against its contract (a step out of order, an unknown topic, a bad shape)."""


class RingStopped(RingError):
    """The writer waited on a full ring and its stop check said stop."""


class RingTimeout(RingError):
    """The writer waited on a full ring longer than ``wait_timeout_s`` (the reader is stuck)."""


class RingClosed(RingError):
    """The writer waited on a full ring whose reader has gone."""


@dataclass(frozen=True)
class RingSpec:
    """What a ring holds: ``topics`` (names) with ``nfields`` float64 values each, ``capacity`` steps.

    A slot holds one row of ``width`` float64s; topic i's values are its ``columns[i]`` .. ``columns[i] +
    nfields[i] - 1`` (default: the topics packed one after the other). A ring laid out like the loop's
    frame (:meth:`for_frame`) takes a whole step in one ``pack_into`` (:meth:`StepRing.frame_writer`).
    """

    topics: tuple[str, ...]
    nfields: tuple[int, ...]
    capacity: int = DEFAULT_CAPACITY
    columns: tuple[int, ...] = ()
    width: int = -1

    def __post_init__(self) -> None:
        if not 0 < len(self.topics) <= MAX_TOPICS or len(set(self.topics)) != len(self.topics):
            msg = f'a ring holds 1..{MAX_TOPICS} distinct topics, got {list(self.topics)}'
            raise RingError(msg)
        if len(self.nfields) != len(self.topics) or any(n < 0 for n in self.nfields):
            msg = f'nfields must give a count >= 0 per topic, got {list(self.nfields)} for {len(self.topics)} topics'
            raise RingError(msg)
        if self.capacity < 2:
            msg = f'capacity must be >= 2 steps, got {self.capacity}'
            raise RingError(msg)
        if not self.columns:
            cols = [0]
            for nf in self.nfields[:-1]:
                cols.append(cols[-1] + nf)
            object.__setattr__(self, 'columns', tuple(cols))
        if self.width < 0:
            object.__setattr__(self, 'width', max(c + nf for c, nf in zip(self.columns, self.nfields, strict=True)))
        spans = sorted(zip(self.columns, self.nfields, strict=False))
        if (
            len(self.columns) != len(self.topics)
            or any(c < 0 for c in self.columns)
            or any(a + na > b for (a, na), (b, _nb) in zip(spans, spans[1:], strict=False))
            or spans[-1][0] + spans[-1][1] > self.width
        ):
            msg = f'columns {list(self.columns)} of widths {list(self.nfields)} must not overlap within a row of {self.width}'
            raise RingError(msg)

    @classmethod
    def for_topics(cls, topics: Sequence[str], capacity: int = DEFAULT_CAPACITY) -> RingSpec:
        """The spec of contract loop topics: each with its codec's fields (``C.CODECS[topic].fields``)."""
        unknown = [t for t in topics if t not in C.CODECS]
        if unknown:
            msg = f'no fixed layout for {", ".join(unknown)}'
            raise RingError(msg)
        return cls(tuple(topics), tuple(C.CODECS[t].n_values for t in topics), int(capacity))

    @classmethod
    def for_mode(cls, mode: str, capacity: int = DEFAULT_CAPACITY) -> RingSpec:
        """The per-step topics of ``mode`` ('hil' | 'vehicle'), in the bag's order (:func:`ring_topics`)."""
        return cls.for_topics(ring_topics(mode), capacity)

    @classmethod
    def for_frame(
        cls, topics: Sequence[str], spans: Mapping[str, tuple[int, int]], width: int, capacity: int = DEFAULT_CAPACITY
    ) -> RingSpec:
        """A ring of ``topics`` whose rows are laid out like a flat frame of ``width`` values, topic t at
        ``spans[t] = (start, stop)`` (its codec's fields): the loop writes its frame in one call."""
        base = cls.for_topics(topics, capacity)
        for t, nf in zip(base.topics, base.nfields, strict=True):
            a, b = spans[t]
            if b - a != nf:
                msg = f'{t}: a span of {b - a} values, its layout has {nf}'
                raise RingError(msg)
        return cls(base.topics, base.nfields, int(capacity), tuple(spans[t][0] for t in base.topics), int(width))

    def to_json(self) -> str:
        return json.dumps(
            {
                'topics': list(self.topics),
                'nfields': list(self.nfields),
                'capacity': self.capacity,
                'columns': list(self.columns),
                'width': self.width,
            }
        )

    @classmethod
    def from_json(cls, text: str) -> RingSpec:
        d = json.loads(text)
        return cls(
            tuple(d['topics']),
            tuple(int(n) for n in d['nfields']),
            int(d['capacity']),
            tuple(int(c) for c in d['columns']),
            int(d['width']),
        )


#: The loop's schedule order of its topics (the order a step produces them), then the power monitor's.
_ORDER = (
    C.TOPIC_ROAD,
    C.TOPIC_REFERENCE,
    C.TOPIC_MEASURED,
    C.TOPIC_LOAD_CELL,
    C.TOPIC_KOLLMORGEN_CURRENT,
    C.TOPIC_DAMPER_FORCE,
    C.TOPIC_QC_STATE,
    C.TOPIC_RRSA_CURRENT,
    C.TOPIC_POWER_MECH,
    C.TOPIC_POWER_ELEC,
    C.TOPIC_POWER_LOSS,
)


def ring_topics(mode: str) -> tuple[str, ...]:
    """The per-step topics of ``mode`` in the loop's schedule order (what a ring of that mode holds)."""
    names = {t.name for t in C.topics_for_mode(mode, per_step=True)}
    extra = sorted(names - set(_ORDER))
    return tuple(t for t in _ORDER if t in names) + tuple(extra)


@dataclass(frozen=True)
class StepBatch:
    """Committed steps ``k0 .. k0 + n - 1`` taken from a ring (views into it: valid until :meth:`StepRing.release`).

    ``present``: uint8 (n, topics), 1 where the topic has a value at the step; ``values[t]``: float64
    (n, nfields[t]) in the topic's codec field order (rows of absent steps hold stale values: mask them);
    ``wall``: float64 (n,), the wall time (s, the writer's clock) each step was committed, NaN if not given.
    """

    k0: int
    n: int
    present: np.ndarray
    values: tuple[np.ndarray, ...]
    wall: np.ndarray

    @property
    def ks(self) -> np.ndarray:
        """The steps, int64 (n,)."""
        return np.arange(self.k0, self.k0 + self.n, dtype=np.int64)


def _align8(n: int) -> int:
    return (n + 7) & ~7


class StepRing:
    """A preallocated ring of loop steps; one writer, one reader (see the module docstring).

    Build it with :meth:`create` (in process, or ``shared=True`` for a reader in another process, which
    calls :meth:`attach` with :attr:`name`). ``on_full``, ``wait_timeout_s`` and ``should_stop`` are the
    writer's (each side of a shared ring passes its own; the reader's are unused).
    """

    def __init__(
        self,
        spec: RingSpec,
        buf: Any,
        *,
        shm: shared_memory.SharedMemory | None = None,
        owner: bool = False,
        on_full: OnFull = 'wait',
        wait_timeout_s: float = DEFAULT_WAIT_TIMEOUT_S,
        should_stop: Callable[[], bool] | None = None,
    ) -> None:
        if on_full not in ('wait', 'overflow'):
            msg = f"on_full must be 'wait' or 'overflow', got {on_full!r}"
            raise RingError(msg)
        self.spec = spec
        self.topics = spec.topics
        self.capacity = cap = spec.capacity
        self.on_full: OnFull = on_full
        self.wait_timeout_s = float(wait_timeout_s)
        self.should_stop = should_stop
        self._shm = shm
        self._owner = owner
        self._index = {t: i for i, t in enumerate(spec.topics)}
        nt = len(spec.topics)
        mv = memoryview(buf)
        self._mv = mv
        self._hdr = mv[:HEADER_BYTES].cast('q')
        off = HEADER_BYTES + SPEC_BYTES
        self._wall_off = off
        self._wall = mv[off : off + 8 * cap].cast('d')
        off += 8 * cap
        self._pres_off = off
        self._pres = mv[off : off + cap * nt]
        off = _align8(off + cap * nt)
        # Values: one row of ``width`` float64s per slot; topic t's fields at its column of the row.
        self._row_off = off
        self._row_bytes = 8 * spec.width
        self._data_off = [off + 8 * c for c in spec.columns]
        self._stride = [self._row_bytes] * nt
        self._packers = [struct.Struct(f'<{nf}d').pack_into for nf in spec.nfields]
        self._n_topics = nt
        # numpy views for the reader (and the tests): one array per part, built once.
        self._np_wall = np.frombuffer(buf, dtype=np.float64, count=cap, offset=self._wall_off)
        self._np_pres = np.frombuffer(buf, dtype=np.uint8, count=cap * nt, offset=self._pres_off).reshape(cap, nt)
        rows = np.frombuffer(buf, dtype=np.float64, count=spec.width * cap, offset=off).reshape(cap, spec.width)
        self._np_data = tuple(rows[:, c : c + nf] for c, nf in zip(spec.columns, spec.nfields, strict=True))
        # Writer state (the loop thread only): the first step the ring cannot hold until the reader
        # releases more, and the next step to commit.
        self._free_until = int(self._hdr[_H_RELEASED]) + cap
        self._next = int(self._hdr[_H_COMMITTED])
        self._overflowed = int(self._hdr[_H_OVERFLOW_STEP]) >= 0
        self._closed = False

    # -- construction -----------------------------------------------------------------------------

    @staticmethod
    def nbytes(spec: RingSpec) -> int:
        """Bytes of a ring's buffer (header, spec, wall times, presence, values)."""
        cap, nt = spec.capacity, len(spec.topics)
        return _align8(HEADER_BYTES + SPEC_BYTES + 8 * cap + cap * nt) + 8 * cap * spec.width

    @classmethod
    def create(
        cls,
        spec: RingSpec,
        *,
        shared: bool = False,
        name: str | None = None,
        on_full: OnFull = 'wait',
        wait_timeout_s: float = DEFAULT_WAIT_TIMEOUT_S,
        should_stop: Callable[[], bool] | None = None,
    ) -> StepRing:
        """A new, empty ring: in this process's memory, or (``shared``) in a shared-memory segment
        (``name``: its name, or one chosen by the system) that this ring unlinks on :meth:`close`."""
        size = cls.nbytes(spec)
        text = spec.to_json().encode()
        if len(text) > SPEC_BYTES:
            msg = f'ring spec too long ({len(text)} bytes)'
            raise RingError(msg)
        shm = shared_memory.SharedMemory(name=name, create=True, size=size) if shared else None
        buf: Any = shm.buf if shm is not None else bytearray(size)
        if shm is not None:
            buf[:size] = bytes(size)  # a new segment is zero on Linux; said here, not assumed
        ring = cls(spec, buf, shm=shm, owner=True, on_full=on_full, wait_timeout_s=wait_timeout_s, should_stop=should_stop)
        mv = ring._mv
        mv[HEADER_BYTES : HEADER_BYTES + len(text)] = text
        h = ring._hdr
        h[_H_VERSION], h[_H_CAPACITY], h[_H_TOPICS], h[_H_SPEC_LEN] = VERSION, spec.capacity, len(spec.topics), len(text)
        h[_H_OVERFLOW_STEP] = -1
        ring._overflowed = False
        h[_H_MAGIC] = MAGIC  # last: a reader attaching sees a whole header or none
        return ring

    @classmethod
    def attach(
        cls,
        name: str,
        *,
        on_full: OnFull = 'wait',
        wait_timeout_s: float = DEFAULT_WAIT_TIMEOUT_S,
        should_stop: Callable[[], bool] | None = None,
    ) -> StepRing:
        """The shared ring ``name`` made by another process (:class:`RingError` if it is not a ring).
        Closing it detaches only; the creator unlinks the segment."""
        try:
            shm = shared_memory.SharedMemory(name=name, create=False)
        except FileNotFoundError:
            msg = f'no shared-memory ring {name!r}'
            raise RingError(msg) from None
        # Python < 3.13 registers an attached segment with this process's resource tracker, which
        # would unlink it when this process exits: the creator owns it.
        resource_tracker.unregister(shm._name, 'shared_memory')  # type: ignore[attr-defined]
        if shm.buf is None:  # a closed segment (typeshed's Optional); never after a successful open
            msg = f'shared memory {name!r} is not mapped'
            raise RingError(msg)
        mem = shm.buf
        hdr = mem[:HEADER_BYTES].cast('q')
        try:
            if hdr[_H_MAGIC] != MAGIC or hdr[_H_VERSION] != VERSION:
                msg = f'shared memory {name!r} is not a step ring of version {VERSION}'
                raise RingError(msg)
            n = int(hdr[_H_SPEC_LEN])
            spec = RingSpec.from_json(bytes(mem[HEADER_BYTES : HEADER_BYTES + n]).decode())
        finally:
            hdr.release()
        if shm.size < cls.nbytes(spec):
            shm.close()
            msg = f'shared memory {name!r} is smaller than its ring spec'
            raise RingError(msg)
        return cls(spec, shm.buf, shm=shm, owner=False, on_full=on_full, wait_timeout_s=wait_timeout_s, should_stop=should_stop)

    @property
    def name(self) -> str | None:
        """The shared-memory segment's name (None in process)."""
        return self._shm.name if self._shm is not None else None

    def topic_id(self, topic: str) -> int:
        """The id of ``topic`` (its index in :attr:`topics`); :class:`RingError` if the ring has none."""
        try:
            return self._index[topic]
        except KeyError:
            msg = f'the ring holds no topic {topic!r}; topics: {", ".join(self.topics)}'
            raise RingError(msg) from None

    # -- writer (the loop thread) -----------------------------------------------------------------

    def put(self, tid: int, k: int, *values: float) -> bool:
        """Store topic ``tid``'s values (codec field order) at step ``k`` (``k >= `` the next step to commit).

        False if the value was dropped (the ring overflowed, ``on_full='overflow'``). Waits on a full
        ring with ``on_full='wait'`` (see the module docstring for what it may raise).
        """
        if k >= self._free_until and not self._room(k):
            self._hdr[_H_DROPPED + tid] += 1
            return False
        if k < self._next:
            msg = f'{self.topics[tid]}: step {k} is already committed (next {self._next})'
            raise RingError(msg)
        i = k % self.capacity
        self._packers[tid](self._mv, self._data_off[tid] + i * self._stride[tid], *values)
        self._pres[i * self._n_topics + tid] = 1
        return True

    def putter(self, tid: int) -> Callable[..., bool]:
        """``put(k, *values)`` of topic ``tid``: :meth:`put` with the topic's packer, offset and stride
        bound once (the loop's hot path: about half the cost of :meth:`put`)."""
        pack = self._packers[tid]
        mv = self._mv
        base = self._data_off[tid]
        stride = self._stride[tid]
        pres = self._pres
        nt = self._n_topics
        cap = self.capacity

        def put(k: int, *values: float) -> bool:
            if k >= self._free_until or k < self._next:
                return self.put(tid, k, *values)  # the checked path: a full ring, a step out of order
            i = k % cap
            pack(mv, base + i * stride, *values)
            pres[i * nt + tid] = 1
            return True

        return put

    def frame_writer(self, ids: Sequence[tuple[int, int, int]]) -> Callable[[int, Sequence[float]], bool]:
        """``write(k, values)``: every ring topic of step ``k`` from a flat list of values at once, topic
        ``tid`` at ``values[start:stop]`` (``ids``: ``(tid, start, stop)`` per topic); all of them present.

        For a ring laid out like the list (:meth:`RingSpec.for_frame`, every topic in ``ids``) it is one
        ``pack_into`` of the whole row (``values`` must then be ``width`` long); otherwise one per topic.
        False when the step was dropped (overflow; counted per topic as :meth:`put` counts it).
        """
        spec = self.spec
        ids = list(ids)
        mv, pres, nt, cap = self._mv, self._pres, self._n_topics, self.capacity
        put = self.put
        ones = b'\x01' * nt
        whole = sorted(t for t, _a, _b in ids) == list(range(nt)) and all(
            a == spec.columns[t] and b - a == spec.nfields[t] for t, a, b in ids
        )

        def checked(k: int, values: Sequence[float]) -> bool:
            ok = True
            for tid, a, b in ids:
                ok = put(tid, k, *values[a:b]) and ok  # waits, raises or counts the drop, as put does
            return ok

        if whole:
            pack = struct.Struct(f'<{spec.width}d').pack_into
            base, row = self._row_off, self._row_bytes

            def write(k: int, values: Sequence[float]) -> bool:
                if k >= self._free_until or k < self._next:
                    return checked(k, values)
                i = k % cap
                pack(mv, base + i * row, *values)
                pres[i * nt : (i + 1) * nt] = ones
                return True

            return write
        rows = [(self._packers[tid], self._data_off[tid], self._stride[tid], tid, a, b) for tid, a, b in ids]

        def write_topics(k: int, values: Sequence[float]) -> bool:
            if k >= self._free_until or k < self._next:
                return checked(k, values)
            i = k % cap
            for pack1, off, stride, tid, a, b in rows:
                pack1(mv, off + i * stride, *values[a:b])
                pres[i * nt + tid] = 1
            return True

        return write_topics

    def put_row(self, tid: int, k: int, values: Sequence[float] | np.ndarray) -> bool:
        """:meth:`put` with the values as one sequence."""
        return self.put(tid, k, *values)

    def commit(self, k: int, t: float = math.nan) -> bool:
        """Step ``k`` is whole (every topic that has a value at it was put): the reader may take it.

        ``t``: the wall time of the step's end (s, any monotonic clock: the recorder's step timing).
        Steps are committed in order from 0 (:class:`RingError` otherwise). False once the ring has
        overflowed (the step is counted in ``dropped_steps``).
        """
        if k != self._next:
            msg = f'commit of step {k}, expected step {self._next}'
            raise RingError(msg)
        if k >= self._free_until and not self._room(k):
            self._hdr[_H_DROPPED_STEPS] += 1
            self._next = k + 1
            return False
        self._wall[k % self.capacity] = t
        self._next = k + 1
        self._hdr[_H_COMMITTED] = k + 1  # after the data: the reader takes nothing half written
        return True

    def mark_start(self, t: float) -> None:
        """Step 0 was released at wall time ``t`` (s, the clock of :meth:`commit`'s ``t``): the start
        of a paced run's deadlines in the recorder's step timing."""
        self._hdr[_H_START_NS] = max(1, int(t * 1e9))

    def close_writer(self) -> None:
        """The writer commits no more steps (the run ended, completely or not): the reader drains and stops."""
        self._hdr[_H_WRITER_CLOSED] = 1

    def _room(self, k: int) -> bool:
        """Whether step ``k`` fits once the reader released enough (waits with ``on_full='wait'``)."""
        if self._overflowed:
            return False
        h = self._hdr
        cap = self.capacity
        self._free_until = h[_H_RELEASED] + cap
        if k < self._free_until:
            return True
        if self.on_full == 'overflow':
            self._overflowed = True
            h[_H_OVERFLOW_STEP] = k
            return False
        t0 = time.monotonic()
        pause = 0.0002
        try:
            while True:
                if h[_H_READER_CLOSED]:
                    msg = f'the ring is full at step {k} and its reader has gone'
                    raise RingClosed(msg)
                if self.should_stop is not None and self.should_stop():
                    msg = f'stopped while waiting for the recorder at step {k}'
                    raise RingStopped(msg)
                waited = time.monotonic() - t0
                if waited > self.wait_timeout_s:
                    msg = f'the recorder took no step for {waited:.1f} s (ring full at step {k})'
                    raise RingTimeout(msg)
                time.sleep(pause)
                pause = min(pause * 2, 0.001)
                self._free_until = h[_H_RELEASED] + cap
                if k < self._free_until:
                    return True
        finally:
            ns = int((time.monotonic() - t0) * 1e9)
            h[_H_WAITS] += 1
            h[_H_WAIT_NS] += ns
            if ns > h[_H_MAX_WAIT_NS]:
                h[_H_MAX_WAIT_NS] = ns

    # -- reader (the recorder) --------------------------------------------------------------------

    def take(self, max_steps: int | None = None) -> StepBatch | None:
        """The committed steps not yet released (at most ``max_steps``, never across the wrap), or None."""
        r = self._hdr[_H_RELEASED]
        c = self._hdr[_H_COMMITTED]
        n = c - r
        if n <= 0:
            return None
        i0 = r % self.capacity
        n = min(n, self.capacity - i0)
        if max_steps is not None:
            n = min(n, max_steps)
        return StepBatch(
            k0=r,
            n=n,
            present=self._np_pres[i0 : i0 + n],
            values=tuple(d[i0 : i0 + n] for d in self._np_data),
            wall=self._np_wall[i0 : i0 + n],
        )

    def release(self, n: int) -> None:
        """Hand the oldest ``n`` taken steps' slots back to the writer."""
        r = self._hdr[_H_RELEASED]
        if not 0 <= n <= self._hdr[_H_COMMITTED] - r:
            msg = f'release of {n} steps, {self._hdr[_H_COMMITTED] - r} taken'
            raise RingError(msg)
        i0 = r % self.capacity
        if i0 + n > self.capacity:
            self._np_pres[i0:] = 0
            self._np_pres[: i0 + n - self.capacity] = 0
        else:
            self._np_pres[i0 : i0 + n] = 0  # first: the writer reuses a slot only after the counter moved
        self._hdr[_H_RELEASED] = r + n

    def close_reader(self) -> None:
        """The reader takes no more steps (a writer waiting on a full ring gets :class:`RingClosed`)."""
        self._hdr[_H_READER_CLOSED] = 1

    # -- state (either side) ----------------------------------------------------------------------

    @property
    def committed(self) -> int:
        """Steps committed so far (the loop's step reached: the next to commit)."""
        return int(self._hdr[_H_COMMITTED])

    @property
    def released(self) -> int:
        """Steps the reader released so far."""
        return int(self._hdr[_H_RELEASED])

    @property
    def pending(self) -> int:
        """Steps committed and not released."""
        return self.committed - self.released

    @property
    def writer_closed(self) -> bool:
        return bool(self._hdr[_H_WRITER_CLOSED])

    @property
    def reader_closed(self) -> bool:
        return bool(self._hdr[_H_READER_CLOSED])

    @property
    def drained(self) -> bool:
        """The writer closed and every step it committed was released."""
        return self.writer_closed and self.pending == 0

    @property
    def overflowed(self) -> bool:
        """The ring overflowed (``on_full='overflow'``): the steps from :attr:`overflow_step` on are not in it."""
        return int(self._hdr[_H_OVERFLOW_STEP]) >= 0

    @property
    def overflow_step(self) -> int | None:
        """The first step the ring could not hold (None: no overflow)."""
        k = int(self._hdr[_H_OVERFLOW_STEP])
        return k if k >= 0 else None

    @property
    def start_time(self) -> float | None:
        """The wall time the writer released step 0 (:meth:`mark_start`), s; None before."""
        ns = int(self._hdr[_H_START_NS])
        return ns / 1e9 if ns else None

    @property
    def dropped_steps(self) -> int:
        """Steps committed after the overflow (not in the ring)."""
        return int(self._hdr[_H_DROPPED_STEPS])

    @property
    def dropped(self) -> dict[str, int]:
        """Values dropped per topic (put after the overflow)."""
        return {t: int(self._hdr[_H_DROPPED + i]) for i, t in enumerate(self.topics)}

    @property
    def waits(self) -> int:
        """Times the writer waited for the reader on a full ring."""
        return int(self._hdr[_H_WAITS])

    @property
    def wait_s(self) -> float:
        """Total time the writer waited for the reader, s."""
        return self._hdr[_H_WAIT_NS] / 1e9

    @property
    def max_wait_s(self) -> float:
        """Longest single wait of the writer, s."""
        return self._hdr[_H_MAX_WAIT_NS] / 1e9

    def stats(self) -> dict[str, Any]:
        """The counters as a dict (for a run's stats and JSON)."""
        return {
            'capacity': self.capacity,
            'committed': self.committed,
            'released': self.released,
            'overflowed': self.overflowed,
            'overflow_step': self.overflow_step,
            'dropped_steps': self.dropped_steps,
            'dropped': self.dropped,
            'waits': self.waits,
            'wait_s': self.wait_s,
            'max_wait_s': self.max_wait_s,
        }

    def close(self) -> None:
        """Release this side's views (and, for the creator of a shared ring, unlink the segment). Idempotent.

        Views from :meth:`take` must be dropped first (numpy keeps the buffer exported otherwise)."""
        if self._closed:
            return
        self._closed = True
        del self._np_wall, self._np_pres, self._np_data
        for v in (self._hdr, self._wall, self._pres, self._mv):
            v.release()
        if self._shm is not None:
            try:
                self._shm.close()
            except BufferError:  # a batch's views still alive somewhere: the mapping goes with them
                pass
            finally:
                if self._owner:
                    with contextlib.suppress(FileNotFoundError):
                        self._shm.unlink()  # the name goes at once, so no segment outlives the run

    def __enter__(self) -> StepRing:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = [
    'DEFAULT_CAPACITY',
    'DEFAULT_WAIT_TIMEOUT_S',
    'RingClosed',
    'RingError',
    'RingSpec',
    'RingStopped',
    'RingTimeout',
    'StepBatch',
    'StepRing',
    'ring_topics',
]
