"""The node layer shared by every graph node: parameters from the core dataclasses, raw lockstep I/O.

A :class:`LockstepNode` is a thin rclpy adapter:

- it declares every field of the core parameter dataclasses as a ROS parameter with a
  descriptor (description with units, range, read-only for structural ones), and accepts a
  change only if the dataclass rebuilds with it (the reason is returned otherwise and the old
  value stays); an accepted change is *pending* until the node starts its next step, so it
  acts from a well-defined step that the node reports;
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
  lockstep input has not arrived within ``watchdog_timeout`` s of wall-clock time;
- a node whose run is complete (every step made, its outputs acknowledged by their
  subscribers) leaves by itself, exit 0, :data:`DONE_LINGER_S` s after its last step.

:func:`run_node` is the ``main()`` of every node of the graph, the recorder and the bag player.
It ties the node's lifetime to the process that started it (:class:`ParentWatch`): when the
launcher is gone (SIGKILL, OOM kill, closed terminal) the node stops as on SIGTERM, so a run
never leaves a node behind to join the next run on its domain.
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import Any, TypeVar

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy_impl
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from . import contract as C
from .backpressure import Backpressure, PublishStalled
from .exit_codes import ExitCode
from .params import ParameterError, ParamSet, ParamSpec

RCLError = _rclpy_impl.RCLError
#: A section's parameter dataclass.
P = TypeVar('P', bound=ParamSet)
#: A node that :func:`run_node` runs.
N = TypeVar('N', bound=Node)
_TYPES = {
    'float': ParameterType.PARAMETER_DOUBLE,
    'int': ParameterType.PARAMETER_INTEGER,
    'bool': ParameterType.PARAMETER_BOOL,
    'str': ParameterType.PARAMETER_STRING,
}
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
#: A node whose run is complete leaves this many seconds (wall clock) after its last step: time for
#: a late diagnostics round and for ``rrsa param`` to read its final state.
DONE_LINGER_S = 1.0
#: ... after waiting at most this long for its subscribers (the recorder may lag by hundreds of
#: steps under load) to acknowledge its last samples, s.
DONE_FLUSH_S = 10.0
#: Environment variable naming the launcher's pid: the process whose end ends the node (set by the
#: run script; covers ``ros2 run`` and a shell script between the launcher and the node).
PARENT_PID_ENV = 'RRSA_LAUNCHER_PID'
#: Wall-clock period of the parent watch, s (a few syscalls a period).
PARENT_WATCH_S = 0.5


def descriptor(name: str, typ: str, spec: ParamSpec) -> ParameterDescriptor:
    """ROS descriptor of one dataclass field."""
    units = f' [{spec.units}]' if spec.units else ''
    choices = f' (one of: {", ".join(spec.choices)})' if spec.choices else ''
    d = ParameterDescriptor(
        name=name, type=_TYPES[typ], description=f'{spec.description}{units}{choices}', read_only=spec.read_only
    )
    if typ == 'float' and (spec.lo is not None or spec.hi is not None):
        d.floating_point_range = [
            FloatingPointRange(
                from_value=float(spec.lo) if spec.lo is not None else -sys.float_info.max,
                to_value=float(spec.hi) if spec.hi is not None else sys.float_info.max,
                step=0.0,
            )
        ]
    elif typ == 'int' and (spec.lo is not None or spec.hi is not None):
        d.integer_range = [
            IntegerRange(
                from_value=int(spec.lo) if spec.lo is not None else -(2**62),
                to_value=int(spec.hi) if spec.hi is not None else 2**62,
                step=0,
            )
        ]
    return d


def _type_name(cls: type[ParamSet], field: str) -> str:
    for f in dataclasses.fields(cls):
        if f.name == field:
            return f.type if isinstance(f.type, str) else f.type.__name__
    raise KeyError(field)


def _as(cls: type[P], inst: ParamSet) -> P:
    """``inst`` typed as ``cls`` (a section asked for with another class is a programming error)."""
    if not isinstance(inst, cls):
        msg = f'the section holds {type(inst).__name__}, not {cls.__name__}'
        raise TypeError(msg)
    return inst


class LockstepNode(Node):
    """Base of the graph nodes. Subclasses set up I/O, then call :meth:`start_when_ready`."""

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
        self._sections: dict[str, ParamSet] = {}
        self._owner: dict[str, str] = {}
        self._pending: dict[str, ParamSet] = {}
        self._pubs: dict[str, Any] = {}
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
        self.backpressure = Backpressure(BACKPRESSURE_WATCHDOGS * self.watchdog_timeout, context=self.context)
        self._last_progress = 0.0
        self._progress_k = -1
        self._k_at_start = 1 << 62
        self._done_at: float | None = None
        spec = C.topic(C.TOPIC_DIAGNOSTICS)
        self._pub_diag = self.create_publisher(spec.msg_class, C.TOPIC_DIAGNOSTICS, C.qos_profile(spec.qos_spec))
        self.create_timer(0.25, self._supervise, clock=rclpy.clock.Clock())
        self._last_diag = 0.0
        # As rclpy's docs and ros2/demos: the on-set callback only validates, the post-set
        # callback (called once the values are set) acts on them.
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._post_set_parameters)

    # ----------------------------------------------------------------------------- parameters
    def declare_section(self, key: str, cls: type[P], base: P | None = None, runtime: bool = False) -> P:
        """Declare every field of ``cls`` (defaults from ``base`` when given); return the instance.

        ``runtime``: the node applies changes of this section while running (it takes them with
        :meth:`take_pending`); otherwise every field is read-only (a change would never act).
        """
        base = base if base is not None else cls()
        for name, (_, spec) in cls.specs().items():
            if name in self._owner:
                continue
            desc = descriptor(name, _type_name(cls, name), spec)
            desc.read_only = spec.read_only or not runtime
            self.declare_parameter(name, getattr(base, name), desc)
            self._owner[name] = key
        values = {n: self.get_parameter(n).value for n in cls.specs()}
        inst = base.replace(**values)
        self._sections[key] = inst
        return inst

    def section(self, key: str, cls: type[P]) -> P:
        """The parameters of section ``key`` as the node applies them now (pending changes not included)."""
        return _as(cls, self._sections[key])

    def _changes(self, params: list[Parameter]) -> dict[str, dict[str, Any]]:
        """Section -> {field: new value} of the section parameters among ``params``."""
        by_section: dict[str, dict[str, Any]] = {}
        for p in params:
            key = self._owner.get(p.name)
            if key is not None:
                by_section.setdefault(key, {})[p.name] = p.value
        return by_section

    def _rebuilt(self, key: str, changes: dict[str, Any]) -> ParamSet:
        """Section ``key`` with ``changes`` on top of what is pending or applied (raises if invalid)."""
        return self._pending.get(key, self._sections[key]).replace(**changes)

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """Validate only: accept a change if its section's dataclass rebuilds with it."""
        for key, changes in self._changes(params).items():
            for name, value in changes.items():
                if isinstance(value, float) and not math.isfinite(value):
                    return SetParametersResult(successful=False, reason=f'{self.get_name()}.{name} must be finite, got {value}')
            try:
                self._rebuilt(key, changes)
            except ParameterError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
            except (TypeError, ValueError) as exc:
                return SetParametersResult(successful=False, reason=f'{self.get_name()}: {exc}')
        return SetParametersResult(successful=True)

    def _post_set_parameters(self, params: list[Parameter]) -> None:
        """The side effect of an accepted change: stage it; it acts from the node's next step."""
        for key, changes in self._changes(params).items():
            self._pending[key] = self._rebuilt(key, changes)

    def take_pending(self, key: str, cls: type[P]) -> P | None:
        """The accepted change of section ``key`` not applied yet (None if there is none).

        The caller applies it now: from here on it is the section's value.
        """
        inst = self._pending.pop(key, None)
        if inst is None:
            return None
        self._sections[key] = inst
        return _as(cls, inst)

    # ------------------------------------------------------------------------------------ I/O
    def loop_publisher(self, topic: str, subscribers: int, required: tuple[str, ...] = ()) -> Callable[..., None]:
        """A raw publisher of ``topic``; ``publish(k, **fields)`` with the field names of the topic's
        layout (``C.CODECS[topic].fields``; fields not named are 0.0). Step 0 waits for ``subscribers``
        subscriptions from other nodes, the nodes named in ``required`` among them."""
        spec = C.topic(topic)
        pub = self.create_publisher(spec.msg_class, topic, C.qos_profile(spec.qos_spec))
        self._pubs[topic] = pub
        self._gate[topic] = (subscribers, required)
        enc = C.CODECS[topic].encode_fields
        publish = pub.publish

        def send(k: int, /, **fields: float) -> None:
            data = enc(k, fields)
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
        self._offsets[topic] = offset
        self.rejected[topic] = {}
        dec = C.CODECS[topic].decode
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

    def fast_subscription(self, topic: str, on_msg: Callable[[bytes], None]) -> Any:
        """A raw subscription served by :func:`spin_lockstep`'s own wait set (the hot path)."""
        spec = C.topic(topic)
        sub = self.create_subscription(spec.msg_class, topic, on_msg, C.qos_profile(spec.qos_spec), raw=True)
        self._fast.append((sub, on_msg))
        return sub

    def start_when_ready(self) -> None:
        """Call :meth:`on_start` once every gated publisher has its subscribers."""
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
        self.started = True
        self.get_logger().info(f'{self.mode} run of {self.n_steps} steps: starting')
        self.on_start()
        self._k_at_start = self.k
        self.try_step()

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
        if now - self._last_diag > DIAG_PERIOD_S:
            self._last_diag = now
            self._check_foreign()
            self.publish_diagnostics()
        # Armed once the node has made two steps on its inputs, i.e. once the whole loop has gone
        # round (its first step may need only inputs published at start: a peer that starts late,
        # e.g. the compensator under CPU load, must not fire it).
        if (
            self.started
            and self.k > self._k_at_start + 1
            and not self.finished
            and now - self._last_progress > self.watchdog_timeout
        ):
            missing = ', '.join(self.waiting_for()) or 'inputs'
            self.stop_with(
                ExitCode.WATCHDOG, f'WATCHDOG: no {missing} for {now - self._last_progress:.1f} s (stalled at step {self.k})'
            )
        if self.started and self.finished:
            if self._done_at is None:
                self._done_at = now
            elif now - self._done_at >= DONE_LINGER_S:
                self.leave_done()

    def leave_done(self) -> None:
        """The run is complete for this node: report it, wait until the subscribers hold every
        output (at most :data:`DONE_FLUSH_S`), and leave with :attr:`ExitCode.OK`.

        Why: a node that outlived its run (its launcher killed) would otherwise idle until someone
        kills it, and the next run on its domain would take its diagnostics and parameters.
        """
        self.get_logger().info(f'run complete ({self.n_steps} steps): leaving')
        self.publish_diagnostics()
        self.flush_outputs(DONE_FLUSH_S)
        raise SystemExit(int(ExitCode.OK))

    def _check_foreign(self) -> None:
        for topic in self._offsets:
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
        raise SystemExit(int(code))

    def flush_outputs(self, timeout: float = 1.0) -> None:
        """Wait (``timeout`` s at most in all) until the subscribers, the recorder among them, have
        acknowledged every sample of the loop publishers and /diagnostics, so that leaving the
        process loses none of them (a lagging recorder may be hundreds of steps behind)."""
        deadline = time.monotonic() + timeout
        for pub in [*self._pubs.values(), self._pub_diag]:
            left = deadline - time.monotonic()
            if left <= 0:
                return
            try:
                pub.wait_for_all_acked(Duration(seconds=left))
            except RCLError:  # the context is gone already
                return

    def on_start(self) -> None:
        """Publish what step 0 needs from this node (outputs that depend on state only)."""

    def try_step(self) -> None:
        """Advance while the inputs of the next step are present (subclasses)."""


