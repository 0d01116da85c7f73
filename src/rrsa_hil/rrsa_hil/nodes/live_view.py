"""live_view node: the loop's signals on a Foxglove WebSocket server, read-only (``ros2 run rrsa_hil live_view``).

What ControlDesk gave the lab: tracking, Kollmorgen current, load cell, accelerations, comfort,
powers and damping while the run goes. The Foxglove app connects to ``ws://HOST:PORT`` (parameters
``host``, default 127.0.0.1, and ``port``, default 8765; the layout file is
``rrsa_hil/config/foxglove_layout.json``).

Read-only and never in the loop's way:

- every subscription is best-effort keep_last (:data:`LIVE_QOS`): a best-effort reader
  acknowledges nothing, so the loop's reliable keep_all writers never hold a sample for it and
  their backpressure never waits on it (a reliable keep_all reader would stall the lockstep
  whenever the viewer lags); the start gates count only reliable subscriptions of other nodes, so
  the loop does not wait for the live view either. A slow live view loses samples, not steps;
- it publishes nothing into the graph (only /rosout and the parameter services of every rclpy node);
- it runs at a lower CPU priority (:data:`NICE`): when the loop keeps the cores busy, the view
  gets what the loop leaves;
- samples are decoded only at the decimated steps (parameter ``rate``, Hz of simulated time,
  default 200): every other message costs one stamp read, and the sprung acceleration of every
  step one float read for the comfort RMS.

Messages are stamped with simulated time (``log_time`` = step x 250 us, the step's stamp). Every
channel's JSON carries ``step`` and ``t`` (s). Comfort is the running RMS of the sprung
acceleration over the last 1 s (:data:`COMFORT_WINDOW_S`), plain (unweighted): the thesis
weighting filter per step would cost the node more than the rest together. The interlock and node
states of /diagnostics go out as Foxglove ``Log`` messages on ``/live/log`` when they change.

The pure part is :class:`LiveSignals` (decimated samples in, channel messages out; no rclpy, no foxglove).
"""

from __future__ import annotations

import contextlib
import math
import os
import struct
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass
from typing import Any

import foxglove
from foxglove.messages import Log, LogLevel, Timestamp
from foxglove.websocket import WebSocketServer
from rcl_interfaces.msg import ParameterType as T
from rclpy.executors import SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy_impl
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from rrsa_hil.nodes.descriptors import read_only
from rrsa_hil.nodes.ws_close import CloseFrameRelay
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.exit_codes import ExitCode
from rrsa_msgs_py.lockstep import run_node
from rrsa_msgs_py.params import ParameterError

NODE_LIVE_VIEW = 'live_view'
#: Default port of the Foxglove WebSocket server (the Foxglove app's default too).
DEFAULT_PORT = 8765
#: Default decimation rate, Hz of simulated time (what a screen can show).
DEFAULT_RATE_HZ = 200.0
#: Window of the comfort running RMS, s.
COMFORT_WINDOW_S = 1.0
#: Foxglove topic of the diagnostics log.
LOG_TOPIC = '/live/log'
#: Samples a subscription keeps for the live view between two of its wake-ups (older ones are dropped).
LIVE_DEPTH = 200
#: The live view sleeps this long between two drains of its subscriptions, s (batches the wake-ups;
#: LIVE_DEPTH samples last 50 ms of the loop at 4 kHz).
DRAIN_PERIOD_S = 0.005
#: Period of the executor's turn (parameter services, /rosout), s.
SLOW_PERIOD_S = 0.1
#: A join (tracking, powers) still incomplete this many decimated steps behind the newest is dropped.
JOIN_HORIZON = 64

