"""How the lockstep nodes are spun: the wait-set loop (default), its slow path, the events executor.

:func:`spin_nodes` spins one process's nodes (one node, or the composed graph) until each has
left; :data:`~rrsa_msgs_py.envvars.EXECUTOR_ENV` chooses the loop (:func:`executor_kind`).
"""

from __future__ import annotations

import os
import sys
import threading
import time
from contextlib import ExitStack
from typing import Any

from rclpy.exceptions import InvalidHandle
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy_impl
from rclpy.node import Node

from .. import contract as C
from ..envvars import EXECUTOR_ENV, EXECUTORS, SWEEP_ENV
from ..exit_codes import ExitCode
from ..profiling import PROFILE
from . import safepoint
from .interfaces import schedule_rank
from .node import LockstepNode, NodeExit
from .realtime import GcControl, apply_rt, rt_requested

#: Longest the hot loop waits before it serves the rest of the node (services, timers), s.
SLOW_PERIOD_S = 0.01
#: A paced loop polls its slow path only with this much time before its next release, s ...
SLOW_SLACK_S = 150e-6
#: ... unless it has not polled it for this long (timers, services and /diagnostics still go on), s.
SLOW_DEFER_MAX_S = 0.1
#: GIL switch interval of a paced loop process with other Python threads (the parent watch), s
#: (CPython's default 5 ms: a thread that wants the GIL may hold the loop up that long).
RT_SWITCH_INTERVAL_S = 0.0005
#: The garbage collector of this process (:mod:`.realtime`).
GC = GcControl()
_RT_APPLIED: list[bool] = []
# EXECUTOR_ENV (envvars) chooses how the lockstep nodes are spun: ``waitset`` (default): the loop
# subscriptions on a wait set of their own, the rest through a ``SingleThreadedExecutor`` every
# SLOW_PERIOD_S; ``events``: everything through ``rclpy.experimental.EventsExecutor``. Both give the
# same bag; see tools/roundtrip.py for the speeds. SWEEP_ENV=0 turns off the wait-set loop's sweep.


class ExecutorError(ValueError):
    """An unknown :data:`EXECUTOR_ENV` value."""


def executor_kind(env: dict[str, str] | None = None) -> str:
    """The executor the environment asks for (:data:`EXECUTORS`; default ``waitset``)."""
    kind = (os.environ if env is None else env).get(EXECUTOR_ENV, '') or 'waitset'
    if kind not in EXECUTORS:
        msg = f'{EXECUTOR_ENV}={kind!r}: must be one of {", ".join(EXECUTORS)}'
        raise ExecutorError(msg)
    return kind


def spin_lockstep(node: Node) -> None:
    """Spin one node as :func:`spin_nodes` does."""
    spin_nodes([node])


def spin_nodes(nodes: list[Node], kind: str | None = None, idle_s: float | None = None) -> None:
    """Spin ``nodes`` (one process: one node, or the composed graph) until the context shuts
    down, every node has left (:class:`NodeExit` with code 0), or, with ``idle_s``, no loop
    message came for that long (a drain).

    A node that leaves with its run complete is taken out and destroyed while the others go
    on (its name leaves the ROS graph as a node process's would); the last one's
    :class:`NodeExit` is raised, as is any node's :class:`NodeExit` with a fault code.
    ``kind``: :data:`EXECUTORS` (default: :func:`executor_kind` of the environment).
    """
    kind = kind or executor_kind()
    live = list(nodes)
    while live:
        try:
            if kind == 'events' and idle_s is None:
                _spin_events(live)
            else:
                _spin_waitset(live, idle_s)
            return
        except NodeExit as exc:
            gone = [n for n in live if n.get_name() == exc.node]
            if exc.code != ExitCode.OK or len(live) == 1 or not gone:
                raise
            live.remove(gone[0])
            gone[0].destroy_node()
            DESTROYED.add(id(gone[0]))


#: ``id()`` of the nodes :func:`spin_nodes` destroyed (a composed process must not destroy them twice).
DESTROYED: set[int] = set()