#: Longest the hot loop waits before it serves the rest of the node (services, timers), s.
SLOW_PERIOD_S = 0.01


def spin_lockstep(node: Node) -> None:
    """Spin ``node``: its loop subscriptions on a dedicated wait set, everything else
    (parameter services, timers, /clock) through a regular executor every 10 ms.

    Why: rclpy's executor rebuilds its wait set and runs generator machinery for every
    callback, which costs ~0.8 ms per round trip between two processes here; a wait set over
    the loop subscriptions, drained with ``take_message``, halves that. The loop's timing
    never depends on this: steps advance on message arrival only.
    """
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    fast = list(node._fast) if isinstance(node, LockstepNode) else []
    ctx = node.context
    if not fast or ctx.handle is None:
        executor.spin()
        return
    with ExitStack() as stack:
        stack.enter_context(ctx.handle)
        entries = []
        for sub, cb in fast:
            stack.enter_context(sub.handle)
            entries.append((sub.handle, sub.msg_type, cb))
        ws = _rclpy_impl.WaitSet(len(entries), 0, 0, 0, 0, 0, ctx.handle)
        last_slow = 0.0
        wait_ns = int(SLOW_PERIOD_S * 1e9)
        monotonic = time.monotonic
        while ctx.ok():
            ws.clear_entities()
            for h, _, _ in entries:
                ws.add_subscription(h)
            ws.wait(wait_ns)
            ready = ws.get_ready_entities('subscription')
            if ready:
                for h, typ, cb in entries:
                    if h.pointer in ready:
                        while True:
                            got = h.take_message(typ, True)
                            if got is None:
                                break
                            cb(got[0])
            now = monotonic()
            if not ready or now - last_slow > SLOW_PERIOD_S:
                executor.spin_once(timeout_sec=0.0)
                last_slow = now


