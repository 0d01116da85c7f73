"""The composed graph's controller-manager loop: one thread steps every node, ROS off the loop.

As ros2_control's ``controller_manager`` keeps its loop: one **loop thread** calls each node's step
(the very ``*Step`` component the node runs in its own process) in the loop's schedule order on one
:class:`~.interfaces.Frame` (a float slot per field of every loop topic: values by value, no
message, no CDR, no rclpy call), then hands the step's values to

* the **step ring** (:mod:`.ring`): the recorder of the process takes every step from it in
  batches, encodes and writes the bag on its own thread (at full speed the loop waits for it when
  the ring is full; paced, an overflow is counted and ends the run incomplete);
* the **topic outboxes** (:class:`RealtimeTopic`, realtime_tools' ``RealtimePublisher`` with a
  queue): only for a topic that a reader outside the loop subscribes (``ros2 topic echo``, the live
  view, a recorder of its own), the loop copies the topic's values into a preallocated slot; the
  **publisher thread** (:class:`TopicPublisher`) encodes and publishes them as the standard
  message. A full outbox (a reader too slow, stopped) drops the step for that topic, counted; the
  loop never waits for it, and a topic nobody reads costs the loop one flag test.

The nodes stay rclpy nodes under their own names: their parameters, services, timers
(diagnostics, watchdog) and the recorder's non-loop subscriptions are served by the process's
**main thread** (:func:`spin_loop`), which also hands an accepted parameter change to the loop
(the node's pending section, taken by its step at the next step boundary: a dict pop under the
GIL, never a wait) and logs what the loop reports (its rare log lines, its end, a fault).

Paced (``rate`` > 0): step k is released at ``t0 + k / (4000 rate)``; the loop sleeps to each
release; with ``--rt`` (:mod:`.realtime`) the loop thread asks for SCHED_FIFO, one core (the other
threads the others) and locked memory, and the collector is kept out of the loop. Late steps (done
after the next release), the worst lateness and overruns are counted (:meth:`ControlLoop.stats`).
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy_impl
from rclpy.node import Node

from .. import contract as C
from ..exit_codes import ExitCode
from ..profiling import PROFILE
from . import safepoint
from .interfaces import Frame
from .node import LockstepNode, NodeExit
from .realtime import GcControl, apply_rt, rt_requested
from .spin import _SlowPath

RCLError = _rclpy_impl.RCLError

#: Steps an outbox holds for its publisher thread (0.5 s at 4 kHz): a reader slower than that loses steps.
OUTBOX_DEPTH = 2048
#: The publisher thread checks which topics have readers every this many seconds.
MATCH_PERIOD_S = 0.05
#: The publisher thread sleeps this long when its outboxes are empty, s.
PUBLISH_IDLE_S = 0.001
#: Share of the wall clock the publisher thread of a paced loop may spend publishing to outside readers: it holds the
#: GIL the loop thread needs (one publish to another process is 50-100 us of Python and rmw), and at
#: 4 kHz an unbounded thread took the loop from 122 to 266 us of CPU a step (paced --rt, 10 s: 36.8 s of
#: wall). Over its share it sleeps; its outboxes fill and the loop drops their steps (counted), as
#: realtime_tools' RealtimePublisher drops a message while its thread is busy.
PUBLISH_DUTY = 0.2
#: Longest burst of publishing before the thread sleeps out its share, s.
PUBLISH_BURST_S = 0.0005
#: Paced, a topic whose outbox is more than THIN_BACKLOG steps behind is thinned to the steps that are
#: multiples of THIN_EVERY (dropped otherwise, counted): under load a reader still gets an even 200 Hz,
#: the live view's default rate (rrsa_hil.nodes.live_view.DEFAULT_RATE_HZ; it shows those very steps),
#: instead of bursts and gaps of every step.
THIN_HZ = 200.0
THIN_EVERY = round(C.STEP_HZ / THIN_HZ)
THIN_BACKLOG = 8
#: GIL switch interval of a paced loop process, s (CPython's 5 ms default: the loop, woken at its
#: release, could wait that long for a thread that holds the GIL).
LOOP_SWITCH_INTERVAL_S = 0.0001
#: The main thread serves at most this many kinds of ready work (a timer, subscriptions, services) a period ...
SERVE_POLLS = 8
#: ... of this, s (each poll builds a wait set of the six nodes' timers and ~40 services: ~0.1-0.3 ms of
#: the GIL the loop thread may want; 20 ms keeps ``ros2 param set`` and the diagnostics prompt).
SERVE_PERIOD_S = 0.02


def _cpu_timed(node: str, fn: Callable[[int], None]) -> Callable[[int], None]:
    """``fn`` with the loop thread's CPU time of each call added to the profile's ``(node, 'physics')``.

    CPU, not wall time: on a loaded machine a call's wall time is mostly the time its thread waited
    for a core (or the GIL)."""
    assert PROFILE is not None  # noqa: S101 - profiling only
    acc = PROFILE.ns[node]
    calls = PROFILE.calls[node]
    clock = time.thread_time_ns

    def timed(k: int) -> None:
        t0 = clock()
        try:
            fn(k)
        finally:
            acc['physics'] += clock() - t0
            calls['physics'] += 1

    return timed


class LoopFault(Exception):
    """A node's step stopped the run (a trip): ``node``, exit ``code``, ``message``."""

    def __init__(self, node: str, code: ExitCode, message: str) -> None:
        super().__init__(message)
        self.node = node
        self.code = code
        self.message = message