def _wake(nodes: list[Node], now: float) -> float | None:
    """Call :meth:`LockstepNode.try_step` of the nodes whose :attr:`~LockstepNode.wake_at` has come;
    return the earliest wake-up still ahead (None if none)."""
    nxt: float | None = None
    for n in nodes:
        if not isinstance(n, LockstepNode) or n.wake_at is None:
            continue
        w: float | None = n.wake_at
        if w is not None and w <= now:
            n.wake_at = None
            n.try_step()
            w = n.wake_at
        if w is not None:
            nxt = w if nxt is None or w < nxt else nxt
    return nxt


def _spin_waitset(nodes: list[Node], idle_s: float | None = None) -> None:
    """The loop subscriptions of ``nodes`` on one wait set, everything else (parameter services,
    timers, /clock) through a regular executor every :data:`SLOW_PERIOD_S`.

    Why: rclpy's executor rebuilds its wait set and runs generator machinery for every
    callback, which costs ~0.8 ms per round trip between two processes here; a wait set over
    the loop subscriptions, drained with ``take_message``, halves that. The loop's timing
    never depends on this: steps advance on message arrival (and, paced, on
    :attr:`LockstepNode.wake_at`) only.
    """
    ctx = nodes[0].context
    fast = [(n.get_name(), *f) for n in nodes if isinstance(n, LockstepNode) for f in n._fast]
    # In the order the loop schedule produces the topics, the recorder's last: one sweep then takes
    # most of what the callbacks before it published (composed, a pass less per step).
    fast.sort(key=_schedule_rank)
    if ctx.handle is None or (not fast and idle_s is None):
        executor = SingleThreadedExecutor(context=ctx)
        for n in nodes:
            executor.add_node(n)
        executor.spin()
        return
    slow = _SlowPath(nodes, {id(sub) for _, sub, _ in fast})
    realtime = any(getattr(n, 'realtime', False) for n in nodes)
    if realtime:
        _realtime_start()
    poll = slow.poll
    if PROFILE is not None:
        poll = PROFILE.timed('(spin)', 'slow_path', poll)
    # A stop signal is noted while the loop runs and raised here between two messages (:mod:`.safepoint`).
    stop = safepoint.PENDING
    safepoint.DEFER[0] = True
    try:
        _waitset_loop(ctx, fast, poll, realtime, idle_s, nodes, stop)
    finally:
        safepoint.DEFER[0] = False
    safepoint.check()  # noted in the loop's last round