_PR_SET_PDEATHSIG = 1
#: Set once this process got SIGINT or SIGTERM (from the launcher, the kernel's parent-death signal
#: or :class:`ParentWatch`): the watch then sends nothing more, as a second signal would cut the
#: node's clean stop (the recorder closing its bag) short.
TERMINATING = threading.Event()


def _on_stop_signal(signum: int, frame: object) -> None:
    """SIGINT and SIGTERM: KeyboardInterrupt in the main thread (rclpy's context still valid)."""
    TERMINATING.set()
    raise KeyboardInterrupt


def set_parent_death_signal(sig: signal.Signals = signal.SIGTERM) -> bool:
    """Linux: have the kernel send ``sig`` to this process when its parent dies (``prctl``).

    Only the direct parent counts (and its thread that started us): with ``ros2 run`` or a shell
    script in between, :class:`ParentWatch` covers the launcher. False where unsupported.
    """
    if not sys.platform.startswith('linux'):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def _start_time(pid: int) -> str | None:
    """Start time of ``pid`` (``/proc/PID/stat`` field 22, clock ticks since boot), None if gone.

    With the pid it tells a process from a later one that reuses the pid.
    """
    try:
        stat = Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return None
    fields = stat[stat.rfind(')') + 2 :].split()
    return fields[19] if len(fields) > 19 and fields[0] != 'Z' else None


