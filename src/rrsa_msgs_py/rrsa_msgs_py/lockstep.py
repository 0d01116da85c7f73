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
from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy_impl
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from . import contract as C
from .backpressure import Backpressure, PublishStalled
from .envvars import EXECUTOR_ENV, EXECUTORS, LAUNCHER_PID_ENV, LOOP_NICE_ENV, SWEEP_ENV
from .exit_codes import ExitCode, describe
from .params import ParameterError, ParamSet, ParamSpec
from .profiling import PROFILE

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
PARENT_PID_ENV = LAUNCHER_PID_ENV
#: Wall-clock period of the parent watch, s (a few syscalls a period).
PARENT_WATCH_S = 0.5


class NodeExit(SystemExit):
    """A node leaves with exit ``code``: its run is complete (:attr:`ExitCode.OK`) or it stopped on
    a fault (``message``). A ``SystemExit``: a node alone in its process ends the process with
    ``code``; in a composed process (:func:`run_nodes`) the spin loop knows the node by ``node``."""

    def __init__(self, code: int, node: str, message: str = '') -> None:
        super().__init__(int(code))
        self.node = node
        self.message = message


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
        #: Wall-clock time (``time.monotonic()``) at which the spin loop calls :meth:`try_step` even
        #: without a message (None: no such wake-up). How a paced node waits for its next release.
        self.wake_at: float | None = None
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
        if PROFILE is not None:
            enc = PROFILE.timed(self.get_name(), 'encode', enc)
            publish = PROFILE.timed(self.get_name(), 'publish', publish)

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
        raise NodeExit(ExitCode.OK, self.get_name(), 'run complete')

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
        raise NodeExit(code, self.get_name(), message)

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
    with ExitStack() as stack:
        stack.enter_context(ctx.handle)
        entries = []
        for name, sub, cb in fast:
            stack.enter_context(sub.handle)
            take = sub.handle.take_message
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
            ws.clear_entities()
            for h, _, _, _ in entries:
                ws.add_subscription(h)
            ws.wait(wait_ns)
            ready = ws.get_ready_entities('subscription')
            if ready:
                for h, take, typ, cb in entries:
                    if h.pointer in ready:
                        while True:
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
                    while more and monotonic() - last_slow <= SLOW_PERIOD_S:
                        more = False
                        for _, take, typ, cb in entries:
                            while True:
                                got = take(typ, True)
                                if got is None:
                                    break
                                more = True
                                cb(got[0])
            now = monotonic()
            wait_ns = int(SLOW_PERIOD_S * 1e9)
            if paced:
                nxt = _wake(nodes, now)
                if nxt is not None:
                    wait_ns = max(0, min(wait_ns, int((nxt - now) * 1e9)))
            if ready:
                last_msg = now
            elif idle_s is not None and now - last_msg > idle_s:
                return
            # By time only: a paced loop's waits end without a message at every release.
            if now - last_slow > SLOW_PERIOD_S:
                slow.poll()
                last_slow = now


#: Loop topics in the order a step produces them (README "The loop schedule").
SCHEDULE = (
    C.TOPIC_CLOCK,
    C.TOPIC_ROAD,
    C.TOPIC_REFERENCE,
    C.TOPIC_MEASURED,
    C.TOPIC_LOAD_CELL,
    C.TOPIC_KOLLMORGEN_CURRENT,
    C.TOPIC_DAMPER_FORCE,
    C.TOPIC_QC_STATE,
    C.TOPIC_RRSA_CURRENT,
)


def _schedule_rank(entry: tuple[str, Any, Any]) -> tuple[int, int]:
    """Sort key of a fast entry (node name, subscription, callback): the recorder's after every
    other node's, then by :data:`SCHEDULE` (topics not in it last)."""
    name, sub, _ = entry
    topic = sub.topic_name
    return (name == C.NODE_RECORDER, SCHEDULE.index(topic) if topic in SCHEDULE else len(SCHEDULE))


