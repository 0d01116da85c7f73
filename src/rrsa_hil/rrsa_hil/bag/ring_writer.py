"""The recorder's ring consumer: the loop's steps from a step ring into the MCAP bag, off the loop thread.

The loop writes each step's values into a :class:`~rrsa_msgs_py.lockstep.ring.StepRing`; a
:class:`RingConsumer` thread (in the loop's process, or in the recorder's own process on a shared
ring) takes the committed steps in batches and writes them:

* **Encoding**: :class:`StepRecords` turns a batch into the bag's MCAP Message records with numpy:
  each topic's CDR (:class:`~rrsa_msgs_py.contract.batch.BatchEncoder`, byte for byte the codec's
  ``encode_values``, what a node publishes) after its record header (channel, log time = the step's
  stamp), step by step in the ring's topic order, into one preallocated buffer; absent values (a node
  that ended early) are left out. The batch is encoded once; :meth:`BagWriter.write_records` appends
  it in parts, cut where a chunk is full or where a queued message comes in.
* **The other topics** (/clock, /bench/damping, /diagnostics, /parameter_events) still arrive as ROS
  messages on the recorder's executor thread; :meth:`RingConsumer.post` queues them with their log
  time and the consumer writes each before the first step at or after that time, so the bag is in log
  time order: a step waits :data:`HOLD_S` after its commit for the messages of its time (one that comes
  later still goes in, next; MCAP readers order by log time).
* **Checkpoints** every ``checkpoint_s`` (0.25 s): the chunk is closed (zstd: its one-shot compress
  releases the GIL, so the loop thread runs meanwhile) and the file flushed; a batch is cut so that
  no chunk grows past the writer's ``chunk_size``. A SIGKILL loses at most what came since.
* **Ending**: :meth:`RingConsumer.stop` takes what is still committed (``drain``), writes the queue and
  returns; the bag itself is closed by its owner. A write that fails (a full disk) stops the thread
  with :attr:`RingConsumer.error` set; the owner abandons the bag.

Pure of ROS: numpy, the bag writer and the contract; the ring is duck-typed (``take``/``release``).
"""

from __future__ import annotations

import heapq
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from rrsa_hil.bag.io import BagWriter
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.contract.batch import batch_encoder

if TYPE_CHECKING:
    from rrsa_msgs_py.lockstep.ring import StepBatch

#: An MCAP Message record's header: opcode, record length, channel id, sequence, log time, publish time.
_HEADER = np.dtype(
    {
        'names': ['op', 'length', 'channel', 'sequence', 'log_time', 'publish_time'],
        'formats': ['<u1', '<u8', '<u2', '<u4', '<u8', '<u8'],
        'offsets': [0, 1, 9, 11, 15, 23],
        'itemsize': 31,
    }
)
HEADER_BYTES = 31

#: Most steps in one batch taken from the ring (0.26 s of the loop: a few chunks of the bag).
MAX_BATCH = 1024
#: How long the consumer sleeps when the ring has nothing new, s.
POLL_S = 0.001
#: A step is written once it was committed this long ago (its wall time in the ring), s: the ROS
#: messages of its time have arrived by then (0: at once).
HOLD_S = 0.05
#: A queued ROS message waits at most this long for the steps before its log time, s (the loop stopped).
QUEUE_WAIT_S = 0.5
#: Fewest steps a batch is encoded with while the loop runs: a batch costs ~150 numpy calls whatever its
#: size, so a paced loop's 4 steps a millisecond taken each poll cost the consumer 117 us of CPU a step,
#: all of it holding the GIL the loop thread needs (paced --rt: 73-85 % of steps late). 256 steps are 64 ms
#: of a 4 kHz loop.
MIN_BATCH = 256
#: A step waits at most this long past its hold for a batch to fill (a slowly paced loop), s.
BATCH_WAIT_S = 0.1


class _Ring(Protocol):
    """What the consumer needs of a step ring (:class:`~rrsa_msgs_py.lockstep.ring.StepRing`)."""

    topics: tuple[str, ...]

    def take(self, max_steps: int | None = None) -> StepBatch | None: ...
    def release(self, n: int) -> None: ...
    @property
    def committed(self) -> int: ...
    @property
    def drained(self) -> bool: ...