class ParentWatch:
    """A daemon thread that sends SIGTERM to this process once the process that started it is gone.

    Gone means: the parent changed (``os.getppid()``: we were re-parented to init or a subreaper),
    or the launcher named by :data:`PARENT_PID_ENV` no longer runs (or is a zombie, or its pid
    now belongs to another process). SIGTERM, not an exit from the thread: the node then stops in
    its main thread exactly as when the launcher stops it (the recorder closes its bag).
    Checked every :data:`PARENT_WATCH_S` s of wall clock; nothing is watched without a parent
    (started by init, e.g. a container's entry point).
    """

    def __init__(self, period: float = PARENT_WATCH_S, env: dict[str, str] | None = None) -> None:
        self.period = period
        self.ppid = os.getppid()
        raw = (os.environ if env is None else env).get(PARENT_PID_ENV, '')
        self.launcher = int(raw) if raw.isdigit() else None
        self.launcher_start = _start_time(self.launcher) if self.launcher else None
        self.reason: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='parent-watch', daemon=True)

    def gone(self) -> str | None:
        """Why the parent counts as gone (None while it runs)."""
        if self.ppid > 1 and os.getppid() != self.ppid:
            return f'parent process {self.ppid} is gone'
        if self.launcher is not None and (self.launcher_start is None or _start_time(self.launcher) != self.launcher_start):
            return f'launcher process {self.launcher} is gone'
        return None

    def start(self) -> ParentWatch:
        if self.ppid > 1 or self.launcher is not None:
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            reason = self.gone()
            if TERMINATING.is_set():
                return
            if reason is not None:
                self.reason = reason
                sys.stderr.write(f'[parent-watch] {reason}: stopping\n')
                sys.stderr.flush()
                os.kill(os.getpid(), signal.SIGTERM)
                return