class RealtimeTopic:
    """One loop topic's outbox: a preallocated queue of ``depth`` steps of its values, filled by the loop
    (:meth:`offer`) while :attr:`matched`, emptied by the publisher thread. Single producer, single
    consumer; ``head``/``tail`` each written by one side only (the GIL orders the stores)."""

    def __init__(self, topic: str, frame: Frame, pub: Any, depth: int = OUTBOX_DEPTH) -> None:
        self.topic = topic
        self.pub = pub
        self.a, self.b = frame.spans[topic]
        self.values = frame.values
        self.depth = depth
        self.slots = [[0.0] * (self.b - self.a) for _ in range(depth)]
        self.steps = [0] * depth
        self.head = 0
        self.tail = 0
        #: Set by the publisher thread: a reader is matched (the loop offers its steps).
        self.matched = False
        #: The first step the loop offered (None: never matched).
        self.matched_at: int | None = None
        self.published = 0
        self.dropped = 0
        self.enc = C.CODECS[topic].encode_values
        #: Lossless (the outside recorder of ``--compose loop``): a full outbox makes the loop wait, and a
        #: refused publish is retried, instead of dropping the step.
        self.lossless = False
        #: Set by the loop: it stopped (a lossless wait ends).
        self.stop = False

    def offer(self, k: int) -> None:
        """The loop thread: step ``k``'s values from the frame into the outbox, or dropped if it is full."""
        if self.matched_at is None:
            self.matched_at = k
        h = self.head
        if h - self.tail >= self.depth:
            if not self.lossless:
                self.dropped += 1
                return
            while h - self.tail >= self.depth and not self.stop:
                time.sleep(0.0002)
        i = h % self.depth
        self.slots[i][:] = self.values[self.a : self.b]
        self.steps[i] = k
        self.head = h + 1