#: Channel -> its fields (besides ``step`` and ``t``), in order.
CHANNELS: dict[str, tuple[str, ...]] = {
    '/live/tracking': ('theta_ref', 'theta_out', 'error'),
    '/live/kollmorgen_current': ('current', 'current_request', 'limit'),
    '/live/load_cell': ('force',),
    '/live/accelerations': ('sprung', 'unsprung'),
    '/live/comfort': ('rms', 'window_s'),
    '/live/powers': ('mech', 'elec', 'loss'),
    '/live/damping': ('damping', 'previous', 'from_step'),
}
_UNITS = {
    '/live/tracking': 'rad (error = theta_out - theta_ref)',
    '/live/kollmorgen_current': 'A',
    '/live/load_cell': 'N',
    '/live/accelerations': 'm/s^2',
    '/live/comfort': 'm/s^2 RMS of the sprung acceleration over window_s s (unweighted)',
    '/live/powers': 'W (mech dissipated > 0, elec drawn from the battery, loss)',
    '/live/damping': 'Ns/m, acting from step from_step',
}
#: Decimated loop topics the live view reads, per mode.
_INPUTS = {
    'hil': (
        C.TOPIC_REFERENCE,
        C.TOPIC_MEASURED,
        C.TOPIC_KOLLMORGEN_CURRENT,
        C.TOPIC_LOAD_CELL,
        C.TOPIC_QC_STATE,
        C.TOPIC_POWER_MECH,
        C.TOPIC_POWER_ELEC,
        C.TOPIC_POWER_LOSS,
    ),
    'vehicle': (C.TOPIC_QC_STATE, C.TOPIC_POWER_MECH, C.TOPIC_POWER_ELEC, C.TOPIC_POWER_LOSS),
}
_POWER_PART = {C.TOPIC_POWER_MECH: 'mech', C.TOPIC_POWER_ELEC: 'elec', C.TOPIC_POWER_LOSS: 'loss'}
_STAMP = struct.Struct('<iI')
_F64 = struct.Struct('<d')


def json_schema(channel: str) -> dict[str, Any]:
    """JSON schema of a channel's messages (every field a number, ``step`` an integer)."""
    props: dict[str, Any] = {'step': {'type': 'integer', 'description': 'loop step (4 kHz)'}, 't': {'type': 'number'}}
    props.update({f: {'type': 'number'} for f in CHANNELS[channel]})
    return {
        'title': channel.rsplit('/', 1)[-1],
        'description': _UNITS[channel],
        'type': 'object',
        'properties': props,
        'required': list(props),
    }


@dataclass(frozen=True)
class LiveMessage:
    """One message of a channel: its step (``log_time`` = step x STEP_NS) and its JSON fields."""

    channel: str
    step: int
    values: dict[str, float]

    @property
    def log_time(self) -> int:
        """Simulated time of the step, ns."""
        return self.step * C.STEP_NS

    def json(self) -> dict[str, Any]:
        return {'step': self.step, 't': self.step / C.STEP_HZ, **self.values}


@dataclass(frozen=True)
class LiveLog:
    """A change of a node's diagnostics state: level 0 OK, 1 WARN, 2 ERROR, 3 STALE."""

    name: str
    level: int
    message: str
    stamp_ns: int