class StepRecords:
    """MCAP Message records of batches of ring steps (one preallocated buffer, step-major)."""

    def __init__(self, topics: Sequence[str], channel_ids: Sequence[int], max_steps: int = MAX_BATCH) -> None:
        self.topics = tuple(topics)
        self.encoders = [batch_encoder(C.CODECS[t]) for t in self.topics]
        self.rec = np.array([HEADER_BYTES + e.size for e in self.encoders], dtype=np.int64)
        self.col = np.concatenate([[0], np.cumsum(self.rec)[:-1]]).astype(np.int64)
        #: Bytes of one step's records when every topic is present.
        self.step_bytes = int(self.rec.sum())
        self.max_steps = int(max_steps)
        self._buf = np.zeros((self.max_steps, self.step_bytes), dtype=np.uint8)
        self._hdr = []
        for j, (enc, cid) in enumerate(zip(self.encoders, channel_ids, strict=True)):
            c0 = int(self.col[j])
            h = self._buf[:, c0 : c0 + HEADER_BYTES].view(_HEADER)[:, 0]
            # The constant part of every record, once: opcode, length, channel, sequence 0.
            h['op'] = 0x05
            h['length'] = HEADER_BYTES - 9 + enc.size
            h['channel'] = cid
            h['sequence'] = 0
            self._hdr.append(h)

    def encode(self, k0: int, present: np.ndarray, values: Sequence[np.ndarray]) -> RecordBlock:
        """The records of steps ``k0 .. k0 + n - 1`` (``present`` (n, topics), ``values[j]`` (n, nfields)),
        step by step in topic order, absent values left out (a view of the preallocated buffer: valid
        until the next call)."""
        n = present.shape[0]
        if n > self.max_steps:
            msg = f'a batch of {n} steps, at most {self.max_steps}'
            raise ValueError(msg)
        ks = np.arange(k0, k0 + n, dtype=np.int64)
        t = ks * C.STEP_NS
        buf = self._buf[:n]
        pres = present.astype(bool)
        nt = len(self.topics)
        for j, enc in enumerate(self.encoders):
            c0 = int(self.col[j])
            h = self._hdr[j][:n]
            h['log_time'] = t
            h['publish_time'] = t
            enc.encode(ks, values[j], out=buf[:, c0 + HEADER_BYTES : c0 + int(self.rec[j])])
        if pres.all():
            records = buf.reshape(-1)
            starts = np.arange(n, dtype=np.int64)[:, None] * self.step_bytes + self.col[None, :]
            step_start = np.arange(n + 1, dtype=np.int64) * self.step_bytes
            counts = np.repeat(np.arange(n + 1, dtype=np.int64)[:, None], nt, axis=1)
            times = [t] * nt
            offsets = [starts[:, j] for j in range(nt)]
        else:
            records = buf[np.repeat(pres, self.rec, axis=1)]
            sizes = pres * self.rec[None, :]
            flat = np.cumsum(sizes.ravel())
            starts = (flat - sizes.ravel()).reshape(n, nt)
            step_start = np.concatenate([[0], flat.reshape(n, nt)[:, -1]]).astype(np.int64)
            counts = np.vstack([np.zeros((1, nt), dtype=np.int64), np.cumsum(pres, axis=0)])
            times = [t[pres[:, j]] for j in range(nt)]
            offsets = [starts[pres[:, j], j] for j in range(nt)]
        return RecordBlock(self.topics, records, step_start, counts, times, offsets)