def _waitset_loop(
    ctx: Any,
    fast: list[tuple[str, Any, Any]],
    poll: Any,
    realtime: bool,
    idle_s: float | None,
    nodes: list[Node],
    stop: list[bool],
) -> None:
    """The loop of :func:`_spin_waitset`; ``stop``: :data:`.safepoint.PENDING`, checked before each message."""
    with ExitStack() as stack:
        stack.enter_context(ctx.handle)
        entries = []
        for name, sub, cb in fast:
            stack.enter_context(sub.handle)
            take = getattr(sub, 'rrsa_take', None) or sub.handle.take_message  # fast_subscription(take=)
            if PROFILE is not None:
                take = PROFILE.timed(name, 'take', take)
                cb = PROFILE.timed(name, 'record' if name == C.NODE_RECORDER else 'callback', cb)
            entries.append((sub.handle, take, sub.msg_type, cb))
        ws = _rclpy_impl.WaitSet(len(entries), 0, 0, 0, 0, 0, ctx.handle)
        last_slow = 0.0
        monotonic = time.monotonic
        last_msg = monotonic()
        wait_ns = int(SLOW_PERIOD_S * 1e9)
        paced = any(isinstance(n, LockstepNode) for n in nodes)
        sweep = os.environ.get(SWEEP_ENV, '1') != '0'

        while ctx.ok():
            if stop[0]:
                safepoint.check()
            ws.clear_entities()
            for h, _, _, _ in entries:
                ws.add_subscription(h)
            ws.wait(wait_ns)
            ready = ws.get_ready_entities('subscription')
            if ready:
                for h, take, typ, cb in entries:
                    if h.pointer in ready:
                        while not stop[0]:
                            got = take(typ, True)
                            if got is None:
                                break
                            cb(got[0])
                if sweep:
                    # Messages that came while we ran callbacks (in one process: what the callbacks
                    # published) are taken now; a wait costs more than a take that finds nothing.
                    # Bounded by the slow period: composed, the loop never runs dry, and timers,
                    # services (ros2 param set) and wake-ups must still be served.
                    more = True
                    while more and not stop[0] and monotonic() - last_slow <= SLOW_PERIOD_S:
                        more = False
                        for _, take, typ, cb in entries:
                            while not stop[0]:
                                got = take(typ, True)
                                if got is None:
                                    break
                                more = True
                                cb(got[0])
            now = monotonic()
            wait_ns = int(SLOW_PERIOD_S * 1e9)
            nxt = None
            if paced:
                nxt = _wake(nodes, now)
                if nxt is not None:
                    wait_ns = max(0, min(wait_ns, int((nxt - now) * 1e9)))
            if ready:
                last_msg = now
            elif idle_s is not None and now - last_msg > idle_s:
                return
            # By time only: a paced loop's waits end without a message at every release. Real-time:
            # only with time to spare before the next release (one poll is one kind of work, sliced).
            if now - last_slow > SLOW_PERIOD_S and (
                not realtime or nxt is None or nxt - now > SLOW_SLACK_S or now - last_slow > SLOW_DEFER_MAX_S
            ):
                poll()
                last_slow = now = monotonic()
            if realtime:
                GC.slack((nxt - now) if nxt is not None else (0.0 if ready else SLOW_PERIOD_S))


def _schedule_rank(entry: tuple[str, Any, Any]) -> tuple[int, int]:
    """Sort key of a fast entry (node name, subscription, callback): :func:`.interfaces.schedule_rank`."""
    name, sub, _ = entry
    return schedule_rank(name, sub.topic_name)


def _realtime_start() -> None:
    """Once per process, when a paced loop starts: the collector out of the steps, a short GIL switch
    interval, and with ``--rt`` SCHED_FIFO, one core and locked memory."""
    GC.start()
    if _RT_APPLIED:
        return
    _RT_APPLIED.append(True)
    if threading.active_count() > 1:
        sys.setswitchinterval(RT_SWITCH_INTERVAL_S)
    if rt_requested():
        apply_rt()


#: The slow path takes the TimeSources' /clock every this many polls (every 100 ms).
CLOCK_POLLS = 10
#: At most this many messages of one (non-loop) subscription a poll.
SLOW_TAKES = 100