class LiveSignals:
    """Decimated loop samples in, channel messages out (pure: no rclpy, no foxglove).

    ``every``: decimation, steps between two messages of a channel (:meth:`due` says which steps);
    ``current_limit``: the Kollmorgen saturation, A (sent with the current). Samples of one step may
    come from several topics in any order: tracking (reference and measured) and powers (three
    topics) go out once all their parts are in.
    """

    def __init__(self, every: int, current_limit: float, comfort_window: int = round(COMFORT_WINDOW_S * C.STEP_HZ)) -> None:
        if every < 1:
            msg = f'decimation must be at least 1 step, got {every}'
            raise ParameterError(msg)
        self.every = every
        self.current_limit = float(current_limit)
        self.window = comfort_window
        self._sq = [0.0] * comfort_window
        self._sum = 0.0
        self._n = 0
        self._last_acc = -1
        self._joins: dict[tuple[str, int], dict[str, float]] = {}
        self._newest = 0
        self._states: dict[str, tuple[int, str]] = {}

    def due(self, k: int) -> bool:
        """Whether step ``k`` is a decimated step."""
        return k % self.every == 0

    def acceleration(self, k: int, acc_s: float) -> None:
        """The sprung acceleration of step ``k`` (every step, in step order; repeats and old steps are ignored)."""
        if k <= self._last_acc or not math.isfinite(acc_s):
            return
        self._last_acc = k
        i = k % self.window
        sq = acc_s * acc_s
        # Steps lost in between (a best-effort drop) count with the value they replace: the window stays 1 s.
        self._sum += sq - self._sq[i]
        self._sq[i] = sq
        self._n = min(self._n + 1, self.window)

    @property
    def comfort_rms(self) -> float:
        """Running RMS of the sprung acceleration over the window, m/s^2."""
        return math.sqrt(max(self._sum, 0.0) / self._n) if self._n else 0.0

    def _join(self, channel: str, k: int, part: dict[str, float], parts: int) -> dict[str, float] | None:
        key = (channel, k)
        got = self._joins.setdefault(key, {})
        got.update(part)
        if k > self._newest:
            self._newest = k
            horizon = k - JOIN_HORIZON * self.every
            for old in [j for j in self._joins if j[1] < horizon]:
                del self._joins[old]
        if len(got) < parts:
            return None
        del self._joins[key]
        return got

    def sample(self, topic: str, k: int, fields: dict[str, float]) -> list[LiveMessage]:
        """Channel messages made complete by the sample of ``topic`` at step ``k`` (contract field names)."""
        out: list[LiveMessage] = []
        if topic == C.TOPIC_REFERENCE or topic == C.TOPIC_MEASURED:
            part = {'theta_ref': fields['theta_ref']} if topic == C.TOPIC_REFERENCE else {'theta_out': fields['theta_out']}
            got = self._join('/live/tracking', k, part, 2)
            if got is not None:
                ref, meas = got['theta_ref'], got['theta_out']
                out.append(LiveMessage('/live/tracking', k, {'theta_ref': ref, 'theta_out': meas, 'error': meas - ref}))
        elif topic == C.TOPIC_KOLLMORGEN_CURRENT:
            vals = {'current': fields['current'], 'current_request': fields['current_request'], 'limit': self.current_limit}
            out.append(LiveMessage('/live/kollmorgen_current', k, vals))
        elif topic == C.TOPIC_LOAD_CELL:
            out.append(LiveMessage('/live/load_cell', k, {'force': fields['load_cell']}))
        elif topic == C.TOPIC_QC_STATE:
            out.append(LiveMessage('/live/accelerations', k, {'sprung': fields['acc_s'], 'unsprung': fields['acc_u']}))
            self.acceleration(k, fields['acc_s'])
            rms = {'rms': self.comfort_rms, 'window_s': self._n / C.STEP_HZ}
            out.append(LiveMessage('/live/comfort', k, rms))
        elif topic in _POWER_PART:
            got = self._join('/live/powers', k, {_POWER_PART[topic]: fields['power']}, 3)
            if got is not None:
                out.append(LiveMessage('/live/powers', k, {p: got[p] for p in ('mech', 'elec', 'loss')}))
        elif topic == C.TOPIC_DAMPING:
            vals = {'damping': fields['damping'], 'previous': fields['previous'], 'from_step': fields['step']}
            out.append(LiveMessage('/live/damping', k, vals))
        return out

    def status(self, name: str, level: int, message: str, stamp_ns: int) -> LiveLog | None:
        """A node's diagnostics status; a :class:`LiveLog` when its level or message changed, else None."""
        if self._states.get(name) == (level, message):
            return None
        self._states[name] = (level, message)
        return LiveLog(name, level, message, stamp_ns)


#: Best-effort, keep_last: never acknowledged, so never a backpressure on the loop's writers.
LIVE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=LIVE_DEPTH,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)
_LOG_LEVELS = {0: LogLevel.Info, 1: LogLevel.Warning, 2: LogLevel.Error, 3: LogLevel.Warning}


def deserialize(buf: bytes, cls: Any) -> Any:
    """rclpy's ``deserialize_message``, a stop signal that lands inside it kept a KeyboardInterrupt.

    The message is built by Python code called from rclpy's C++ part; the KeyboardInterrupt the
    stop handler raises there comes out of pybind11 as ``TypeError('Unable to convert function return
    value ...')`` caused by it, which would end the node with a traceback instead of a clean stop."""
    try:
        return deserialize_message(buf, cls)
    except TypeError as exc:
        if isinstance(exc.__cause__, KeyboardInterrupt) or isinstance(exc.__context__, KeyboardInterrupt):
            raise KeyboardInterrupt from None
        raise