class RecordBlock:
    """The MCAP records of a batch of steps; :meth:`part` gives those of a run of its steps."""

    def __init__(
        self,
        topics: tuple[str, ...],
        records: np.ndarray,
        step_start: np.ndarray,
        counts: np.ndarray,
        times: list[np.ndarray],
        offsets: list[np.ndarray],
    ) -> None:
        self.topics = topics
        self.records = records
        #: Byte offset of each step's first record (n + 1: the end last).
        self.step_start = step_start
        #: Per step (n + 1) and topic, the topic's records before that step.
        self.counts = counts
        self.times = times
        self.offsets = offsets
        self.n = len(step_start) - 1

    def nbytes(self, a: int, b: int) -> int:
        """Bytes of the records of steps a .. b-1 of the block."""
        return int(self.step_start[b] - self.step_start[a])

    def part(self, a: int, b: int) -> tuple[memoryview, list[tuple[str, np.ndarray, np.ndarray]]]:
        """``(records, index)`` of steps a .. b-1 of the block: what :meth:`BagWriter.write_records` takes."""
        o0 = int(self.step_start[a])
        index = []
        for j, topic in enumerate(self.topics):
            i0, i1 = int(self.counts[a, j]), int(self.counts[b, j])
            index.append((topic, self.times[j][i0:i1], self.offsets[j][i0:i1] - o0))
        return self.records[o0 : int(self.step_start[b])].data, index


#: What the owner is told of each batch written: (first step, presence (n, topics), wall times (n,)).
OnSteps = Callable[[int, np.ndarray, np.ndarray], None]