#: The slow path takes the TimeSources' /clock every this many polls (every 100 ms).
CLOCK_POLLS = 10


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

    def poll(self) -> None:
        """Run what is ready now: timers, then (non-loop) subscriptions, then service requests.

        The non-loop subscriptions (the TimeSources' /clock: one sample a step, kept one deep,
        ~30 us a node to take and apply) only every :data:`CLOCK_POLLS`-th poll: node clocks are
        for log stamps only (every loop message carries its own step).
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
        for tmr in due_t:
            try:
                with tmr.handle:
                    tmr.handle.call_timer()
            except InvalidHandle:
                continue
            tmr.callback()
        for sub in due_s:
            try:
                with sub.handle:
                    got = sub.handle.take_message(sub.msg_type, sub.raw)
            except InvalidHandle:
                continue
            if got is not None:
                sub.callback(got[0])
        for srv in due_v:
            try:
                with srv.handle:
                    request, header = srv.handle.service_take_request(srv.srv_type.Request)
            except InvalidHandle:
                continue
            if header is not None:
                srv.send_response(srv.callback(request, srv.srv_type.Response()), header)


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


_PR_SET_PDEATHSIG = 1
#: Set once this process got SIGINT or SIGTERM (from the launcher, the kernel's parent-death signal
#: or :class:`ParentWatch`): the watch then sends nothing more, as a second signal would cut the
#: node's clean stop (the recorder closing its bag) short.
TERMINATING = threading.Event()


#: A stop signal this soon after the first is the same stop signalled twice (the kernel's parent-death
#: signal and the parent watch, or those and the launcher's own), s: ignored. Later ones (a second
#: Ctrl-C) still cut the flush short.
REPEAT_SIGNAL_S = 1.0
_FIRST_STOP: list[float] = []


def _on_stop_signal(signum: int, frame: object) -> None:
    """SIGINT and SIGTERM: KeyboardInterrupt in the main thread (rclpy's context still valid).

    Why the repeat rule: a second SIGTERM a few ms after the first once landed in ``run_nodes``'
    ``finally`` before it ignored the signals, and the recorder left without closing its bag.
    """
    now = time.monotonic()
    if _FIRST_STOP and now - _FIRST_STOP[0] < REPEAT_SIGNAL_S:
        return
    if not _FIRST_STOP:
        _FIRST_STOP.append(now)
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


# LOOP_NICE_ENV (envvars): the nice value (0..19) of a node's loop thread relative to rmw's own threads.
#: Default of :data:`LOOP_NICE_ENV`. Why: a graph running as fast as it goes keeps every core busy
#: with its loop threads; discovery (answering a new participant: ``ros2 node list``, ``ros2 topic
#: echo``) and message reception run in rmw's threads, which then waited behind the loops. Lowering
#: only the loop threads lets those run first; the loops keep their order among themselves.
LOOP_NICE = 5


def lower_loop_priority(env: dict[str, str] | None = None) -> int:
    """Lower the calling thread's priority by :data:`LOOP_NICE_ENV` (Linux nice is per thread);
    returns the nice value set (0: unchanged or unsupported)."""
    raw = (os.environ if env is None else env).get(LOOP_NICE_ENV, '')
    nice = int(raw) if raw.strip().lstrip('-').isdigit() else LOOP_NICE
    nice = max(0, min(19, nice))
    if nice == 0 or not sys.platform.startswith('linux'):
        return 0
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + nice)
    except OSError:
        return 0
    return nice


_PR_SET_TIMERSLACK = 29
#: Timer slack of a paced node's main thread, ns (Linux default 50 000).
TIMER_SLACK_NS = 1000


def set_timer_slack(ns: int = TIMER_SLACK_NS) -> bool:
    """Linux: let timed waits of the calling thread wake within ``ns`` of their time.

    Why: with the default 50 us slack, a wait set's wait that finds nothing ready costs ~100 us even
    with a zero timeout (rmw_fastrtps waits on a condition variable; 30 us with 1 us slack), and a
    paced step's release comes up to that late. Only the paced step driver's thread sets it: for
    every thread of every node (DDS threads inherit it) it cost throughput in the measurements
    (more, shorter sleeps). False where unsupported.
    """
    if not sys.platform.startswith('linux'):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(_PR_SET_TIMERSLACK, int(ns), 0, 0, 0)) == 0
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
    """Jazzy main() of one node: :func:`run_nodes` with ``factory`` alone, spun by ``spin(node)``."""

    def spin_one(nodes: list[Node]) -> int | None:
        return spin(nodes[0])  # type: ignore[arg-type]

    run_nodes([factory], args, spin=spin_one, interrupted=interrupted)


def run_nodes(
    factories: list[Callable[[], Node]],
    args: list[str] | None = None,
    *,
    spin: Callable[[list[Node]], int | None] = spin_nodes,
    interrupted: ExitCode = ExitCode.OK,
    drain: tuple[str, ...] = (),
) -> None:
    """Jazzy main(): init, spin, clean shutdown on Ctrl-C, SIGTERM or external shutdown.

    One node per process (``ros2 run``, :func:`run_node`), or several in one (composition,
    ``rrsa_hil``'s ``graph`` executable): the nodes are built in order in one context and spun
    together by ``spin(nodes)`` (default :func:`spin_nodes`); what it returns is the exit code
    of the process (None: :attr:`ExitCode.OK`). A node ends early with :class:`NodeExit`
    (:meth:`LockstepNode.stop_with`): alone in its process it ends the process with its code;
    composed, a node whose run is complete leaves the others running, and a fault of one
    ends the process with that node's code after one stderr line naming it
    (``[graph] node NAME ...``), the others' outputs flushed and the nodes named in ``drain``
    (the recorder) spun until their inputs are quiet, so the bag keeps the last samples.
    Ctrl-C, SIGTERM or an external shutdown leave with ``interrupted``, a
    :class:`ParameterError` (bad parameter) with :attr:`ExitCode.USAGE` and its message on
    stderr. Whatever the end, crash included, every node's ``destroy_node()`` runs (the
    recorder closes its bag there), in reverse order of construction.

    SIGINT and SIGTERM (how the run script stops a node) raise KeyboardInterrupt while the
    context is still valid (rclpy's own handler would shut it down first), so a lockstep node
    waits for its last samples to be acknowledged before it leaves
    (:meth:`LockstepNode.flush_outputs`).

    The process's lifetime is its parent's: the kernel sends SIGTERM when the parent dies
    (:func:`set_parent_death_signal`) and :class:`ParentWatch` does when the parent or the
    launcher (:data:`PARENT_PID_ENV`) is gone; both end as a SIGTERM from the launcher does.
    Once the nodes are being destroyed, SIGINT and SIGTERM are ignored (run_nodes is a process's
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
    nodes: list[Node] = []
    code: int = ExitCode.OK
    composed = len(factories) > 1
    spun = False  # the CPU line only for a process that ran (not after a refused parameter)
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        for factory in factories:
            nodes.append(factory())
        # Now that rmw's threads exist (they keep their priority): see LOOP_NICE.
        lower_loop_priority()

        spun = True
        code = spin(nodes) or ExitCode.OK
    except NodeExit as exc:
        code = int(exc.code) if isinstance(exc.code, int) else ExitCode.FAILED
        if composed and code != ExitCode.OK:
            sys.stderr.write(f'[graph] node {exc.node} {describe(code)}' + (f': {exc.message}' if exc.message else '') + '\n')
            sys.stderr.flush()
            _after_fault(nodes, exc.node, drain)
    except (KeyboardInterrupt, ExternalShutdownException):
        code = interrupted
        try:
            for n in nodes:
                if isinstance(n, LockstepNode) and id(n) not in DESTROYED:
                    n.flush_outputs()
            _drain([n for n in nodes if id(n) not in DESTROYED and n.get_name() in drain])
        except (KeyboardInterrupt, NodeExit):  # a second Ctrl-C: leave now
            pass
    except ParameterError as exc:
        sys.stderr.write(f'{exc}\n')
        code = ExitCode.USAGE
    finally:
        # Nothing cuts the end short (a parent-death signal after the launcher's own, a watch
        # that fired meanwhile): the recorder closes its bag here. SIGKILL still ends it.
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        watch.stop()
        name = EXE_NAME if composed else (nodes[0].get_name() if nodes and id(nodes[0]) not in DESTROYED else '')
        for n in reversed(nodes):
            if id(n) not in DESTROYED:
                DESTROYED.add(id(n))
                n.destroy_node()
        rclpy.try_shutdown()
        if spun:
            _report_cpu(name)
            if PROFILE is not None:
                PROFILE.write(max((getattr(n, 'n_steps', 0) for n in nodes), default=0))
    if code != ExitCode.OK:
        raise SystemExit(int(code))


#: How a composed process names itself in its CPU line when its nodes have left.
EXE_NAME = 'graph'


def _report_cpu(name: str) -> None:
    """One stderr line with the process's CPU time (user + system, s) and its threads' count: the
    run's profile table (README "Speed") is made of these lines of the nodes' logs."""
    t = os.times()
    try:
        sys.stderr.write(f'[cpu] {name or "process"} {t.user + t.system:.3f} s (user {t.user:.3f}, system {t.system:.3f})\n')
        sys.stderr.flush()
    except OSError:
        pass


def _after_fault(nodes: list[Node], culprit: str, drain: tuple[str, ...]) -> None:
    """A composed node stopped on a fault: the others flush what they sent, the draining nodes
    (the recorder) take it; a second fault meanwhile changes nothing (the first one is the cause)."""
    try:
        for n in nodes:
            if isinstance(n, LockstepNode) and id(n) not in DESTROYED and n.get_name() != culprit:
                n.flush_outputs()
        _drain([n for n in nodes if id(n) not in DESTROYED and n.get_name() in drain])
    except (NodeExit, KeyboardInterrupt):
        pass


#: A draining node is spun until no loop message came for this long, s (at most :data:`DRAIN_LIMIT_S`).
DRAIN_QUIET_S = 0.3
DRAIN_LIMIT_S = 5.0


def _drain(nodes: list[Node]) -> None:
    """Spin ``nodes`` (the recorder of a composed process) until their loop inputs are quiet."""
    if not nodes or not nodes[0].context.ok():
        return
    deadline = time.monotonic() + DRAIN_LIMIT_S
    while time.monotonic() < deadline:
        before = sum(getattr(n, 'received', 0) for n in nodes)
        spin_nodes(nodes, kind='waitset', idle_s=DRAIN_QUIET_S)
        if sum(getattr(n, 'received', 0) for n in nodes) == before:
            return
