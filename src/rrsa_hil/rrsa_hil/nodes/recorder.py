"""recorder node: every topic of the run into a rosbag2 bag (MCAP by default), written with rosbags.

Messages are taken raw (CDR bytes, no deserialisation) and written unchanged, only those of the run's
own nodes (:mod:`rrsa_hil.nodes.sources`: by the writer's GID, against the graph): a message of any
other publisher on the recorded topics is dropped, the publisher named once in the log (WARN) and
counted in the stats (``foreign_messages``, ``foreign_publishers``). One clock in the
bag: every message's log time is the run's sim time. A message stamped on a step of the run (the
loop topics, the latched damping, the nodes' diagnostics) is logged at its stamp; /clock at its own
time; any other (``/parameter_events``: stamped by its node's wall clock) at the sim time the loop
has reached, the latest loop step taken so far (0 before the first). So ``ros2 bag play`` replays on the run's time base and
metadata.yaml's ``starting_time`` and ``duration`` are those of the steps recorded.
Every 0.25 s of wall clock the storage is checkpointed (MCAP chunk closed and flushed,
sqlite3 committed), so a SIGKILL of the recorder loses at most those 0.25 s; the run script
then rebuilds a complete bag from what is on disk (:mod:`rrsa_hil.bag.repair`).
The recorder knows the run length: once every per-step topic has all its steps it closes
the bag and exits 0. If no per-step message arrives for ``stall_timeout`` s (diagnostics and
parameter events do not count: stalled nodes still send them) once every per-step topic has sent
one, or the loop has not started within ``start_timeout`` s of the recorder's start (a topic without
its first message: a node still loading), it closes the bag, names the topics that stopped and exits
:attr:`ExitCode.STALLED` (3). Ctrl-C / SIGTERM close the bag cleanly (exit 130), and so does a
crash of the node (:meth:`RecorderNode.destroy_node`).

**On the loop's step ring** (a composed loop: :meth:`RecorderNode.use_ring`, or parameter ``ring``,
the name of a shared-memory ring when the recorder has a process of its own) the per-step topics
are not subscribed: a consumer thread (:mod:`rrsa_hil.bag.ring_writer`) takes the loop's committed
steps in batches, encodes them with numpy into the very CDR bytes and log times the subscriptions
would have recorded and appends them to the bag; the other topics' messages are queued for it with
their log times (:meth:`RecorderNode.record` from any thread), and it checkpoints every 0.25 s. Step
timing comes from the ring's commit times; a ring that overflowed (a paced loop outran the recorder)
ends the recording FAILED with every step before the overflow in the bag.

MCAP chunks are zstd-compressed by default (parameter ``compression``: zstd | none; about a
third of the uncompressed size on the run's signals, see the README "Speed" section).

A full disk (ENOSPC, EDQUOT) does not crash the recorder: it abandons the bag at its last
checkpoint (no summary: :mod:`rrsa_hil.bag.repair` rebuilds it), deletes its reserve file
(parameter ``reserve_file``, :data:`RESERVE_BYTES` written at start so that its last log line,
its stats and the repair find room), logs one ERROR line naming the disk and the step reached
and exits :attr:`ExitCode.DISK_FULL`. The run's parameters (parameter ``run_params``, the run
script's params.yaml) are copied into the bag as ``rrsa_params.yaml`` atomically right after the
bag is created, while there is room.
"""

from __future__ import annotations

import contextlib
import json
import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rcl_interfaces.msg import ParameterType as T
from rclpy.serialization import serialize_message

from rrsa_bench_sim.indicators import WEIGHTINGS
from rrsa_hil.bag.io import BagWriter, describe_disk, is_disk_full
from rrsa_hil.bag.repair import copy_atomic
from rrsa_hil.bag.ring_writer import RingConsumer
from rrsa_hil.nodes.descriptors import read_only
from rrsa_hil.nodes.sources import SourceFilter
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.exit_codes import ExitCode, describe
from rrsa_msgs_py.lockstep import LockstepNode, NodeExit, run_node
from rrsa_msgs_py.lockstep.ring import RingError, StepRing
from rrsa_msgs_py.pacing import STEP_TIMES_FILE, PacingError, StepTimes, check_rate
from rrsa_msgs_py.params import ParameterError