class _SlowPath:
    """The nodes' timers, services and other (non-loop) subscriptions (/clock of the TimeSources) on a
    wait set of their own, polled without blocking every :data:`SLOW_PERIOD_S` by :func:`_spin_waitset`.

    Why not an rclpy executor: ``wait_for_ready_callbacks`` rebuilds its wait set from every entity of
    every node in Python on each call; with the six nodes of a composed process that took 1-2.5 ms per
    call here, a stall of the loop every 10 ms (ten steps late at real time). This does the same work
    (the executor's own calls: ``call_timer``, ``take_message``, ``service_take_request``,
    ``send_response``) with one wait and no tasks; ~50 us per poll for six nodes.
    """

    def __init__(self, nodes: list[Node], fast_ids: set[int]) -> None:
        self.nodes = nodes
        self.fast_ids = fast_ids
        self.ctx = nodes[0].context
        self._key: tuple[int, ...] = ()
        self._entities: tuple[list[Any], list[Any], list[Any]] = ([], [], [])
        self._polls = 0

    def _current(self) -> tuple[list[Any], list[Any], list[Any]]:
        """(subscriptions, timers, services) of the nodes now; the lists are rebuilt only when the
        nodes' entities changed (a start timer destroyed)."""
        subs = [e for n in self.nodes for e in n.subscriptions if id(e) not in self.fast_ids]
        timers = [e for n in self.nodes for e in n.timers]
        services = [e for n in self.nodes for e in n.services]
        key = (*map(id, subs), 0, *map(id, timers), 0, *map(id, services))
        if key != self._key:
            self._key, self._entities = key, (subs, timers, services)
        return self._entities

    def poll(self) -> bool:
        """Run what is ready now, one kind a poll: a timer (one), else the (non-loop) subscriptions,
        else the service requests; whether there was any.

        The non-loop subscriptions (the TimeSources' /clock: one sample a step, kept one deep,
        ~30 us a node to take and apply; the other nodes' /diagnostics) only every
        :data:`CLOCK_POLLS`-th poll: node clocks are for log stamps only (every loop message
        carries its own step), and the others' diagnostics matter on a stall only.
        """
        self._polls += 1
        subs, timers, services = self._current()
        if self._polls % CLOCK_POLLS:
            subs = []
        with ExitStack() as stack:
            live: tuple[list[Any], list[Any], list[Any]] = ([], [], [])
            groups: tuple[list[Any], list[Any], list[Any]] = (subs, timers, services)
            for group, entities in zip(live, groups, strict=True):
                for e in entities:
                    try:
                        stack.enter_context(e.handle)
                    except InvalidHandle:  # destroyed meanwhile (a start timer)
                        continue
                    group.append(e)
            subs, timers, services = live
            ws = _rclpy_impl.WaitSet(len(subs), 0, len(timers), 0, len(services), 0, self.ctx.handle)
            for e in subs:
                ws.add_subscription(e.handle)
            for e in timers:
                ws.add_timer(e.handle)
            for e in services:
                ws.add_service(e.handle)
            ws.wait(0)
            ready_t = ws.get_ready_entities('timer')
            ready_s = ws.get_ready_entities('subscription')
            ready_v = ws.get_ready_entities('service')
            due_t = [e for e in timers if e.handle.pointer in ready_t and e.handle.is_timer_ready()]
            due_s = [e for e in subs if e.handle.pointer in ready_s]
            due_v = [e for e in services if e.handle.pointer in ready_v]
        # One kind of work a poll, and one timer at most (each node's supervision, the recorder's
        # checkpoint): a paced loop's step must not wait behind all of them at once.
        if due_t:
            tmr = due_t[self._polls % len(due_t)]
            try:
                with tmr.handle:
                    tmr.handle.call_timer()
            except InvalidHandle:
                return True
            tmr.callback()
            return True
        for sub in due_s:
            # /clock: its newest sample (kept one deep). The others (the other nodes' /diagnostics:
            # several a second, in bursts when this node joins or one stalls): every message waiting.
            for _ in range(1 if sub.topic_name == C.TOPIC_CLOCK else SLOW_TAKES):
                try:
                    with sub.handle:
                        got = sub.handle.take_message(sub.msg_type, sub.raw)
                except InvalidHandle:
                    break
                if got is None:
                    break
                sub.callback(got[0])
        if due_s:
            return True
        for srv in due_v:
            try:
                with srv.handle:
                    request, header = srv.handle.service_take_request(srv.srv_type.Request)
            except InvalidHandle:
                continue
            if header is not None:
                srv.send_response(srv.callback(request, srv.srv_type.Response()), header)
        return bool(due_v)


def _spin_events(nodes: list[Node]) -> None:
    """Every callback of ``nodes`` through ``rclpy.experimental.EventsExecutor`` (C++ event queue),
    and the nodes' :attr:`~LockstepNode.wake_at` wake-ups between events."""
    ctx = nodes[0].context
    executor = EventsExecutor(context=ctx)
    for n in nodes:
        executor.add_node(n)
    monotonic = time.monotonic
    timeout = SLOW_PERIOD_S
    try:
        while ctx.ok():
            executor.spin_once(timeout_sec=timeout)
            now = monotonic()
            nxt = _wake(nodes, now)
            timeout = SLOW_PERIOD_S if nxt is None else max(0.0, min(SLOW_PERIOD_S, nxt - now))
    finally:
        for n in nodes:
            executor.remove_node(n)