class TopicPublisher:
    """The publisher thread: per loop topic, the readers it has (``get_subscription_count``, every
    :data:`MATCH_PERIOD_S`), and the outboxes published as standard messages; the loop's events
    (``/bench/damping`` announcements) too."""

    def __init__(self, topics: list[RealtimeTopic], loop: ControlLoop) -> None:
        self.topics = topics
        self.loop = loop
        self.events: deque[tuple[Any, bytes]] = deque()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='topic-publisher', daemon=True)
        self.errors = 0

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        """Publish what is queued, then end the thread (at once if it never started)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)

    def _match(self) -> None:
        for t in self.topics:
            try:
                n = t.pub.get_subscription_count()
            except (RCLError, RuntimeError):
                n = 0
            if n > 0 and not t.matched:
                t.matched = True
            elif n == 0 and t.matched:
                t.matched = False

    def _publish(self) -> bool:
        busy = False
        # Paced only: at full speed the loop has no deadline, and the outside readers get every step it can.
        paced = self.loop.rate > 0.0
        # Time spent publishing thinned topics since the last pause, s (a lossless topic's time is not
        # the budget's: its waits for a full reader once made the budget sleep 10 s).
        spent = 0.0
        while self.events:
            pub, data = self.events.popleft()
            self._send(pub, data)
            busy = True
        for t in self.topics:
            tail, head = t.tail, t.head
            thin = paced and not t.lossless
            while tail < head:
                i = tail % t.depth
                if thin and head - tail > THIN_BACKLOG and t.steps[i] % THIN_EVERY:
                    t.dropped += 1
                    tail += 1
                    t.tail = tail
                    continue
                t_send = time.monotonic()
                data = t.enc(t.steps[i], *t.slots[i])
                sent = self._send(t.pub, data)
                while not sent and t.lossless and not self._stop.is_set():
                    time.sleep(0.001)  # the reader's history is full: wait for it, never drop
                    sent = self._send(t.pub, data)
                if sent:
                    t.published += 1
                else:
                    t.dropped += 1
                tail += 1
                t.tail = tail
                busy = True
                if thin and not self._stop.is_set():
                    spent += time.monotonic() - t_send
                    if spent > PUBLISH_BURST_S:
                        time.sleep(spent * (1.0 - PUBLISH_DUTY) / PUBLISH_DUTY)
                        spent = 0.0
        return busy

    def _send(self, pub: Any, data: bytes) -> bool:
        try:
            pub.publish(data)
        except (RCLError, RuntimeError):
            # A keep-all history full of a reader that does not read (stopped): the step is lost for it.
            self.errors += 1
            return False
        return True

    def _run(self) -> None:
        last = 0.0
        while True:
            stopping = self._stop.is_set()
            now = time.monotonic()
            if now - last > MATCH_PERIOD_S and not stopping:
                last = now
                self._match()
            busy = self._publish()
            if stopping and not busy:
                return
            if not busy:
                time.sleep(PUBLISH_IDLE_S if any(t.matched for t in self.topics) else MATCH_PERIOD_S / 5)

    def stats(self) -> dict[str, dict[str, int | None]]:
        """Per topic with a reader: steps published, dropped, the step it was matched at."""
        return {
            t.topic: {'published': t.published, 'dropped': t.dropped, 'matched_at_step': t.matched_at}
            for t in self.topics
            if t.matched_at is not None
        }


@dataclass
class LoopStats:
    """What the loop counted (the run's JSON, ``loop`` key)."""

    steps: int = 0
    late_steps: int = 0
    lateness_max_us: float = 0.0
    overruns: int = 0
    ring_waits: int = 0
    rt_refused: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    #: CPU time of the loop thread, s (its share of the machine aside).
    cpu_s: float = 0.0


class ControlLoop:
    """The loop thread of a composed process.

    ``schedule``: ``(node name, step(k))`` in the loop's order; a step raises :class:`LoopFault` to end
    the run after the step (the others of that step still run). ``begin()``: what the nodes do before
    step 0 (announcements). ``nodes``: their ``k`` follows the loop (diagnostics). ``ring``: the step
    ring (:mod:`.ring`) or None; ``ring_ids``: ``(topic id, start, stop)`` of each topic in it.
    ``outboxes``: the topics offered to the publisher thread. ``rate``: 0 full speed, else the pace.
    """

    def __init__(
        self,
        n_steps: int,
        schedule: list[tuple[str, Callable[[int], None]]],
        nodes: list[LockstepNode],
        frame: Frame,
        ring: Any,
        ring_topics: tuple[str, ...],
        rate: float = 0.0,
        begin: Callable[[], None] | None = None,
    ) -> None:
        self.n_steps = n_steps
        self.nodes = nodes
        self.frame = frame
        self.ring = ring
        self.ring_ids = [(ring.topic_id(t), *frame.spans[t]) for t in ring_topics] if ring is not None else []
        self.rate = rate
        self.begin = begin
        self.schedule: list[tuple[str, Callable[[int], None]]] = []
        self.set_schedule(schedule)
        self.outboxes: list[RealtimeTopic] = []
        #: /clock's outbox, offered every :attr:`clock_every` steps from step 0.
        self.clock_box: RealtimeTopic | None = None
        self.clock_every = 1
        self.publisher: TopicPublisher | None = None
        #: The next step the loop starts (read by the other threads).
        self.k = 0
        self.fault: LoopFault | None = None
        #: The step ring overflowed (paced): the loop stopped there.
        self.overflowed = False
        self.error: BaseException | None = None
        self.stats = LoopStats()
        #: Log lines for the main thread: (node, level, text).
        self.logs: deque[tuple[str, str, str]] = deque()
        self._stop = False
        self.finished = threading.Event()
        self._thread = threading.Thread(target=self._run, name='control-loop', daemon=True)
        self.gc = GcControl()

    def set_schedule(self, schedule: list[tuple[str, Callable[[int], None]]]) -> None:
        """The loop's steps, in order (profiled by node with :data:`~rrsa_msgs_py.envvars.PROFILE_ENV`)."""
        if PROFILE is not None:
            schedule = [(n, _cpu_timed(n, fn)) for n, fn in schedule]
        self.schedule = schedule

    def add_outboxes(self, pubs: dict[str, Any], topics: tuple[str, ...], clock_every: int = 1) -> TopicPublisher:
        """Outboxes for ``topics`` (those with a publisher; /clock every ``clock_every`` steps) and the
        publisher thread that empties them."""
        boxes = [RealtimeTopic(t, self.frame, pubs[t]) for t in topics if t in pubs]
        self.clock_box = next((b for b in boxes if b.topic == C.TOPIC_CLOCK), None)
        self.outboxes = [b for b in boxes if b.topic != C.TOPIC_CLOCK]
        self.clock_every = max(1, clock_every)
        self.publisher = TopicPublisher(boxes, self)
        return self.publisher

    def log(self, node: str, level: str, text: str) -> None:
        """A node's log line from the loop (logged by the main thread)."""
        self.logs.append((node, level, text))

    def start(self) -> None:
        if self.publisher is not None:
            self.publisher.start()
        self._thread.start()

    def stop(self) -> None:
        """End the loop at the next step boundary (and wait for it)."""
        self._stop = True
        for box in self.outboxes:
            box.stop = True
        self.join()

    def join(self, timeout: float | None = None) -> None:
        if self._thread.is_alive():
            self._thread.join(timeout)

    def stopping(self) -> bool:
        return self._stop

    def _realtime(self) -> None:
        """Paced: the loop thread's real-time measures (``--rt``), the collector out of the loop."""
        if rt_requested():
            self.stats.rt_refused = apply_rt(others_elsewhere=True)
        self.gc.start()
        sys.setswitchinterval(LOOP_SWITCH_INTERVAL_S)

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as exc:  # noqa: BLE001 -- re-raised by the main thread (spin_loop): the loop thread must not die silently
            self.error = exc
        finally:
            self.gc.stop()
            if self.ring is not None:
                self.ring.close_writer()
            self.finished.set()

    def _loop(self) -> None:
        n = self.n_steps
        schedule = [fn for _, fn in self.schedule]
        nodes = self.nodes
        ring = self.ring
        write = ring.frame_writer(self.ring_ids) if ring is not None else None
        commit = ring.commit if ring is not None else None
        values = self.frame.values
        outboxes = self.outboxes
        clock_box = self.clock_box
        clock_every = self.clock_every
        stats = self.stats
        monotonic = time.monotonic
        sleep = time.sleep
        paced = self.rate > 0.0
        period = C.DT / self.rate if paced else 0.0
        if paced:
            self._realtime()
        if self.begin is not None:
            self.begin()
        t0 = monotonic()
        cpu0 = time.thread_time()
        if ring is not None:
            ring.mark_start(t0)
        late = 0
        worst = 0.0
        slack = self.gc.slack
        k = 0
        for k in range(n):
            if self._stop:
                break
            if paced:
                release = t0 + k * period
                left = release - monotonic()
                if left > 0.0:
                    sleep(left)
                elif left < -period:
                    stats.overruns += 1  # released more than a period ago: the loop is behind
            fault = None
            for fn in schedule:
                try:
                    fn(k)
                except LoopFault as exc:
                    fault = exc
            if write is not None:
                write(k, values)
            for box in outboxes:
                if box.matched:
                    box.offer(k)
            if clock_box is not None and clock_box.matched and not k % clock_every:
                clock_box.offer(k)
            done = monotonic()
            if commit is not None:
                commit(k, done)
            self.k = k + 1
            for node in nodes:
                node.k = k + 1
            if paced:
                over = done - (t0 + (k + 1) * period)
                if over > 0.0:
                    late += 1
                    if over > worst:
                        worst = over
                else:
                    slack(-over)
            if fault is not None:
                self.fault = fault
                break
            if ring is not None and ring.overflowed:
                # The recorder could not keep up: the run ends incomplete (the recorder says so and exits).
                self.overflowed = True
                break
        stats.steps = self.k
        stats.late_steps = late
        stats.lateness_max_us = worst * 1e6
        stats.wall_s = monotonic() - t0
        stats.cpu_s = time.thread_time() - cpu0
        if PROFILE is not None:
            PROFILE.loop_thread_ns = time.thread_time_ns()
        if ring is not None:
            stats.ring_waits = int(ring.waits)

    def as_dict(self) -> dict[str, Any]:
        """The loop's counters for the run's JSON."""
        s = self.stats
        out: dict[str, Any] = {
            'steps': s.steps,
            'rate': self.rate,
            'late_steps': s.late_steps,
            'late_fraction': s.late_steps / s.steps if s.steps else 0.0,
            'lateness_max_us': round(s.lateness_max_us, 1),
            'overruns': s.overruns,
            'ring_waits': s.ring_waits,
            'ring_overflowed': self.overflowed,
            'rt_refused': s.rt_refused,
            'wall_s': round(s.wall_s, 3),
            'cpu_us_per_step': round(s.cpu_s / s.steps * 1e6, 1) if s.steps else 0.0,
            'gc_collections': self.gc.collections,
        }
        if self.publisher is not None:
            out['topics'] = self.publisher.stats()
        return out


def spin_loop(
    nodes: list[Node], loop: ControlLoop, side: list[tuple[Any, Callable[[bytes], None]]], done: Callable[[], bool]
) -> None:
    """The main thread of a composed process while ``loop`` runs: the nodes' timers, services and other
    subscriptions (:class:`~.spin._SlowPath`), the raw subscriptions in ``side`` (the recorder's
    non-loop topics: /diagnostics, /parameter_events, /bench/damping, /clock) on a wait set, the
    loop's log lines; returns when ``done()`` (the run is over: the recorder closed its bag, or the
    loop and the publisher thread ended), raises the loop's fault as the node's :class:`NodeExit`.

    A stop signal (:mod:`.safepoint`) is raised between two callbacks; the loop is stopped first.
    """
    ctx = nodes[0].context
    fast_ids = {id(sub) for sub, _ in side}
    slow = _SlowPath(nodes, fast_ids)
    by_name = {n.get_name(): n for n in nodes}
    stop = safepoint.PENDING
    safepoint.DEFER[0] = True
    loop.start()
    try:
        with _handles([sub for sub, _ in side]) as entries:
            ws = _rclpy_impl.WaitSet(len(entries), 0, 0, 0, 0, 0, ctx.handle) if entries else None
            last_slow = 0.0
            while ctx.ok():
                if stop[0]:
                    loop.stop()
                    safepoint.check()
                wait_s = SERVE_PERIOD_S
                if ws is not None:
                    ws.clear_entities()
                    for h, _, _, _ in entries:
                        ws.add_subscription(h)
                    ws.wait(int(min(wait_s, 0.005) * 1e9))
                    ready = ws.get_ready_entities('subscription')
                    for h, typ, cb, _ in entries:
                        if h.pointer in ready:
                            for _ in range(100):
                                if stop[0]:
                                    break
                                got = h.take_message(typ, True)
                                if got is None:
                                    break
                                cb(got[0])
                else:
                    time.sleep(0.005)
                while loop.logs:
                    name, level, text = loop.logs.popleft()
                    node = by_name.get(name)
                    if node is not None:
                        getattr(node.get_logger(), level)(text)
                now = time.monotonic()
                if now - last_slow > SERVE_PERIOD_S:
                    # Off the loop: everything that is ready (timers, services: ``ros2 param set``), not one a period.
                    for _ in range(SERVE_POLLS):
                        if stop[0] or not slow.poll():
                            break
                    last_slow = time.monotonic()
                if loop.finished.is_set():
                    if loop.error is not None:
                        raise loop.error
                    if loop.fault is not None:
                        f = loop.fault
                        node = by_name.get(f.node)
                        if isinstance(node, LockstepNode):
                            node.stop_with(f.code, f.message)
                        raise NodeExit(f.code, f.node, f.message)
                if done():
                    return
    finally:
        safepoint.DEFER[0] = False
        if not loop.finished.is_set():
            loop.stop()


class _handles:
    """Enter the handles of ``subs`` (rclpy's handle contexts), yield ``(handle, type, callback, sub)``."""

    def __init__(self, subs: list[Any]) -> None:
        self.subs = subs
        self._entered: list[Any] = []

    def __enter__(self) -> list[tuple[Any, Any, Callable[[bytes], None], Any]]:
        out = []
        for sub in self.subs:
            sub.handle.__enter__()
            self._entered.append(sub.handle)
            out.append((sub.handle, sub.msg_type, sub.callback, sub))
        return out

    def __exit__(self, *exc: object) -> None:
        for h in reversed(self._entered):
            h.__exit__(None, None, None)