_STAMP = struct.Struct('<iI')

#: Wall-clock period of the storage checkpoints: the most a crash of the recorder can lose, s.
CHECKPOINT_S = 0.25
#: MCAP chunk size: a chunk is closed when it reaches this size or at a checkpoint.
CHUNK_BYTES = 256 * 1024
#: metadata.yaml ``custom_data`` key: the rate /clock was published at, Hz (road_profile ``road.clock_rate``).
CLOCK_RATE_KEY = 'rrsa_clock_rate'
#: How often the recorder's node checks its ring consumer (done, failed, overflowed), s of wall clock.
RING_POLL_S = 0.02
#: Bytes of the reserve file, deleted on a full disk to make room for the last log line, stats and repair.
RESERVE_BYTES = 1024 * 1024


class RecorderNode(LockstepNode):
    #: Built without a stop signal raising inside the constructor (rrsa_msgs_py.lockstep.run_nodes): it
    #: opens the bag there, and only a node in the process's list is destroyed (its bag closed).
    BUILD_WHOLE = True

    def __init__(self, ring: StepRing | None = None) -> None:
        super().__init__(C.NODE_RECORDER)
        #: The loop's step ring (None: the per-step topics are subscribed, one message at a time) and
        #: the thread that writes its steps into the bag.
        self.ring: StepRing | None = None
        self._own_ring = False
        self._ring_stats: dict[str, Any] | None = None
        self.consumer: RingConsumer | None = None
        self.bag_path = Path(
            self.declare_parameter('bag', 'bag', read_only('bag directory to write (rosbag2)', T.PARAMETER_STRING)).value
        )
        storage = self.declare_parameter(
            'storage', 'mcap', read_only('bag storage', T.PARAMETER_STRING, choices=('mcap', 'sqlite3'))
        ).value
        self.stall_timeout = float(
            self.declare_parameter(
                'stall_timeout',
                10.0,
                read_only(
                    'end the run as stalled after this long without a step, once steps came [s]', T.PARAMETER_DOUBLE, lo=0.0
                ),
            ).value
        )
        self.start_timeout = float(
            self.declare_parameter(
                'start_timeout',
                60.0,
                read_only('end the run as not started after this long without its first step [s]', T.PARAMETER_DOUBLE, lo=0.0),
            ).value
        )
        self.stats_file = str(
            self.declare_parameter(
                'stats_file', '', read_only("the run's stats JSON to write at the end ('' = none)", T.PARAMETER_STRING)
            ).value
        )
        # Not used while recording: it travels with the bag's parameters to tell `rrsa analyze` how to weight comfort.
        self.declare_parameter(
            'comfort_weighting',
            'thesis',
            read_only('comfort weighting rrsa analyze uses for this bag', T.PARAMETER_STRING, choices=WEIGHTINGS),
        )
        compression = str(
            self.declare_parameter(
                'compression', 'zstd', read_only('MCAP chunk compression', T.PARAMETER_STRING, choices=('zstd', 'none'))
            ).value
        )
        reserve = str(
            self.declare_parameter(
                'reserve_file',
                '',
                read_only("disk space held for the bag's close on a full disk ('' = none)", T.PARAMETER_STRING),
            ).value
        )
        run_params = str(
            self.declare_parameter(
                'run_params', '', read_only("the run's parameters file, stored with the bag", T.PARAMETER_STRING)
            ).value
        )
        # The loop's step ring in shared memory (its name; '' = none): the per-step topics come from it.
        ring_name = str(
            self.declare_parameter(
                'ring', '', read_only("the loop's step ring in shared memory ('' = none)", T.PARAMETER_STRING)
            ).value
        )
        try:
            rate = check_rate(
                self.declare_parameter('rate', 0.0, read_only("the run's pace (0 = full speed)", T.PARAMETER_DOUBLE)).value
            )
        except PacingError as exc:
            raise ParameterError(f'recorder: {exc}') from None
        self.realtime = rate > 0.0  # paced: the collector out of the steps
        self.t_first: float | None = None
        self.closed = True  # until the bag is open: destroy_node after a failed start has nothing to close
        if storage not in ('mcap', 'sqlite3'):
            msg = f'parameter storage must be mcap or sqlite3, got {storage!r}'
            raise ParameterError(msg)
        if compression not in ('zstd', 'none'):
            msg = f'parameter compression must be zstd or none, got {compression!r}'
            raise ParameterError(msg)
        self.reserve = Path(reserve) if reserve else None
        compressed = storage == 'mcap' and compression != 'none'
        try:
            if self.reserve is not None:
                self.reserve.write_bytes(bytes(RESERVE_BYTES))
            self.writer = BagWriter(
                self.bag_path,
                storage,
                chunk_size=CHUNK_BYTES,
                flush_interval=CHECKPOINT_S,
                compression='zstd' if compressed else None,
            )
            self.closed = False
            if run_params:
                # Now, while there is room: a disk that fills later cannot leave the bag without its parameters.
                copy_atomic(Path(run_params), self.bag_path / 'rrsa_params.yaml')
        except OSError as exc:
            self._drop_reserve()
            msg = f'cannot start the bag {self.bag_path} on {describe_disk(self.bag_path)}: {exc.strerror or exc}'
            raise ParameterError(msg) from None
        self.per_step = [t.name for t in C.topics_for_mode(self.mode, per_step=True)]
        if ring is None and ring_name:
            try:
                ring = StepRing.attach(ring_name)
            except RingError as exc:
                self.close()
                raise ParameterError(f'recorder: parameter ring: {exc}') from None
            self._own_ring = True
        self.counts: dict[str, int] = {}
        #: Distinct steps 0..n-1 recorded per per-step topic (what completion counts).
        self.distinct: dict[str, int] = {t: 0 for t in self.per_step}
        #: Per-step messages for a step already recorded (a foreign publisher, a copy taken twice).
        self.duplicates = 0
        self._clock_ns: int | None = None
        self._clock_rate: float | None = None
        self.exit_code: ExitCode | None = None
        #: Wall-clock completion of each step (every per-step topic of it taken): wall time per
        #: step, and with ``rate`` > 0 the steps that missed their deadline.
        self.times = StepTimes(self.n_steps, rate)
        #: Composed with the loop: its counters for the stats file (late steps, outside readers' drops).
        self.loop_stats: Callable[[], dict[str, Any]] | None = None
        self._parts = bytearray(self.n_steps)
        self.last_rx = self.t_created = time.monotonic()
        #: The run's sim time reached, ns: the latest step stamp of a loop topic (the log time of every other message).
        self._sim_ns = [0]
        #: Keeps only what the run's own nodes publish (a stray publisher on the run's topics, another
        #: program's /parameter_events): named once each in the log, counted in the stats.
        held = frozenset(spec.name for spec in C.topics_for_mode(self.mode) if not spec.per_step)
        self.sources = SourceFilter(self, self.get_logger().warning, hold=held)
        for spec in C.topics_for_mode(self.mode):
            self.writer.add_topic(spec.name, spec.type_name)
            self.counts[spec.name] = 0
            if ring is None or not spec.per_step:
                self.fast_subscription(spec.name, self._callback(spec.name), take=self._take_for(spec.name))
        self.create_timer(0.5, self._watch, clock=rclpy.clock.Clock())
        self._checkpoint_timer = self.create_timer(CHECKPOINT_S, self.checkpoint, clock=rclpy.clock.Clock())
        if ring is not None:
            try:
                self.use_ring(ring)
            except ParameterError:
                self.close()
                raise
        self.get_logger().info(
            f'recording {len(self.counts)} topics into {self.bag_path} ({storage}{", zstd" if compressed else ""})'
        )

    def _take_for(self, topic: str) -> Callable[[Any], Callable[..., Any]]:
        """For :meth:`fast_subscription`: the take of ``topic`` that keeps the run's own messages only."""

        def make(sub: Any) -> Callable[..., Any]:
            return self.sources.take_for(sub, topic)

        return make

    def _callback(self, name: str) -> Any:
        write = self.writer.write_raw
        counts = self.counts
        unpack = _STAMP.unpack_from
        n = self.n_steps
        seen = bytearray(n) if name in self.per_step else None
        distinct = self.distinct
        step_ns = C.STEP_NS
        parts = self._parts
        whole = len(self.per_step)
        is_driver = name == C.TOPIC_ROAD
        times = self.times
        now = self._sim_ns

        is_clock = name == C.TOPIC_CLOCK

        def on_msg(buf: bytes) -> None:
            if self.closed or self.consumer is not None:  # on a ring, the consumer thread owns the bag
                return
            sec, nsec = unpack(buf, 4)
            t_ns = sec * 1_000_000_000 + nsec
            log_ns = now[0]
            if is_clock:
                # /clock (at the road profile's clock_rate, not per step): at its own time.
                log_ns = t_ns
                self._note_clock(t_ns)
            elif not t_ns % step_ns and 0 <= t_ns < n * step_ns:
                # A stamp on a step of the run (a loop topic, the latched damping, diagnostics): its own,
                # so the bag's times do not depend on when it arrived. Only loop topics move the time reached.
                log_ns = t_ns
                if seen is not None and t_ns > now[0]:
                    now[0] = t_ns
            try:
                write(name, log_ns, buf)
            except OSError as exc:
                self.disk_failed(exc)
            counts[name] += 1
            if seen is not None:
                # Progress is loop messages only: a stalled node still sends diagnostics.
                self.last_rx = time.monotonic()
                if self.t_first is None:
                    self.t_first = self.last_rx
                # Completion counts distinct steps: a second message for a step (a foreign publisher,
                # a stale or duplicate stamp) must not close the bag before the loop's last step is in.
                k, rem = divmod(t_ns, step_ns)
                if not rem and 0 <= k < n and not seen[k]:
                    seen[k] = 1
                    distinct[name] += 1
                    parts[k] += 1
                    if k == 0 and is_driver:
                        # The step driver's first sample: step 0's release (other nodes publish their
                        # step-0 outputs as they start, before it).
                        times.release_seen(self.last_rx)
                    if parts[k] == whole:
                        times.complete(k, self.last_rx)
                    if distinct[name] >= n and self.complete():
                        self.take_the_rest()
                        self.finish(ExitCode.OK)
                elif not rem and 0 <= k < n:
                    self.duplicates += 1

        return on_msg

    def take_the_rest(self) -> None:
        """Write what the other topics' subscriptions hold already, before the bag closes complete.

        The last loop message completes the run, but a message sent before it on another topic (a
        node's /diagnostics of step 997, say) travels on a writer of its own and may be waiting in
        its subscription still: the loop takes the subscriptions one after another. A replay
        (bag_player) makes sure all it sent before the bag's last step is here by then.
        """
        for sub, cb in list(self._fast):
            if sub.topic_name in self.per_step:
                continue  # the loop topics complete the run: nothing of theirs is left to take
            take = getattr(sub, 'rrsa_take', None)  # the source filter's take: a foreign message stays out
            while not self.closed:
                got = take(sub.msg_type, True) if take is not None else sub.handle.take_message(sub.msg_type, True)
                if got is None:
                    break
                cb(got[0])

    def _deliver_held(self, topic: str, data: bytes) -> None:
        """A held message of an own writer (see :meth:`SourceFilter.release`) through its topic's callback."""
        for sub, cb in self._fast:
            if sub.topic_name == topic:
                cb(data)
                return

    # -- the ring's path (the loop's steps from a StepRing; see rrsa_hil.bag.ring_writer) ------------

    def use_ring(self, ring: StepRing) -> None:
        """Take the per-step topics from the loop's step ring from now on (call it before the loop's first
        step): their subscriptions go, the other topics' callbacks queue their messages for the ring
        consumer's thread, which owns the bag from here on (batches, queue, checkpoints; no lock needed:
        the executor thread only queues), and a timer ends the node (:class:`NodeExit` from it) when every
        step is in, a write failed, or the ring overflowed. :class:`ParameterError` for a ring of other topics.
        """
        if self.ring is not None:
            msg = 'recorder: already on a ring'
            raise ParameterError(msg)
        if set(ring.topics) != set(self.per_step):
            msg = f'recorder: the ring holds {", ".join(ring.topics)}; mode {self.mode} records {", ".join(self.per_step)}'
            raise ParameterError(msg)
        self.ring = ring
        kept = []
        for sub, _cb in self._fast:
            topic = sub.topic_name
            if topic in self.per_step:
                self.destroy_subscription(sub)
            else:
                cb = self._ring_post(topic)
                sub.callback = cb
                kept.append((sub, cb))
        self._fast[:] = kept
        self.destroy_timer(self._checkpoint_timer)  # the consumer checkpoints
        self._ring_done = False
        self.consumer = RingConsumer(ring, self.writer, on_steps=self._ring_steps, checkpoint_s=CHECKPOINT_S)
        self.consumer.start()
        self.create_timer(RING_POLL_S, self._ring_poll, clock=rclpy.clock.Clock())

    def record(self, topic: str, log_ns: int, data: bytes) -> None:
        """Put one message into the bag at ``log_ns`` from any thread (e.g. a /parameter_events message
        logged at the step its change took effect). On a ring it is queued for the consumer thread (which
        owns the bag: never call ``writer.write_raw`` directly then); otherwise written at once."""
        if self.closed:
            return
        self.counts[topic] += 1
        if self.consumer is not None:
            self.consumer.post(topic, log_ns, data)
            return
        try:
            self.writer.write_raw(topic, log_ns, data)
        except OSError as exc:
            self.disk_failed(exc)

    def _ring_post(self, name: str) -> Any:
        """A non-per-step topic's callback in ring mode: its log time by the rules of :meth:`_callback`
        (the time reached is the loop's last committed step), queued for the consumer thread."""
        counts = self.counts
        unpack = _STAMP.unpack_from
        n = self.n_steps
        step_ns = C.STEP_NS
        ring = self.ring
        assert ring is not None  # noqa: S101 - ring mode only
        is_clock = name == C.TOPIC_CLOCK

        def on_msg(buf: bytes) -> None:
            if self.closed or self.consumer is None:
                return
            sec, nsec = unpack(buf, 4)
            t_ns = sec * 1_000_000_000 + nsec
            if is_clock:
                log_ns = t_ns
                self._note_clock(t_ns)
            elif not t_ns % step_ns and 0 <= t_ns < n * step_ns:
                log_ns = t_ns
            else:
                log_ns = max(0, ring.committed - 1) * step_ns
            self.consumer.post(name, log_ns, buf)
            counts[name] += 1

        return on_msg

    def _ring_steps(self, k0: int, present: Any, wall: Any) -> None:
        """A batch of steps is in the bag (consumer thread): counts, completion, step timing."""
        ring = self.ring
        assert ring is not None  # noqa: S101 - ring mode only
        n = present.shape[0]
        # Steps past the run (a loop that overran its length) are in the bag but count for nothing.
        m = max(0, min(n, self.n_steps - k0))
        pres = present[:m].astype(bool)
        for j, topic in enumerate(ring.topics):
            c = int(pres[:, j].sum())
            self.counts[topic] += int(present[:, j].sum())
            self.distinct[topic] += c
        if m:
            self.last_rx = time.monotonic()
            if self.t_first is None:
                # The loop's own start (monotonic, host-wide), not when this poll first saw its steps: the
                # run's wall time must not lose the steps the ring held before the first poll.
                start = ring.start_time
                self.t_first = start if start is not None else float(wall[0])
                self.times.release_seen(self.t_first)
            whole = np.flatnonzero(pres.all(axis=1))
            t = np.asarray(wall[:m], dtype=np.float64)[whole]
            # Steps the loop gave no wall time (NaN) are timed when the recorder took them.
            self.times.done[k0 + whole] = np.where(np.isfinite(t), t, self.last_rx)
        if self.complete():
            self._ring_done = True

    def _ring_poll(self) -> None:
        """Ring mode: end the node when every step is in, on a failed write, or on the loop's overflow."""
        consumer, ring = self.consumer, self.ring
        if self.closed or consumer is None or ring is None:
            return
        if consumer.error is not None:
            self.disk_failed(consumer.error)
        elif self._ring_done:
            self.finish(ExitCode.OK)
        elif ring.overflowed and ring.drained:
            self._fail(
                ExitCode.FAILED,
                f'the loop outran the recorder: its ring overflowed at step {ring.overflow_step} '
                f'({ring.dropped_steps} steps not recorded); the bag ends before that step',
            )

    def _stop_consumer(self) -> None:
        """The consumer thread takes what the loop committed, writes its queue and ends (the bag is then ours)."""
        consumer = self.consumer
        if consumer is None:
            return
        if consumer.running:
            consumer.stop(drain=not self.closed)
        exc = consumer.error
        if exc is not None and not self.closed:
            # What disk_failed does, without its finish: this runs inside close() and finish().
            self.closed = True
            self.writer.abandon()
            self._drop_reserve()
            what = 'disk full' if is_disk_full(exc) else 'cannot write the bag'
            self.get_logger().error(
                f'{what}: {exc.strerror or exc} writing {self.bag_path} on {describe_disk(self.bag_path)}; '
                f'the bag is kept up to its last checkpoint'
            )
            if self.exit_code is None:
                self.exit_code = ExitCode.DISK_FULL if is_disk_full(exc) else ExitCode.FAILED

    def _note_clock(self, t_ns: int) -> None:
        """The second /clock message tells the rate the step driver publishes it at: into the bag's
        metadata (``custom_data`` ``rrsa_clock_rate``, Hz)."""
        prev = self._clock_ns
        self._clock_ns = t_ns
        if prev is None or self._clock_rate is not None or t_ns <= prev:
            return
        self._clock_rate = 1e9 / (t_ns - prev)
        self.writer.set_custom_data(CLOCK_RATE_KEY, f'{self._clock_rate:g}')

    @property
    def received(self) -> int:
        """Messages taken so far (all topics)."""
        return sum(self.counts.values())

    def complete(self) -> bool:
        return all(self.distinct[t] >= self.n_steps for t in self.per_step)

    def _watch(self) -> None:
        if self.closed:
            return
        if self.sources.held:
            self.sources.release(self._deliver_held)
        if self.stats_file:
            # Progress for the run script (written atomically: it reads while we write). A full disk
            # only costs this progress report: the bag's own write reports it.
            steps = min(self.counts[t] for t in self.per_step)
            tmp = Path(self.stats_file + '.tmp')
            try:
                tmp.write_text(
                    json.dumps({'steps': steps, 'of': self.n_steps, 'running': True, 'messages': sum(self.counts.values())})
                )
                tmp.replace(self.stats_file)
            except OSError:
                tmp.unlink(missing_ok=True)
        now = time.monotonic()
        idle = now - self.last_rx
        if self.t_first is None:
            if idle > self.start_timeout:
                self._fail(
                    ExitCode.STALLED,
                    f'the run did not start: no loop message for {idle:.1f} s (the nodes log which subscribers they wait for)',
                )
        elif not all(self.counts[t] for t in self.per_step):
            # Start-up: some node has not sent its first message yet (still loading: the compensator
            # takes seconds on a loaded machine, a fresh clone compiles every module first) while the
            # road profile already ran ahead. The loop has not stalled, it has not started: only
            # start_timeout applies, counted from the recorder's start, as the nodes' watchdogs arm
            # only once the loop went round.
            if now - self.t_created > self.start_timeout:
                silent = [t for t in self.per_step if not self.counts[t]]
                self._fail(
                    ExitCode.STALLED,
                    f'the run did not start: no message on {", ".join(silent)} {now - self.t_created:.1f} s after '
                    'the recorder started (the nodes log which subscribers they wait for)',
                )
        elif idle > self.stall_timeout:
            low = min(self.counts[t] for t in self.per_step)
            stalled = [t for t in self.per_step if self.counts[t] == low]
            self._fail(ExitCode.STALLED, f'no loop message for {idle:.1f} s; stalled at step {low}: {", ".join(stalled)}')

    def checkpoint(self) -> None:
        """Put everything received so far on disk (MCAP: close the chunk and flush; sqlite3: commit).

        rosbags alone writes MCAP in 1 MiB chunks and sqlite3 in one transaction; without this a
        SIGKILL would lose up to a chunk (about 500 steps) or the whole sqlite3 run.
        """
        if not self.closed and self.consumer is None:
            try:
                self.writer.flush()
            except OSError as exc:
                self.disk_failed(exc)

    def disk_failed(self, exc: OSError) -> None:
        """A write of the bag failed (disk full): abandon the bag at its last checkpoint, free the reserve,
        one line naming the disk and the step reached, exit DISK_FULL (other OSErrors: FAILED)."""
        self.closed = True
        if self.consumer is not None:
            self.consumer.stop(drain=False)
        self.writer.abandon()
        self._drop_reserve()
        # The loop's step: the road profile runs ahead of it, the power monitor may lag it.
        steps = max(self.counts[t] for t in self.per_step if t != C.TOPIC_ROAD)
        every = min(self.counts[t] for t in self.per_step)
        what = 'disk full' if is_disk_full(exc) else 'cannot write the bag'
        t_reached = max(steps - 1, 0) * C.STEP_NS / 1e9
        self._fail(
            ExitCode.DISK_FULL if is_disk_full(exc) else ExitCode.FAILED,
            f'{what}: {exc.strerror or exc} writing {self.bag_path} on {describe_disk(self.bag_path)}; '
            f'stopped at step {steps} of {self.n_steps} (t = {t_reached:.2f} s of {self.duration:g} s; '
            f'every topic up to step {every}); the bag is kept up to its last checkpoint',
        )

    def _drop_reserve(self) -> None:
        if self.reserve is not None:
            with contextlib.suppress(OSError):
                self.reserve.unlink(missing_ok=True)

    def _release_ring(self) -> None:
        """Tell the loop the recorder takes no more (once), and detach from a ring it attached to."""
        ring = self.ring
        if ring is not None and self._ring_stats is None:
            self._ring_stats = ring.stats()  # kept for the stats file: an attached ring's memory goes now
            ring.close_reader()  # a loop waiting on a full ring stops waiting
            if self._own_ring:
                ring.close()

    def _release_held(self) -> None:
        """The bag's end: the held messages in (own or never named) or counted (foreign), before it closes."""
        if not self.closed and hasattr(self, 'sources') and self.sources.held:
            self.sources.release(self._deliver_held, final=True)

    def close(self) -> None:
        self._release_held()  # an end by Ctrl-C, SIGTERM or a crash too
        self._stop_consumer()
        if not self.closed:
            self.closed = True
            try:
                self.writer.close()
            except OSError as exc:
                # The summary did not fit: what was flushed stays for the repair; say so, don't crash.
                self.writer.abandon()
                self._drop_reserve()
                self.get_logger().error(f'disk full: closing {self.bag_path} on {describe_disk(self.bag_path)}: {exc.strerror}')
                if self.exit_code is None and is_disk_full(exc):
                    self.exit_code = ExitCode.DISK_FULL
        self._drop_reserve()
        self._release_ring()

    def flush_outputs(self, timeout: float = 1.0) -> None:
        """Nothing to wait for: the recorder's output is its bag, which :meth:`destroy_node` closes."""

    def destroy_node(self) -> None:
        """Close the bag first: on any end of the process (done, stalled, Ctrl-C, SIGTERM, a crash)."""
        self.close()
        super().destroy_node()
        if hasattr(self, 'sources'):  # not when the start failed before it
            self.sources.close()

    def _record_timing(self, code: ExitCode) -> None:
        """The run's step timing as the recorder's last /diagnostics message in the bag (written
        directly: the bag closes next), so the bag itself says how the run kept pace."""
        if self.closed:
            return
        timing = self.times.timing()
        late = timing.rate > 0 and timing.late_over_period_fraction > 0.01
        level = 2 if code not in (ExitCode.OK,) else (1 if late else 0)
        text = 'run complete' if code == ExitCode.OK else f'run ended: {describe(code)}'
        if timing.rate > 0:
            text += f'; paced at {timing.rate:g} x real time, {timing.late_steps} of {timing.steps} steps late'
        values = {f'timing {k}': str(v) for k, v in timing.as_dict().items()}
        values['complete'] = str(code == ExitCode.OK)
        k = max(0, min(self.n_steps - 1, int(self.times.steps_done()) - 1))
        msg = C.diagnostic_array(k, [C.diagnostic_status(self.get_name(), text, level, self.get_name(), values)])
        try:
            self.writer.write_raw(C.TOPIC_DIAGNOSTICS, k * C.STEP_NS, serialize_message(msg))
        except OSError as exc:
            self.disk_failed(exc)

    def _fail(self, code: ExitCode, why: str) -> None:
        """Log ``why`` as an ERROR and :meth:`finish` with ``code``, ``why`` the process's last word."""
        self.get_logger().error(why)
        self.finish(code, why)

    def finish(self, code: ExitCode, why: str = '') -> None:
        """Close the bag, write the run's stats and leave the process with ``code``; ``why``: the
        cause of a failed end, in the process's last line (composed: ``[graph] node recorder ...: why``,
        which the run script's summary quotes)."""
        self._release_held()
        self._stop_consumer()
        self._record_timing(code)
        self.close()
        if self.exit_code in (ExitCode.DISK_FULL, ExitCode.FAILED) and code == ExitCode.OK:
            code = self.exit_code  # every step arrived, but the bag's summary did not fit
        self.exit_code = code
        summary = ', '.join(f'{t}={c}' for t, c in self.counts.items())
        wall = time.monotonic() - (self.t_first or time.monotonic())
        steps = min(self.counts[t] for t in self.per_step)
        rate = steps / wall if wall > 0 else 0.0
        timing = self.times.timing()
        self.get_logger().info(
            f'bag closed ({summary}); {steps} steps in {wall:.2f} s wall, {rate:.0f} steps/s; wall per step '
            f'p50 {timing.wall_per_step_p50_us:.0f} us, p99 {timing.wall_per_step_p99_us:.0f} us, '
            f'max {timing.wall_per_step_max_us:.0f} us'
            + (
                f'; paced at {timing.rate:g}: {timing.late_steps} steps late ({100 * timing.late_fraction:.2f} %)'
                if timing.rate > 0
                else ''
            )
            + (
                f'; {self.sources.dropped} message(s) of {len(self.sources.foreign)} publisher(s) not of this run not recorded'
                if self.sources.foreign
                else ''
            )
        )
        if self.stats_file:
            stats = {
                'steps': steps,
                'wall_s': wall,
                'steps_per_second': rate,
                'realtime_factor': rate / C.STEP_HZ,
                'exit_code': int(code),
                'duplicate_steps': self.duplicates,
                # Messages of writers not of this run, dropped (the log names each writer once).
                'foreign_messages': self.sources.dropped,
                'foreign_publishers': sorted({f'{node} on {topic}' for topic, node in self.sources.foreign}),
                'timing': timing.as_dict(),
            }
            if self.loop_stats is not None:
                stats['loop'] = self.loop_stats()
            if self.ring is not None and self.consumer is not None:
                ring_stats = self._ring_stats if self._ring_stats is not None else self.ring.stats()
                stats['ring'] = {**ring_stats, **self.consumer.stats()}
            tmp = Path(self.stats_file + '.tmp')
            try:
                tmp.write_text(json.dumps(stats))
                tmp.replace(self.stats_file)
                # Wall-clock completion of every step, s from step 0's release (NaN: not complete).
                self.times.save(Path(self.stats_file).with_name(STEP_TIMES_FILE))
            except OSError:
                tmp.unlink(missing_ok=True)
        raise NodeExit(code, self.get_name(), '' if code == ExitCode.OK else why or f'recorder: {describe(code)}')


def main(args: list[str] | None = None) -> None:
    # drain: on a stop signal the recorder first takes what the loop nodes still had on its way to it.
    run_node(RecorderNode, args, interrupted=ExitCode.INTERRUPTED, drain=(C.NODE_RECORDER,))