def run_node(
    factory: Callable[[], N],
    args: list[str] | None = None,
    *,
    spin: Callable[[N], int | None] = spin_lockstep,
    interrupted: ExitCode = ExitCode.OK,
) -> None:
    """Jazzy main(): init, spin, clean shutdown on Ctrl-C, SIGTERM or external shutdown.

    ``spin(node)`` runs the node (default :func:`spin_lockstep`); what it returns is the exit
    code of the process (None: :attr:`ExitCode.OK`). A node ends early with ``SystemExit``
    (:meth:`LockstepNode.stop_with`). Ctrl-C, SIGTERM or an external shutdown leave with
    ``interrupted``, a :class:`ParameterError` (bad parameter) with :attr:`ExitCode.USAGE` and
    its message on stderr. Whatever the end, crash included, ``node.destroy_node()`` runs (the
    recorder closes its bag there).

    SIGINT and SIGTERM (how the run script stops a node) raise KeyboardInterrupt while the
    context is still valid (rclpy's own handler would shut it down first), so a lockstep node
    waits for its last samples to be acknowledged before it leaves
    (:meth:`LockstepNode.flush_outputs`).

    The node's lifetime is its parent's: the kernel sends SIGTERM when the parent dies
    (:func:`set_parent_death_signal`) and :class:`ParentWatch` does when the parent or the
    launcher (:data:`PARENT_PID_ENV`) is gone; both end as a SIGTERM from the launcher does.
    Once the node is being destroyed, SIGINT and SIGTERM are ignored (run_node is a process's
    main, never called twice): only SIGKILL cuts the recorder's closing of its bag short.
    """
    signal.signal(signal.SIGINT, _on_stop_signal)
    signal.signal(signal.SIGTERM, _on_stop_signal)
    set_parent_death_signal(signal.SIGTERM)
    watch = ParentWatch().start()
    # The parent may have died before the death signal was armed.
    gone = watch.gone()
    if gone:
        watch.stop()
        sys.stderr.write(f'[parent-watch] {gone}: not starting\n')
        raise SystemExit(int(interrupted))
    node: N | None = None
    code: int = ExitCode.OK
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        node = factory()
        code = spin(node) or ExitCode.OK
    except (KeyboardInterrupt, ExternalShutdownException):
        code = interrupted
        if isinstance(node, LockstepNode):
            try:
                node.flush_outputs()
            except KeyboardInterrupt:  # a second Ctrl-C: leave now
                pass
    except ParameterError as exc:
        sys.stderr.write(f'{exc}\n')
        code = ExitCode.USAGE
    finally:
        watch.stop()
        # Nothing cuts the end short (a parent-death signal after the launcher's own, a watch
        # that fired meanwhile): the recorder closes its bag here. SIGKILL still ends it.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    if code != ExitCode.OK:
        raise SystemExit(int(code))