class RingConsumer:
    """The thread that moves a ring's steps into a bag (see the module docstring).

    ``writer`` must have every ring topic added (and the queued topics). ``on_steps(k0, present,
    wall)`` runs on the consumer thread after each batch is written (the recorder's counts).
    """

    def __init__(
        self,
        ring: _Ring,
        writer: BagWriter,
        *,
        on_steps: OnSteps | None = None,
        max_batch: int = MAX_BATCH,
        checkpoint_s: float | None = 0.25,
        poll_s: float = POLL_S,
        hold_s: float = HOLD_S,
        min_batch: int = MIN_BATCH,
    ) -> None:
        self.ring = ring
        self.hold_s = hold_s
        self.min_batch = min_batch
        self.writer = writer
        self.on_steps = on_steps
        self.checkpoint_s = checkpoint_s
        self.poll_s = poll_s
        self.records = StepRecords(ring.topics, [writer.channel_id(t) for t in ring.topics], max_batch)
        self._queue: deque[tuple[str, int, bytes, float]] = deque()
        self._held: list[tuple[int, int, str, bytes, float]] = []
        self._seq = 0
        self._stale_check = 0.0
        self._stop = threading.Event()
        self._drain = True
        self._thread: threading.Thread | None = None
        #: The OSError that stopped the consumer (a full disk), None while it writes.
        self.error: OSError | None = None
        #: Steps written so far (the next step to take).
        self.steps_written = 0
        #: Messages written from the queue so far.
        self.queued_written = 0
        #: Consumer time per batch phase, s: encoding, writing (checkpoints included).
        self.encode_s = 0.0
        self.write_s = 0.0
        self._last_flush = time.monotonic()

    # -- the owner's side (any thread) ----------------------------------------------------------

    def post(self, topic: str, log_ns: int, data: bytes) -> None:
        """Queue a ROS message (not a ring topic) for the bag at ``log_ns`` (thread-safe)."""
        self._queue.append((topic, log_ns, data, time.monotonic()))

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name='rrsa-ring-recorder', daemon=True)
        self._thread.start()

    def stop(self, drain: bool = True, timeout: float | None = 30.0) -> None:
        """Stop the thread: with ``drain``, after it took every step committed so far and the queue."""
        self._drain = drain
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # -- the consumer thread ----------------------------------------------------------------------

    def _run(self) -> None:
        try:
            while True:
                stopping = self._stop.is_set()
                if stopping and not self._drain:
                    break
                if self.step_once():
                    continue
                self._write_queue(None if not stopping and not self.ring.drained else -1)
                if stopping:
                    break  # nothing committed is left (step_once found none after the stop)
                self._checkpoint(False)
                time.sleep(self.poll_s)
            self._write_queue(-1)
            self.writer.flush()
        except OSError as exc:
            self.error = exc

    def step_once(self) -> bool:
        """Write one batch if the ring has one (with the queued messages before its steps); False if none."""
        b = self.ring.take(self.records.max_steps)
        if b is None:
            return False
        now = time.monotonic()
        if self.hold_s > 0 and not self._stop.is_set() and b.n and np.isfinite(b.wall[-1]) and b.wall[-1] <= now + 1.0:
            # Steps committed less than hold_s ago wait: the ROS messages of their time (published
            # at the step, through DDS) are then queued before them, and the file stays in log-time order.
            # (Commit times on another clock than time.monotonic's, seconds ahead of it: no hold.)
            ready = int(np.searchsorted(b.wall, now - self.hold_s, side='right'))
            if self._too_small(b, ready, now):
                return False
            if ready < b.n:
                if ready == 0:
                    return False
                b = self.ring.take(ready)
                assert b is not None  # noqa: S101 - the steps are still committed and not released
        t0 = time.perf_counter()
        block = self.records.encode(b.k0, b.present, b.values)
        self.encode_s += time.perf_counter() - t0
        t1 = time.perf_counter()
        s = 0
        while s < b.n:
            self._write_queue((b.k0 + s) * C.STEP_NS + 1)  # messages up to step k0 + s (log time <= its stamp)
            e = b.n
            if self._held:
                # A queued message of a later step of this batch: the part ends before that step.
                first = self._held[0][0]
                e = min(e, max(s + 1, -(-first // C.STEP_NS) - b.k0))
            # Fill the writer's chunk to its size, not past it: the steps that still fit.
            room = self.writer.chunk_size - self.writer.pending_bytes
            if block.nbytes(s, s + 1) > room and self.writer.pending_bytes:
                self.writer.flush()
                room = self.writer.chunk_size
            fit = int(np.searchsorted(block.step_start, block.step_start[s] + room, side='right')) - 1
            e = min(e, max(s + 1, fit))
            records, index = block.part(s, e)
            self.writer.write_records(records, index)
            self._checkpoint(False)
            s = e
        self.write_s += time.perf_counter() - t1
        self.steps_written = b.k0 + b.n
        if self.on_steps is not None:
            self.on_steps(b.k0, b.present, b.wall)
        n = b.n
        del b  # the views into the ring, before its slots go back
        self.ring.release(n)
        return True

    def _too_small(self, b: StepBatch, ready: int, now: float) -> bool:
        """Whether the ``ready`` steps of batch ``b`` are too few to encode yet (see :data:`MIN_BATCH`):
        not when the batch stops at the ring's wrap with every step of it ready (more follow it), when
        its first step waited :data:`BATCH_WAIT_S` past its hold, or when the loop has ended."""
        if ready >= self.min_batch or self.ring.drained:
            return False
        at_wrap = ready == b.n and self.ring.committed > b.k0 + b.n
        return not at_wrap and now - float(b.wall[0]) < self.hold_s + BATCH_WAIT_S

    def _write_queue(self, before_ns: int | None) -> None:
        """Write the queued messages with a log time < ``before_ns`` (-1: all; None: those of steps
        written, and those waiting longer than :data:`QUEUE_WAIT_S`), in log-time order."""
        q = self._queue
        held = self._held  # a heap by (log time, arrival order)
        while q:
            topic, log_ns, data, t = q.popleft()
            self._seq += 1
            heapq.heappush(held, (log_ns, self._seq, topic, data, t))
        if not held:
            return
        if before_ns is None:
            before_ns = self.steps_written * C.STEP_NS
            now = time.monotonic()
            if now - self._stale_check > 0.1:
                # A message whose steps do not come (the loop stopped) still goes in, after QUEUE_WAIT_S.
                self._stale_check = now
                if any(now - m[4] > QUEUE_WAIT_S for m in held):
                    before_ns = -1
        write = self.writer.write_raw
        while held and (before_ns < 0 or held[0][0] < before_ns):
            log_ns, _seq, topic, data, _t = heapq.heappop(held)
            write(topic, log_ns, data)
            self.queued_written += 1

    def _checkpoint(self, force: bool) -> None:
        if self.checkpoint_s is None:
            return
        now = time.monotonic()
        if force or now - self._last_flush >= self.checkpoint_s:
            self.writer.flush()
            self._last_flush = now

    def stats(self) -> dict[str, Any]:
        """What the consumer did: steps and queued messages written, its encode and write time, s."""
        return {
            'steps_written': self.steps_written,
            'queued_written': self.queued_written,
            'encode_s': round(self.encode_s, 4),
            'write_s': round(self.write_s, 4),
        }