class LiveViewNode(Node):
    """The node: raw best-effort subscriptions, :class:`LiveSignals`, a Foxglove WebSocket server."""

    def __init__(self) -> None:
        super().__init__(NODE_LIVE_VIEW)
        host = str(
            self.declare_parameter(
                'host', '127.0.0.1', read_only('address the WebSocket server listens on', T.PARAMETER_STRING)
            ).value
        )
        port = int(
            self.declare_parameter('port', DEFAULT_PORT, read_only('WebSocket port (0 = a free one)', T.PARAMETER_INTEGER)).value
        )
        rate = float(
            self.declare_parameter(
                'rate', DEFAULT_RATE_HZ, read_only('samples per second sent to the clients [Hz]', T.PARAMETER_DOUBLE)
            ).value
        )
        limit = float(
            self.declare_parameter(
                'current_limit',
                90.0,
                read_only("the Kollmorgen current's limit drawn on the plot [A]", T.PARAMETER_DOUBLE, lo=0.0),
            ).value
        )
        mode = str(
            self.declare_parameter(
                'mode', 'hil', read_only('the run mode (its channels)', T.PARAMETER_STRING, choices=tuple(_INPUTS))
            ).value
        )
        if mode not in _INPUTS:
            msg = f'parameter mode must be one of {", ".join(_INPUTS)}, got {mode!r}'
            raise ParameterError(msg)
        if not 0.0 < rate <= C.STEP_HZ:
            msg = f'parameter rate must be in (0, {C.STEP_HZ:g}] Hz, got {rate:g}'
            raise ParameterError(msg)
        if not 0 <= port <= 65535:
            msg = f'parameter port must be in 0..65535, got {port}'
            raise ParameterError(msg)
        self.signals = LiveSignals(max(1, round(C.STEP_HZ / rate)), limit)
        hil_only = ('/live/tracking', '/live/kollmorgen_current', '/live/load_cell')
        self.channels = {
            name: foxglove.Channel(name, schema=json_schema(name)) for name in CHANNELS if mode == 'hil' or name not in hil_only
        }
        self.log_channel = foxglove.channels.LogChannel(LOG_TOPIC)
        self.server: WebSocketServer | None = None
        self.relay: CloseFrameRelay | None = None
        try:
            # The SDK's server on a free local port; clients connect to the relay on host:port, which
            # ends each connection with a close frame that has a status (the SDK's has none).
            self.server = foxglove.start_server(name='rrsa live view', host='127.0.0.1', port=0)
            self.relay = CloseFrameRelay(host, port, self.server.port)
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types (port in use, bad host)
            if self.server is not None:
                self.server.stop()
            msg = f'cannot serve on {host}:{port}: {exc}'
            raise ParameterError(msg) from None
        self.entries: list[tuple[Any, Any, Callable[[bytes], None]]] = []
        for topic in (*_INPUTS[mode], C.TOPIC_DAMPING, C.TOPIC_DIAGNOSTICS):
            spec = C.topic(topic)
            # The executor's spin_once may take a message too: same callback as the drain.
            cb = self._callback(topic)
            sub = self.create_subscription(spec.msg_class, topic, cb, LIVE_QOS, raw=True)
            self.entries.append((sub, spec.msg_class, cb))
        self.get_logger().info(
            # Every channel advertised: the signals' and the log's (a client counts them all).
            f'Foxglove WebSocket server on ws://{host}:{self.relay.port} ({self.advertised} channels: '
            f'{len(self.channels)} of signals and {LOG_TOPIC}, '
            f'{C.STEP_HZ / self.signals.every:g} Hz of simulated time)'
        )

    @property
    def advertised(self) -> int:
        """Channels the server advertises to a client: the signals' and the log's."""
        return len(self.channels) + 1

    def _emit(self, messages: list[LiveMessage]) -> None:
        for m in messages:
            ch = self.channels.get(m.channel)
            if ch is not None:
                ch.log(m.json(), log_time=m.log_time)

    def _callback(self, topic: str) -> Callable[[bytes], None]:
        signals = self.signals
        unpack = _STAMP.unpack_from
        step_ns = C.STEP_NS
        every = signals.every
        sample = signals.sample
        emit = self._emit
        if topic == C.TOPIC_DIAGNOSTICS:
            cls = C.topic(topic).msg_class

            def on_diag(buf: bytes) -> None:
                msg = deserialize(buf, cls)
                stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                for st in msg.status:
                    change = signals.status(st.name, int.from_bytes(st.level, 'little'), st.message, stamp)
                    if change is not None:
                        self._log(change)

            return on_diag
        decode = C.CODECS[topic].decode_named
        if topic == C.TOPIC_DAMPING:

            def on_damping(buf: bytes) -> None:
                k, fields = decode(buf)
                emit(sample(topic, k, fields))

            return on_damping
        acc_at = C.CODECS[topic].byte_map().floats[C.CODECS[topic].index('acc_s')] if topic == C.TOPIC_QC_STATE else -1
        acc = _F64.unpack_from
        add_acc = signals.acceleration

        def on_msg(buf: bytes) -> None:
            sec, nsec = unpack(buf, 4)
            k = (sec * 1_000_000_000 + nsec) // step_ns
            if k % every:
                if acc_at >= 0:
                    add_acc(k, acc(buf, acc_at)[0])
                return
            try:
                k, fields = decode(buf)
            except ValueError:  # not the contract's layout: the loop nodes refuse and report it
                return
            emit(sample(topic, k, fields))

        return on_msg

    def _log(self, change: LiveLog) -> None:
        ts = Timestamp(change.stamp_ns // 1_000_000_000, change.stamp_ns % 1_000_000_000)
        level = _LOG_LEVELS.get(change.level, LogLevel.Unknown)
        self.log_channel.log(Log(timestamp=ts, level=level, message=change.message, name=change.name), log_time=change.stamp_ns)

    def destroy_node(self) -> None:
        server = getattr(self, 'server', None)
        if server is not None:
            server.stop()
            self.server = None
        relay = getattr(self, 'relay', None)
        if relay is not None:
            relay.close()  # every client gets its close frame (1001, going away)
            self.relay = None
        super().destroy_node()


def spin_live(node: LiveViewNode) -> None:
    """Drain the subscriptions with ``take_message`` every :data:`DRAIN_PERIOD_S` (batched, like
    :func:`rrsa_msgs_py.lockstep.spin_lockstep`'s wait set), the executor for the rest."""
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    ctx = node.context
    if ctx.handle is None:
        executor.spin()
        return
    with ExitStack() as stack:
        stack.enter_context(ctx.handle)
        entries = []
        for sub, typ, cb in node.entries:
            stack.enter_context(sub.handle)
            entries.append((sub.handle, typ, cb))
        ws = _rclpy_impl.WaitSet(len(entries), 0, 0, 0, 0, 0, ctx.handle)
        wait_ns = int(SLOW_PERIOD_S * 1e9)
        monotonic = time.monotonic
        last_slow = 0.0
        while ctx.ok():
            ws.clear_entities()
            for h, _, _ in entries:
                ws.add_subscription(h)
            ws.wait(wait_ns)
            for h, typ, cb in entries:
                while True:
                    got = h.take_message(typ, True)
                    if got is None:
                        break
                    cb(got[0])
            now = monotonic()
            # The executor (parameter services, /rosout) rebuilds its wait set on every call: rarely.
            if now - last_slow > SLOW_PERIOD_S:
                executor.spin_once(timeout_sec=0.0)
                last_slow = now
            time.sleep(DRAIN_PERIOD_S)


#: Scheduling niceness the live view adds to its own: on a machine the loop keeps busy, the loop's
#: processes get the CPU first and the view takes what is left (it loses samples, the loop no time).
NICE = 10


def main(args: list[str] | None = None) -> None:
    with contextlib.suppress(OSError):
        os.nice(NICE)
    run_node(LiveViewNode, args, spin=spin_live, interrupted=ExitCode.OK)
