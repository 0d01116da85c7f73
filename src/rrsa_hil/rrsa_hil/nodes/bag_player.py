"""bag_player node: replays a recorded bag onto its topics with the bag's own timing.

``ros2 run rrsa_hil bag_player --ros-args -p bag:=runs/X/bag [-p rate:=0.0] ...`` (without ros2cli:
``install/rrsa_hil/lib/rrsa_hil/bag_player --ros-args ...``)

The messages go out as they are in the bag: raw CDR bytes read with rosbags (no
deserialisation) and published with ``publisher.publish(bytes)``. Known topics get the QoS of
the contract (:mod:`rrsa_msgs_py.contract`: reliable keep_all for the loop topics and /clock,
transient_local for /bench/damping and /diagnostics); topics the contract does not know get
reliable keep_all volatile. A recorder (``recorder`` node, ``ros2 bag record``) subscribed to the
replay therefore writes a bag with the same bytes and the same bag times as the original, and
its analysis gives the same metrics. (One transport detail: DDS pads a payload to a multiple of
4 bytes, so a message rclpy serialized to an odd length, e.g. some /diagnostics, comes back
with up to 3 zero bytes more; the contract's per-step layouts are already padded.)

Timing
------
Bag time is simulated time (the recorder stamps every message with its step, ``k / 4000`` s).
A message of bag time ``t`` is published at wall time ``t0 + (t - t_start) / rate``; ``t_start``
is the bag's first time plus ``start_offset``. Messages keep the bag's order (rosbags yields
them by bag time). ``rate: 0.0`` publishes as fast as possible, in the same order: the fast path
and the one to use for a bag-to-bag round trip.

What Python can keep up with: a HIL bag carries 11 per-step topics at 4 kHz (44 000 messages
per simulated second). Reading with rosbags and publishing raw bytes with rclpy costs 5 to 20 us
per message, so on the lab's 2-core VM (measured on a 5 s, 220 000-message HIL bag, other
jobs running):

* no subscriber: ``rate: 0.0`` plays 57 000 to 187 000 messages/s (1.3 to 4.3 x real time);
  ``rate: 1.0`` holds real time over the bag (1.000 x; under load a pass can fall up to
  0.5 s behind and catch up);
* the ``recorder`` subscribed: the recorder is the bottleneck, 0.3 to 1.0 x real time. A
  slower subscriber paces the replay through the reliable keep_all QoS: when a writer's
  history is full, publishing waits (the player retries; ``drain_timeout`` bounds a subscriber
  that stopped taking) instead of dropping.

``rate`` above what is achievable replays every message, late; the end-of-pass log line
reports the achieved rate (x real time, steps/s, messages/s) and how far behind schedule the
pass fell. A replay restricted to a few topics (``topics``) keeps real time easily (one topic
at 4 kHz is 4000 messages/s).

Parameters (all read-only, read at start)
-----------------------------------------
``bag`` (string)            the bag directory (rosbag2: metadata.yaml + .mcap or .db3)
``rate`` (double, 1.0)      replay speed factor on bag time; 0.0 = as fast as possible
``loop`` (bool, false)      replay again from the start (of ``start_offset``) until stopped
``start_offset`` (double)   seconds of bag time to skip at the start (each pass)
``topics`` (string[])       topics to replay; empty = every topic of the bag
``clock`` (bool, false)     publish /clock from the bag time (one message per distinct time,
                            before the messages of that time) when the bag has no /clock or
                            ``topics`` excludes it; a bag's own /clock is replayed as recorded
``wait_for_subscribers``    (int, 0) before starting, wait until every replayed topic (and
                            the synthesized /clock) has at least this many subscribers, so a
                            recorder started alongside catches step 0 (/diagnostics and
                            /parameter_events count too: leave them out with ``topics`` when
                            nothing subscribes to them)
``drain_timeout``           (double, 60.0) how long the player waits for a reliable subscriber that
                            stopped taking messages (history full), and at the end for every
                            message to be acknowledged, s

Exit codes (:class:`~rrsa_msgs_py.exit_codes.ExitCode`): 0 at the end of the bag (every message
acknowledged by the reliable subscribers), 1 (FAILED) when the subscribers stopped taking the
replay or did not acknowledge it within ``drain_timeout`` s, 2 (USAGE) for a bad parameter or an
unreadable bag, 130 (INTERRUPTED) on Ctrl-C / SIGTERM.

Every parameter is read-only, read once at start: no parameter change has a side effect, so the
node has no parameter callbacks.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterType
from rclpy.duration import Duration
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosbags.rosbag2 import Reader

from rrsa_hil.nodes.descriptors import read_only
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.backpressure import Backpressure, PublishStalled
from rrsa_msgs_py.exit_codes import ExitCode
from rrsa_msgs_py.lockstep import run_node
from rrsa_msgs_py.params import ParameterError

NODE_NAME = 'bag_player'
#: Wall time between two services of the executor (parameter services, ...) while playing, s.
SERVICE_PERIOD_S = 0.01
#: Settle time after the subscriber counts are reached (as the lockstep nodes do), s.
START_SETTLE_S = 0.3
#: Back-off while a writer's history is full (reliable keep_all, subscriber behind), s.
FULL_BACKOFF_S = 0.0005
_CLOCK_HEAD = b'\x00\x01\x00\x00'  # CDR little endian encapsulation
_CLOCK = struct.Struct('<iI')


class PlayerError(ParameterError):
    """A bad parameter or an unusable bag (:attr:`ExitCode.USAGE`, the message on stderr)."""


def clock_bytes(ns: int) -> bytes:
    """CDR bytes of a rosgraph_msgs/Clock at ``ns`` nanoseconds."""
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return _CLOCK_HEAD + _CLOCK.pack(sec, nsec)


class BagPlayer(Node):
    """Replays one bag; :meth:`run` plays it (and serves the node) until the end."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        T = ParameterType
        try:
            self.bag = str(
                self.declare_parameter(
                    'bag', '', read_only('bag directory to replay (rosbag2, MCAP or sqlite3)', T.PARAMETER_STRING)
                ).value
            )
            self.rate = float(
                self.declare_parameter(
                    'rate',
                    1.0,
                    read_only(
                        'replay speed on bag time (1.0 = original timing); 0.0 = as fast as possible', T.PARAMETER_DOUBLE, lo=0.0
                    ),
                ).value
            )
            self.loop = bool(
                self.declare_parameter(
                    'loop', False, read_only('replay again from the start at the end of the bag', T.PARAMETER_BOOL)
                ).value
            )
            self.start_offset = float(
                self.declare_parameter(
                    'start_offset', 0.0, read_only('bag time to skip at the start [s]', T.PARAMETER_DOUBLE, lo=0.0)
                ).value
            )
            topics = self.declare_parameter(
                'topics',
                Parameter.Type.STRING_ARRAY,
                read_only('topics to replay; empty = every topic of the bag', T.PARAMETER_STRING_ARRAY),
            ).value
            self.clock = bool(
                self.declare_parameter(
                    'clock',
                    False,
                    read_only(
                        'publish /clock from the bag time when the bag has no /clock or topics excludes it', T.PARAMETER_BOOL
                    ),
                ).value
            )
            self.wait_subs = int(
                self.declare_parameter(
                    'wait_for_subscribers',
                    0,
                    read_only(
                        'wait until every replayed topic has this many subscribers before starting', T.PARAMETER_INTEGER, ilo=0
                    ),
                ).value
            )
            self.drain_timeout = float(
                self.declare_parameter(
                    'drain_timeout',
                    60.0,
                    read_only(
                        'longest wait for a reliable subscriber that stopped taking messages, '
                        'and at the end for every message to be acknowledged [s]',
                        T.PARAMETER_DOUBLE,
                        lo=0.0,
                    ),
                ).value
            )
        except InvalidParameterTypeException as exc:
            raise PlayerError(f'{NODE_NAME}: {exc} (doubles need a decimal point, e.g. rate:=0.0)') from None
        except InvalidParameterValueException as exc:
            raise PlayerError(f'{NODE_NAME}: {exc}') from None
        self.selected = [str(t) for t in (topics or []) if str(t)]
        for name, value in (('rate', self.rate), ('start_offset', self.start_offset), ('drain_timeout', self.drain_timeout)):
            if not math.isfinite(value) or value < 0.0:
                raise PlayerError(f'{NODE_NAME}.{name} must be finite and >= 0, got {value}')
        self.reader = self._open(self.bag)
        by_topic: dict[str, list[Any]] = {}
        for conn in self.reader.connections:
            by_topic.setdefault(conn.topic, []).append(conn)
        missing = [t for t in self.selected if t not in by_topic]
        if missing:
            self.reader.close()
            raise PlayerError(
                f'{NODE_NAME}.topics: {", ".join(missing)} not in {self.bag} (its topics: {", ".join(sorted(by_topic))})'
            )
        names = self.selected or list(by_topic)
        self.connections = [c for t in names for c in by_topic[t]]
        self.pubs: dict[str, Any] = {}
        #: connection id -> (publish, topic)
        self._send: dict[int, tuple[Callable[[bytes], None], str]] = {}
        for conn in self.connections:
            pub = self.pubs.get(conn.topic)
            if pub is None:
                pub = self.pubs[conn.topic] = self._publisher(conn.topic, conn.msgtype)
            self._send[conn.id] = (pub.publish, conn.topic)
        self.pub_clock = None
        if self.clock and C.TOPIC_CLOCK not in self.pubs:
            self.pub_clock = self._publisher(C.TOPIC_CLOCK, C.T_CLOCK)
        self.t_first = int(self.reader.start_time)
        self.t_start = self.t_first + int(round(self.start_offset * 1e9))
        if self.reader.message_count and self.t_start >= int(self.reader.end_time):
            self.reader.close()
            raise PlayerError(
                f'{NODE_NAME}.start_offset: {self.start_offset:g} s is past the end of the bag '
                f'({self.reader.duration / 1e9:g} s of bag time)'
            )
        self.executor_: SingleThreadedExecutor | None = None
        #: Publishes wait while a writer's history is full (a reliable subscriber behind), serving the node.
        self.backpressure = Backpressure(self.drain_timeout, backoff_s=FULL_BACKOFF_S, serve=self.serve, context=self.context)
        self.get_logger().info(
            f'{self.bag}: replaying {len(self.pubs)} of {len(by_topic)} topics '
            f'({sum(c.msgcount for c in self.connections)} messages, {self.reader.duration / 1e9:.4f} s of bag time); '
            f'rate {self.rate:g}'
            f'{" (as fast as possible)" if self.rate == 0 else ""}, start_offset {self.start_offset:g} s'
            f'{", loop" if self.loop else ""}{", /clock from bag time" if self.pub_clock else ""}'
        )

    # --------------------------------------------------------------------------------- setup
    @staticmethod
    def _open(bag: str) -> Reader:
        if not bag:
            raise PlayerError(f'{NODE_NAME}.bag is required (the bag directory to replay)')
        path = Path(bag)
        if path.is_file() and path.suffix in ('.mcap', '.db3'):
            path = path.parent
        if not (path / 'metadata.yaml').is_file():
            raise PlayerError(f'{NODE_NAME}.bag: no rosbag2 bag at {bag} (no metadata.yaml)')
        try:
            reader = Reader(path)
            reader.open()
        except Exception as exc:  # noqa: BLE001 - any reader failure is a bad bag
            raise PlayerError(f'{NODE_NAME}.bag: cannot read {bag}: {exc}') from None
        return reader

    def _publisher(self, topic: str, type_name: str) -> Any:
        spec = C.TOPIC_BY_NAME.get(topic)
        qos = C.qos_profile(spec.qos_spec if spec is not None and spec.type_name == type_name else C.QOS_LOOP)
        try:
            cls = C.msg_class(type_name)
        except (ImportError, AttributeError, ValueError) as exc:
            raise PlayerError(f'{NODE_NAME}: no message package for {type_name} ({topic}): {exc}') from None
        return self.create_publisher(cls, topic, qos)

    # ------------------------------------------------------------------------------ playing
    def serve(self, timeout: float = 0.0) -> None:
        """Serve the node's services and timers once."""
        if self.executor_ is not None:
            self.executor_.spin_once(timeout_sec=timeout)
        elif timeout > 0:
            time.sleep(timeout)

    def wait_for_subscribers(self) -> None:
        """Block until every publisher has ``wait_for_subscribers`` subscribers, then settle."""
        if self.wait_subs <= 0:
            return
        pubs = dict(self.pubs)
        if self.pub_clock is not None:
            pubs[C.TOPIC_CLOCK] = self.pub_clock
        t0 = last_log = time.monotonic()
        while True:
            short = [t for t, p in pubs.items() if p.get_subscription_count() < self.wait_subs]
            if not short:
                break
            now = time.monotonic()
            if now - last_log > 5.0:
                last_log = now
                self.get_logger().info(f'waiting {now - t0:.0f} s for {self.wait_subs} subscriber(s) on {", ".join(short)}')
            self.serve(0.02)
        settle = time.monotonic() + START_SETTLE_S
        while time.monotonic() < settle:
            self.serve(0.02)

    def _messages(self) -> Iterator[tuple[int, int, bytes]]:
        for conn, t, raw in self.reader.messages(connections=self.connections, start=self.t_start):
            yield conn.id, t, raw if isinstance(raw, bytes) else bytes(raw)

    def play_once(self) -> tuple[int, float, float, float]:
        """One pass over the bag: (messages, bag seconds, wall seconds, worst lag s)."""
        rate = self.rate
        send_of = self._send
        publish = self.backpressure.publish
        clock_send = self.pub_clock.publish if self.pub_clock is not None else None
        monotonic = time.monotonic
        t0 = monotonic()
        last_service = t0
        last_t: int | None = None
        n = 0
        lag = 0.0
        t_start = self.t_start
        for cid, t, buf in self._messages():
            if t != last_t:
                now = monotonic()
                if rate > 0.0:
                    due = t0 + (t - t_start) / (rate * 1e9)
                    while now < due:
                        if due - now > SERVICE_PERIOD_S:
                            self.serve(SERVICE_PERIOD_S)
                            last_service = monotonic()
                        else:
                            time.sleep(due - now)
                        now = monotonic()
                    lag = max(lag, now - due)
                if now - last_service > SERVICE_PERIOD_S:
                    self.serve()
                    last_service = now
                if clock_send is not None:
                    publish(clock_send, clock_bytes(t), C.TOPIC_CLOCK)
                last_t = t
            send, topic = send_of[cid]
            publish(send, buf, topic)
            n += 1
        wall = monotonic() - t0
        span = 0.0 if last_t is None else (last_t - t_start) / 1e9
        return n, span, wall, lag

    def drain(self) -> bool:
        """Wait until the reliable subscribers acknowledged everything (``drain_timeout``)."""
        pubs = list(self.pubs.values()) + ([self.pub_clock] if self.pub_clock is not None else [])
        deadline = time.monotonic() + self.drain_timeout
        for pub in pubs:
            while not pub.wait_for_all_acked(Duration(seconds=0.1)):
                self.serve()
                if time.monotonic() > deadline:
                    self.get_logger().error(
                        f'{pub.topic_name}: subscribers did not acknowledge the replay within {self.drain_timeout:g} s'
                    )
                    return False
        return True

    def run(self) -> ExitCode:
        """Spin: wait for subscribers, play (loop: forever), drain; the exit code."""
        self.executor_ = SingleThreadedExecutor(context=self.context)
        self.executor_.add_node(self)
        self.wait_for_subscribers()
        passes = 0
        while rclpy.ok(context=self.context):
            passes += 1
            try:
                n, span, wall, lag = self.play_once()
            except PublishStalled as exc:
                self.get_logger().error(str(exc))
                return ExitCode.FAILED
            steps = span * C.STEP_HZ + 1 if n else 0
            speed = span / wall if wall > 0 else math.inf
            msg = (
                f'pass {passes}: {n} messages, {span:.4f} s of bag time in {wall:.3f} s wall: '
                f'{speed:.3f} x real time ({steps / wall if wall > 0 else math.inf:.0f} steps/s, '
                f'{n / wall if wall > 0 else math.inf:.0f} messages/s)'
            )
            if self.rate > 0 and lag > 0.05:
                msg += f'; up to {lag:.2f} s behind the schedule of rate {self.rate:g}'
            if self.backpressure.waits:
                msg += f'; {self.backpressure.waits} publishes waited for a subscriber (history full)'
            self.get_logger().info(msg)
            if not self.loop or n == 0:
                break
        if not self.drain():
            return ExitCode.FAILED
        self.get_logger().info('end of bag')
        return ExitCode.OK

    def destroy_node(self) -> None:
        reader = getattr(self, 'reader', None)
        if reader is not None:
            reader.close()
        if self.executor_ is not None:
            self.executor_.shutdown(timeout_sec=0.0)
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    run_node(BagPlayer, args, spin=BagPlayer.run, interrupted=ExitCode.INTERRUPTED)


if __name__ == '__main__':
    main()
