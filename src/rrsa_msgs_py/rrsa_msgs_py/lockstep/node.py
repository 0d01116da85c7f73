"""The node base of every graph node: raw lockstep I/O, the start gate, diagnostics, the watchdog.

A :class:`LockstepNode` (a :class:`~rrsa_msgs_py.lockstep.parameters.SectionNode`: parameters
from the core dataclasses) is a thin rclpy adapter:

- it publishes and subscribes the per-step loop topics as raw CDR bytes with the contract's
  fixed-layout codecs (no Python message objects on the hot path);
- it holds incoming samples by step and calls :meth:`try_step` whenever one arrives, so each
  node advances exactly when the inputs of its next step are there (no timers, no skipped or
  repeated step);
- it waits, before its first step, until every loop topic it publishes has its subscribers
  (otherwise a volatile reliable topic would lose step 0);
- it refuses bad input and never lets it through: a message that is not the contract's
  layout (other joint or frame names), carries a non-finite value, or whose stamp breaks the
  lockstep (a step already consumed, a second message for the same step, a step far ahead) is
  dropped, counted by reason and reported in the node's diagnostics; publishers of its input
  topics that are not the contract's publishers are reported too;
- it publishes /diagnostics at a low rate (OK, WARN, ERROR with the cause);
- a watchdog stops the node (:attr:`ExitCode.WATCHDOG`, naming the input and the step) when a
  lockstep input has not arrived within ``watchdog_timeout`` s of wall-clock time, and names the
  node that stopped: the missing input's publisher, or, if that one waits too (its diagnostics
  say on what, :data:`STALL_REPORT_FRACTION`), the publisher of what it misses, and so on;
- a node whose run is complete (every step made, its outputs acknowledged by their
  subscribers) leaves by itself, exit 0, :data:`DONE_LINGER_S` s after its last step.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.duration import Duration
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy_impl
from rclpy.parameter import Parameter
from rclpy.qos import ReliabilityPolicy

from .. import contract as C
from ..backpressure import Backpressure, PublishStalled
from ..exit_codes import ExitCode
from ..params import ParameterError
from ..profiling import PROFILE
from . import safepoint
from .interfaces import PROCESS
from .parameters import SectionNode

RCLError = _rclpy_impl.RCLError
#: Settle time after the subscriber counts are met, s (endpoint matching completes after discovery).
START_SETTLE_S = 0.3
#: A node still missing subscribers for its gated outputs says so every this many seconds.
START_WAIT_REPORT_S = 5.0
#: A message more than this many steps ahead of the node's step breaks the lockstep.
AHEAD_WINDOW = 4096
DIAG_PERIOD_S = 1.0
#: What rclpy reports as the node name of an endpoint whose node is not discovered yet.
UNKNOWN_NODE_NAME = '_NODE_NAME_UNKNOWN_'
#: A loop publish waits at most this many watchdog timeouts for a lagging subscriber.
BACKPRESSURE_WATCHDOGS = 5.0
#: A node whose inputs are missing this fraction of its watchdog timeout says at once, and in each
#: diagnostics round after, what it waits on (value 'waiting for'): the watchdogs of the nodes that
#: wait on it follow that to the node that stopped (:func:`rrsa_msgs_py.contract.stopped_node`).
STALL_REPORT_FRACTION = 0.5
#: The key of that report in the node's diagnostics values.
WAITING_KEY = 'waiting for'
#: A peer whose diagnostics came this recently (s) is alive: a watchdog whose chain ends on it as
#: "waits on no input" waits for its stall report instead (a peer reports every DIAG_PERIOD_S; one
#: that stopped went silent a watchdog timeout ago).
PEER_ALIVE_S = 1.5
#: How long a watchdog waits past its timeout for such a report, s (then it names what it knows).
PEER_REPORT_GRACE_S = 1.5
#: A node whose run is complete leaves this many seconds (wall clock) after its last step: time for
#: a late diagnostics round and for ``rrsa param`` to read its final state.
DONE_LINGER_S = 1.0
#: ... after waiting at most this long for its subscribers (the recorder may lag by hundreds of
#: steps under load) to acknowledge its last samples, s.
DONE_FLUSH_S = 10.0
#: :meth:`LockstepNode.flush_outputs` waits in slices of this, s (a stop signal is acted on between two).
FLUSH_SLICE_S = 0.05


class NodeExit(SystemExit):
    """A node leaves with exit ``code``: its run is complete (:attr:`ExitCode.OK`) or it stopped on
    a fault (``message``). A ``SystemExit``: a node alone in its process ends the process with
    ``code``; in a composed process (:func:`run_nodes`) the spin loop knows the node by ``node``."""

    def __init__(self, code: int, node: str, message: str = '') -> None:
        super().__init__(int(code))
        self.node = node
        self.message = message


class LockstepNode(SectionNode):
    """Base of the graph nodes. Subclasses set up I/O, then call :meth:`start_when_ready`."""

    #: Set by a node of a paced run (the step driver, the recorder): its process's loop keeps the
    #: garbage collector out of the steps (:mod:`.realtime`) and, with ``--rt``, asks for SCHED_FIFO.
    realtime: bool = False

    def __init__(self, name: str) -> None:
        super().__init__(name, parameter_overrides=[Parameter('use_sim_time', value=True)])
        ro = ParameterDescriptor(read_only=True)
        self.mode: str = self.declare_parameter(
            'mode', 'hil', ParameterDescriptor(description='hil or vehicle', read_only=True)
        ).value
        if self.mode not in C.MODES:
            msg = f'parameter mode must be hil or vehicle, got {self.mode!r}'
            raise ParameterError(msg)
        ro.description = f'run length [s]; the run has round(duration * {C.STEP_HZ}) + 1 steps'
        self.duration: float = float(self.declare_parameter('duration', 30.0, ro).value)
        self.n_steps = int(round(self.duration * C.STEP_HZ)) + 1
        self._pubs: dict[str, Any] = {}
        #: The slots the node's step reads and writes (:mod:`.interfaces`); the process's one frame.
        self.frame = PROCESS.frame
        #: Composed: the loop (:mod:`.loop`) calls the node's step; the node itself subscribes no loop input.
        self.in_loop = PROCESS.in_loop
        #: topic -> (subscribers from other nodes needed, node names that must be among them)
        self._gate: dict[str, tuple[int, tuple[str, ...]]] = {}
        self.inbox: dict[str, dict[int, tuple[Any, ...]]] = {}
        self.k = 0
        self.started = False
        self._start_timer: Any = None
        self._ready_since: float | None = None
        self._waiting_since: float | None = None
        self._wait_reports = 0
        self._fast: list[tuple[Any, Callable[[bytes], None]]] = []
        self._offsets: dict[str, int] = {}
        self.rejected: dict[str, dict[str, int]] = {}
        self.foreign: dict[str, list[str]] = {}
        self.fault: str | None = None
        wd = ParameterDescriptor(description='stop when a lockstep input is missing this long [s]', read_only=True)
        self.watchdog_timeout = float(self.declare_parameter('watchdog_timeout', 2.0, wd).value)
        #: How the loop publishers wait for a lagging subscriber (its count is in the diagnostics).
        # serve: a stop signal noted meanwhile (:mod:`.safepoint`) ends the wait, as it would end the loop.
        self.backpressure = Backpressure(
            BACKPRESSURE_WATCHDOGS * self.watchdog_timeout, context=self.context, serve=safepoint.check
        )
        self._last_progress = 0.0
        self._progress_k = -1
        self._k_at_start = 1 << 62
        self._done_at: float | None = None
        #: Wall-clock time (``time.monotonic()``) at which the spin loop calls :meth:`try_step` even
        #: without a message (None: no such wake-up). How a paced node waits for its next release.
        self.wake_at: float | None = None
        spec = C.topic(C.TOPIC_DIAGNOSTICS)
        self._pub_diag = self.create_publisher(spec.msg_class, C.TOPIC_DIAGNOSTICS, C.qos_profile(spec.qos_spec))
        self.create_timer(0.25, self._supervise, clock=rclpy.clock.Clock())
        self._last_diag = 0.0
        #: Whether the node reports what it waits on (stalled :data:`STALL_REPORT_FRACTION` of its timeout).
        self._stalled = False
        #: Other nodes' reports (their diagnostics): node -> topics it waits on, the stalled ones only.
        self.peers_waiting: dict[str, tuple[str, ...]] = {}
        #: Node -> when its last state report arrived (``time.monotonic()``); its keys are the nodes whose
        #: reports came (the run's nodes, as far as this node has heard).
        self.peers_heard: dict[str, float] = {}
        self._peer_watch: Any = None

    # ------------------------------------------------------------------------------------ I/O
    def loop_publisher(self, topic: str, subscribers: int, required: tuple[str, ...] = ()) -> Callable[[int], None]:
        """A raw publisher of ``topic``; ``send(k)`` publishes step ``k`` from the topic's slots in
        :attr:`frame` (what the node's step wrote there). Step 0 waits for ``subscribers``
        subscriptions from other nodes, the nodes named in ``required`` among them.

        In the composed loop (:data:`.interfaces.PROCESS` ``in_loop``) the loop calls the steps and its
        publisher thread sends what outside readers subscribe (:mod:`.loop`): ``send`` is never called."""
        spec = C.topic(topic)
        pub = self.create_publisher(spec.msg_class, topic, C.qos_profile(spec.qos_spec))
        self._pubs[topic] = pub
        self._gate[topic] = (subscribers, required)
        PROCESS.publishers[topic] = pub
        enc = C.CODECS[topic].encode_values
        publish = pub.publish
        if PROFILE is not None:
            enc = PROFILE.timed(self.get_name(), 'encode', enc)
            publish = PROFILE.timed(self.get_name(), 'publish', publish)
        a, b = self.frame.spans[topic]
        values = self.frame.values

        def send(k: int, /) -> None:
            data = enc(k, *values[a:b])
            try:
                publish(data)
            except RCLError:
                self._publish_blocking(pub, topic, data)

        return send

    def _publish_blocking(self, pub: Any, topic: str, data: bytes) -> None:
        """Backpressure: a keep-all history is full because a subscriber (usually the recorder)
        lags; wait for it rather than drop a sample, up to a watchdog bound."""
        try:
            self.backpressure.wait(pub.publish, data, topic)
        except PublishStalled as exc:
            self.stop_with(ExitCode.WATCHDOG, f'WATCHDOG: {exc}')

    def loop_subscription(self, topic: str, offset: int = 0) -> None:
        """Subscribe ``topic`` raw; decoded samples land in ``inbox[topic][step]``.

        ``offset``: the step of this input the node needs next is ``self.k + offset`` (-1 for
        an input of the previous step); anything older is stale.
        """
        box: dict[int, tuple[Any, ...]] = {}
        self.inbox[topic] = box
        if self.in_loop:
            return  # the loop passes the values through the slots
        self._offsets[topic] = offset
        self.rejected[topic] = {}
        self._watch_peers()
        dec = C.CODECS[topic].decode
        if PROFILE is not None:
            dec = PROFILE.timed(self.get_name(), 'decode', dec)
        step = self.try_step
        isfinite = math.isfinite
        reject = self.rejected[topic]

        def refuse(reason: str) -> None:
            reject[reason] = reject.get(reason, 0) + 1

        def on_msg(buf: bytes) -> None:
            try:
                k, *vals = dec(buf)
            except ValueError:  # StampError is a ValueError too
                refuse('layout or stamp')
                return
            if not all(isfinite(v) for v in vals):
                refuse('non-finite value')
                return
            low = self.k + offset
            if k < low:
                refuse('stale step')
                return
            if k in box:
                refuse('duplicate step')
                return
            if k > low + AHEAD_WINDOW:
                refuse('step too far ahead')
                return
            box[k] = tuple(vals)
            step()

        self.fast_subscription(topic, on_msg)

    def _watch_peers(self) -> None:
        """Subscribe the other nodes' diagnostics (once): a node with loop inputs has a watchdog,
        whose message names the node that stopped by their 'waiting for' reports."""
        if self._peer_watch is not None:
            return
        spec = C.topic(C.TOPIC_DIAGNOSTICS)
        self._peer_watch = self.create_subscription(
            spec.msg_class, C.TOPIC_DIAGNOSTICS, self._on_peer_diagnostics, C.qos_profile(spec.qos_spec)
        )

    def _on_peer_diagnostics(self, msg: Any) -> None:
        me = self.get_name()
        for st in msg.status:
            # A node's state report (name == hardware_id == node), not a parameter-change status.
            if st.name != st.hardware_id or st.name == me:
                continue
            self.peers_heard[st.name] = time.monotonic()
            waiting = next((kv.value for kv in st.values if kv.key == WAITING_KEY), '')
            if waiting:
                self.peers_waiting[st.name] = C.missing_topics(waiting)
            else:
                self.peers_waiting.pop(st.name, None)

    def fast_subscription(
        self, topic: str, on_msg: Callable[[bytes], None], take: Callable[[Any], Callable[..., Any]] | None = None
    ) -> Any:
        """A raw subscription served by :func:`spin_lockstep`'s own wait set (the hot path).

        ``take``: given the subscription, what the wait set takes its messages with instead of
        ``sub.handle.take_message(type, raw)`` (same signature and result; the recorder's drops
        foreign writers' messages, :mod:`rrsa_hil.nodes.sources`)."""
        spec = C.topic(topic)
        sub = self.create_subscription(spec.msg_class, topic, on_msg, C.qos_profile(spec.qos_spec), raw=True)
        if take is not None:
            sub.rrsa_take = take(sub)  # type: ignore[attr-defined]  # read by spin_lockstep
        self._fast.append((sub, on_msg))
        return sub

    def start_when_ready(self) -> None:
        """Call :meth:`on_start` once every gated publisher has its subscribers (in the composed loop:
        the loop starts every node at once, :meth:`begin`)."""
        if self.in_loop:
            return
        self._start_timer = self.create_timer(0.02, self._check_start, clock=rclpy.clock.Clock())

    def _check_start(self) -> None:
        now = time.monotonic()
        missing: dict[str, tuple[int, int, list[str]]] = {}
        me = (self.get_name(), self.get_namespace())
        for topic, (n, required) in self._gate.items():
            # Reliable subscriptions of other nodes only: with use_sim_time every node has a
            # best-effort /clock subscription (its TimeSource), the recorder's included, and a
            # best-effort reader may miss step 0 anyway.
            names = [
                i.node_name
                for i in self.get_subscriptions_info_by_topic(topic)
                if (i.node_name, i.node_namespace) != me and i.qos_profile.reliability == ReliabilityPolicy.RELIABLE
            ]
            absent = [r for r in required if r not in names]
            if len(names) < n or absent or self._pubs[topic].get_subscription_count() < n:
                missing[topic] = (len(names), n, absent)
        if missing:
            self._ready_since = None
            # A start that never comes stalls the whole run: say which subscriber is not there.
            if self._waiting_since is None:
                self._waiting_since = now
            elif now - self._waiting_since > START_WAIT_REPORT_S * (self._wait_reports + 1):
                self._wait_reports += 1
                self.get_logger().warning(
                    f'waiting to start for {now - self._waiting_since:.0f} s: '
                    + ', '.join(
                        f'{t} has {c} of {n} subscriber(s)' + (f' (not yet: {", ".join(a)})' if a else '')
                        for t, (c, n, a) in missing.items()
                    )
                )
            return
        if self._ready_since is None:
            self._ready_since = now
            return
        if now - self._ready_since < START_SETTLE_S:
            return
        self.destroy_timer(self._start_timer)
        self.begin()
        self.on_start()
        self._k_at_start = self.k
        self.try_step()

    def begin(self) -> None:
        """The node's run starts (its gate is met, or the composed loop starts)."""
        self.started = True
        self._k_at_start = self.k
        self.get_logger().info(f'{self.mode} run of {self.n_steps} steps: starting')

    # ------------------------------------------------------------------------ supervision
    @property
    def finished(self) -> bool:
        return self.k >= self.n_steps

    def waiting_for(self) -> list[str]:
        """Inputs missing for the node's next step, as 'topic step k'."""
        return [
            f'{t} step {self.k + off}'
            for t, off in self._offsets.items()
            if self.k + off >= 0 and (self.k + off) not in self.inbox[t]
        ]

    def diag_level(self) -> tuple[int, str]:
        """(level, message) of the node's own state; subclasses add WARN conditions."""
        return 0, 'running' if self.started and not self.finished else ('done' if self.finished else 'waiting to start')

    def diag_values(self) -> dict[str, Any]:
        return {}

    def publish_diagnostics(self, level: int | None = None, message: str | None = None) -> None:
        lvl, msg = self.diag_level()
        if level is not None:
            lvl, msg = level, message or msg
        bad = sum(sum(r.values()) for r in self.rejected.values())
        if bad and lvl == 0:
            lvl, msg = 1, f'{msg}; {bad} input messages refused'
        if self.foreign and lvl == 0:
            lvl, msg = 1, f'{msg}; foreign publishers on inputs'
        values: dict[str, Any] = {
            'step': self.k,
            'steps': self.n_steps,
            'backpressure_waits': self.backpressure.waits,
            **self.diag_values(),
        }
        waiting = ', '.join(self.waiting_for()) if self._stalled else ''
        if waiting:
            values[WAITING_KEY] = waiting
        for t, reasons in self.rejected.items():
            for reason, n in reasons.items():
                values[f'refused {t} ({reason})'] = n
        for t, names in self.foreign.items():
            values[f'foreign publishers on {t}'] = ', '.join(names)
        st = C.diagnostic_status(f'{self.get_name()}', msg, lvl, self.get_name(), {k: str(v) for k, v in values.items()})
        self._pub_diag.publish(C.diagnostic_array(max(self.k, 0) if self.k < self.n_steps else self.n_steps - 1, [st]))

    def _supervise(self) -> None:
        now = time.monotonic()
        if self.k != self._progress_k:
            self._progress_k, self._last_progress = self.k, now
        stalled = self.started and not self.finished and now - self._last_progress > STALL_REPORT_FRACTION * self.watchdog_timeout
        if stalled != self._stalled:
            # At once, not at the next round: the watchdogs downstream fire a timeout after the stall.
            self._stalled = stalled
            self._last_diag = now
            self.publish_diagnostics()
        if now - self._last_diag > DIAG_PERIOD_S:
            self._last_diag = now
            self.publish_diagnostics()
        elif self._offsets:
            # One graph query a round, not in the diagnostics round: each costs ~100 us of a paced step.
            self._check_foreign(len(self._offsets) > 1)
        # Armed once the node has made two steps on its inputs, i.e. once the whole loop has gone
        # round (its first step may need only inputs published at start: a peer that starts late,
        # e.g. the compensator under CPU load, must not fire it).
        # Composed, the loop steps every node at once: no input of its own can be missing.
        if (
            self.started
            and not self.in_loop
            and self.k > self._k_at_start + 1
            and not self.finished
            and now - self._last_progress > self.watchdog_timeout
        ):
            stall = self.stopped_node()
            # The peers' stall reports are sampled on their own 0.25 s ticks (and come 0.5 timeout into
            # their stall): the chain may end on a live peer whose report is on its way. Give it time.
            alive = stall.stopped is not None and now - self.peers_heard.get(stall.stopped, -math.inf) < PEER_ALIVE_S
            if not (alive and now - self._last_progress < self.watchdog_timeout + PEER_REPORT_GRACE_S):
                missing = ', '.join(self.waiting_for()) or 'inputs'
                message = f'WATCHDOG: no {missing} for {now - self._last_progress:.1f} s (stalled at step {self.k})'
                culprit = stall.describe()
                self.stop_with(ExitCode.WATCHDOG, f'{message}; {culprit}' if culprit else message)
        if self.started and self.finished and not self.in_loop:  # composed: the loop's end ends the run
            if self._done_at is None:
                self._done_at = now
            elif now - self._done_at >= DONE_LINGER_S:
                self.leave_done()

    def stopped_node(self) -> C.Stall:
        """The node that stopped the loop, as far as this node sees: its missing inputs followed
        through their publishers and the other nodes' 'waiting for' reports."""
        waiting = {**self.peers_waiting, self.get_name(): C.missing_topics(', '.join(self.waiting_for()))}
        return C.stopped_node(self.get_name(), waiting, self.mode, {*self.peers_heard, self.get_name()})

    def leave_done(self) -> None:
        """The run is complete for this node: report it, wait until the subscribers hold every
        output (at most :data:`DONE_FLUSH_S`), and leave with :attr:`ExitCode.OK`.

        Why: a node that outlived its run (its launcher killed) would otherwise idle until someone
        kills it, and the next run on its domain would take its diagnostics and parameters.
        """
        self.get_logger().info(f'run complete ({self.n_steps} steps): leaving')
        self.publish_diagnostics()
        self.flush_outputs(DONE_FLUSH_S)
        raise NodeExit(ExitCode.OK, self.get_name(), 'run complete')

    def _check_foreign(self, one: bool = False) -> None:
        """Note publishers of the inputs that are not the contract's (``one``: the next input only)."""
        topics = list(self._offsets)
        if one:
            self._foreign_turn = (getattr(self, '_foreign_turn', -1) + 1) % len(topics)
            topics = [topics[self._foreign_turn]]
        for topic in topics:
            expected = set(C.topic(topic).publishers)
            # A publisher whose participant's node names are not discovered yet reads as
            # _NODE_NAME_UNKNOWN_: not foreign, just early (it was reported once as a false WARN).
            found = {i.node_name for i in self.get_publishers_info_by_topic(topic)} - {UNKNOWN_NODE_NAME}
            names = sorted(found - expected)
            if names:
                self.foreign[topic] = names

    def stop_with(self, code: ExitCode, message: str) -> None:
        """Report ``message`` (log, ERROR diagnostics) and leave the process with ``code``."""
        self.fault = message
        self.get_logger().error(message)
        self.publish_diagnostics(2, message)
        # The ERROR status (and the last outputs) are the bag's record of the fault.
        self.flush_outputs()
        raise NodeExit(code, self.get_name(), message)

    def flush_outputs(self, timeout: float = 1.0) -> None:
        """Wait (``timeout`` s at most in all) until the subscribers, the recorder among them, have
        acknowledged every sample of the loop publishers and /diagnostics, so that leaving the
        process loses none of them (a lagging recorder may be hundreds of steps behind)."""
        deadline = time.monotonic() + timeout
        for pub in [*self._pubs.values(), self._pub_diag]:
            while True:
                # In slices: a stop signal noted meanwhile (:mod:`.safepoint`) cuts the wait short.
                safepoint.check()
                left = deadline - time.monotonic()
                if left <= 0:
                    return
                try:
                    if pub.wait_for_all_acked(Duration(seconds=min(left, FLUSH_SLICE_S))):
                        break
                except RCLError:  # the context is gone already
                    return

    def on_start(self) -> None:
        """Publish what step 0 needs from this node (outputs that depend on state only)."""

    def try_step(self) -> None:
        """Advance while the inputs of the next step are present (subclasses)."""
