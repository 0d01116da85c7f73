"""bench_io node: the real bench (or ``rrsa bench-emulator``) in bench_plant's place, over the bench
link (:mod:`.benchlink`, UDP), as a managed (lifecycle) node.

Topics as bench_plant's: it subscribes /kollmorgen/current and publishes /rrsa/measured (theta_out,
omega_out, torque = tau_gb kT i_rrsa from the MPPM's current), /bench/load_cell, /rrsa/current,
/bench/damping; and, per step, /bench/link (round trip, misses, bench status).

Lifecycle (the standard services: ``ros2 lifecycle get|set /bench_io ...``):

* configure: open the socket, version handshake with the bench (FAILURE, the cause logged, when it
  does not answer or speaks another version); the link runs from here on, drive disabled;
* activate: the commands carry the enable bit (the drive is enabled only while active);
* deactivate: zero current and the enable bit cleared at once and in every period after; the
  measurements keep flowing (the run goes on with the drive disabled), activate resumes;
* cleanup / shutdown: drive disabled, the link stopped, the socket closed.

The link's I/O runs on its own thread (:class:`~.bench_io.BenchLink`: deadlines, held values,
refused datagrams); the executor thread only forwards each step's current. A trip (``miss_limit``
consecutive misses) commands zero current, reports the cause on /diagnostics (``trip_cause``) and
deactivates the node.
"""

from __future__ import annotations

import contextlib
import json
import math
import sys
import threading
import time
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy_impl
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter

from rrsa_msgs_py import contract as C
from rrsa_msgs_py.exit_codes import ExitCode
from rrsa_msgs_py.lockstep import descriptor
from rrsa_msgs_py.params import ParameterError

from . import benchlink as bl
from .bench import BenchParams
from .bench_io import INTERLOCK_PARAMS, BenchIoError, BenchIoParams, BenchLink, Counters, StepOut
from .interlock import Interlock

RCLError = _rclpy_impl.RCLError

#: Step 0 waits this long after its subscribers are there (endpoint matching completes after discovery).
START_SETTLE_S = 0.3
DIAG_PERIOD_S = 1.0
#: A complete run leaves this long after its last step.
DONE_LINGER_S = 1.0


class BenchIoNode(LifecycleNode):
    def __init__(self) -> None:
        super().__init__(C.NODE_BENCH_IO)
        for name, (_, pspec) in BenchIoParams.specs().items():
            typ = type(getattr(BenchIoParams(), name)).__name__
            self.declare_parameter(name, getattr(BenchIoParams(), name), descriptor(name, typ, pspec))
        ro = ParameterDescriptor(read_only=True, description=f'run length [s]; round(duration * {C.STEP_HZ}) + 1 steps')
        self.duration = float(self.declare_parameter('duration', 30.0, ro).value)
        self.n_steps = int(round(self.duration * C.STEP_HZ)) + 1
        # A parameter file of the run names the bench's other parameters; only these matter here.
        self.rrsa_kt = float(self.declare_parameter('rrsa_kt', BenchParams().rrsa_kt, ParameterDescriptor(read_only=True)).value)
        self.gearbox = float(
            self.declare_parameter('gearbox_ratio', BenchParams().gearbox_ratio, ParameterDescriptor(read_only=True)).value
        )
        self.params = BenchIoParams(**{n: self.get_parameter(n).value for n in BenchIoParams.specs()})
        # bench_plant's interlocks, with its thresholds (the run passes bench_plant's values): they guard
        # the real bench too, on the measured rotation and load cell, before a command goes out.
        base = BenchParams()
        lock = {n: getattr(base, n) for n in INTERLOCK_PARAMS}
        for n in INTERLOCK_PARAMS:
            lock[n] = self.declare_parameter(n, lock[n], ParameterDescriptor(read_only=True)).value
        self.interlock = Interlock(base.replace(**lock), C.DT)
        self.refs: dict[int, float] = {}
        self.meas: dict[int, tuple[float, float]] = {}
        self.add_on_set_parameters_callback(self._on_set)
        self.link: BenchLink | None = None
        self.counters: Counters | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.active = False
        self.started = False
        self.finished = False
        self.trip: str | None = None
        self._trip_handled = False
        self.exit_code: int | None = None
        self._gate_since: float | None = None
        self.gate_open = False
        self._done_at: float | None = None
        self.last_step = -1
        self.cmd_step = -1
        self.rtts: list[float] = []
        self._last_status = 0
        self.refused_cmds: dict[str, int] = {}
        self.damping = self.params.damping
        pubs = {}
        for topic in (C.TOPIC_MEASURED, C.TOPIC_LOAD_CELL, C.TOPIC_RRSA_CURRENT, C.TOPIC_BENCH_LINK, C.TOPIC_DAMPING):
            spec = C.topic(topic)
            pubs[topic] = self.create_publisher(spec.msg_class, topic, C.qos_profile(spec.qos_spec))
        self.pubs = pubs
        self.enc = {t: C.CODECS[t].encode for t in pubs if t != C.TOPIC_DAMPING}
        spec = C.topic(C.TOPIC_DIAGNOSTICS)
        self.pub_diag = self.create_publisher(spec.msg_class, C.TOPIC_DIAGNOSTICS, C.qos_profile(spec.qos_spec))
        # bench_plant's interlock input (the quarter car's start gate counts this subscriber too); before
        # /kollmorgen/current, so that the executor takes reference k first when both are waiting.
        ref = C.topic(C.TOPIC_REFERENCE)
        self.ref_step = -1
        self._last_ref = 0.0
        self.create_subscription(ref.msg_class, ref.name, self._on_reference, C.qos_profile(ref.qos_spec), raw=True)
        spec = C.topic(C.TOPIC_KOLLMORGEN_CURRENT)
        self._dec = C.CODECS[C.TOPIC_KOLLMORGEN_CURRENT].decode
        self._dec_ref = C.CODECS[C.TOPIC_REFERENCE].decode
        self.create_subscription(
            spec.msg_class, C.TOPIC_KOLLMORGEN_CURRENT, self._on_current, C.qos_profile(spec.qos_spec), raw=True
        )
        # Wall clock: with use_sim_time the node's clock would wait for /clock, which starts with the run.
        self.create_timer(0.01, self._supervise, clock=rclpy.clock.Clock())
        self._last_diag = 0.0

    # ------------------------------------------------------------------------ parameters
    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        changes = {p.name: p.value for p in params if p.name in BenchIoParams.specs()}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            new = self.params.replace(**changes)
        except (ParameterError, TypeError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.params = new
        # The next command carries it; the bench applies it from its next tick (as bench_plant, one step on).
        self.damping = new.damping
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------------ lifecycle
    def _LifecycleNodeMixin__on_change_state(self, req: Any, resp: Any) -> Any:
        # rclpy lets the state machine's error on a transition invalid in the current state (activate
        # while unconfigured) escape the service callback, which ends the node; rclcpp answers
        # success = false, and so does this.
        try:
            return super()._LifecycleNodeMixin__on_change_state(req, resp)  # type: ignore[misc]
        except RCLError as exc:
            self.get_logger().warning(f'transition {req.transition.id} {req.transition.label!r} refused: {exc}')
            resp.success = False
            return resp

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        link = BenchLink(self.params)
        try:
            link.open()
            ack = link.handshake()
        except BenchIoError as exc:
            link.close()
            self.get_logger().error(f'configure failed: {exc}')
            self.publish_diagnostics(2, f'configure failed: {exc}')
            return TransitionCallbackReturn.FAILURE
        self.link = link
        self.counters = link.counters
        emulated = ' (emulator)' if ack.status & bl.Status.EMULATED else ''
        self.get_logger().info(
            f'bench at {link.name}{emulated}: protocol {bl.VERSION}, period {ack.period_ns / 1e3:g} us of wall-clock time'
        )
        self._stop.clear()
        self._thread = threading.Thread(target=self._io_loop, name='bench_io link', daemon=True)
        self._thread.start()
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.trip is not None:
            self.get_logger().error(f'not activated: the link tripped ({self.trip}); cleanup and configure again')
            return TransitionCallbackReturn.FAILURE
        self.active = True
        self.get_logger().info(f'active: drive enabled (after step {self.cmd_step})')
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._disable()
        self.get_logger().info(f'inactive: zero current, drive disabled (after step {self.cmd_step})')
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._close()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._close()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._close()
        return TransitionCallbackReturn.SUCCESS

    def _disable(self) -> None:
        self.active = False
        link = self.link
        if link is not None:
            link.disable(self.damping)

    def _close(self) -> None:
        self._disable()
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self.link is not None:
            self._last_status = self.link.bench_status
            self.link.close()
            self.link = None

    # ------------------------------------------------------------------------ the loop
    def _on_current(self, buf: bytes) -> None:
        link = self.link
        if link is None or not self.started or self.finished:
            return
        try:
            k, current, request, _target, *_ = self._dec(buf)
        except ValueError:
            self._refuse_cmd('layout or stamp')
            return
        if not math.isfinite(current):
            self._refuse_cmd('non-finite value')
            return
        if k <= self.cmd_step or k > self.last_step:
            self._refuse_cmd('not the next step')
            return
        # Reference k comes from another publisher: it may be taken after current k (then the newest).
        theta_ref = self.refs.pop(k, self._last_ref)
        theta_out, load_cell = self.meas.pop(k, (0.0, 0.0))
        trip = self.interlock.check(k, current, request, theta_ref, theta_out, load_cell)
        if trip is not None and self.trip is None:
            self._trip(trip.message)
        with self._lock:
            self.cmd_step = k
            link.command(k, current, self.damping, self.active and self.trip is None)
        if k == 0:
            # Step 0 moved to the newest tick while the graph started (hold frames): this is where it is.
            self.get_logger().info(f'the graph answered step 0: step k is bench tick {link.n0} + k')

    def _on_reference(self, buf: bytes) -> None:
        try:
            k, theta_ref, *_ = self._dec_ref(buf)
        except ValueError:
            self._refuse_cmd('reference layout or stamp')
            return
        self.ref_step = int(k)
        self._last_ref = float(theta_ref)
        self.refs[int(k)] = float(theta_ref)
        self.refs.pop(int(k) - 64, None)

    def _refuse_cmd(self, reason: str) -> None:
        self.refused_cmds[reason] = self.refused_cmds.get(reason, 0) + 1

    def _io_loop(self) -> None:
        # The context may go away under the thread (Ctrl-C: rclpy shuts it down first); _close() follows.
        with contextlib.suppress(RCLError):
            self._io_steps()

    def _io_steps(self) -> None:
        link = self.link
        if link is None:
            return
        while not self._stop.is_set():
            if not self.started:
                if self.active and self.gate_open:
                    out = link.start()
                    if out is not None:
                        self._publish_damping(0)
                        self._publish(out)
                        self.started = True
                        self.get_logger().info(f'run of {self.n_steps} steps: starting at bench tick {link.n0}')
                    continue
                link.idle(self.active, self.damping)
                continue
            if self.finished or self.trip is not None:
                link.idle(False, self.damping)
                continue
            if self.cmd_step < 0:
                # The graph has not answered step 0 yet (its nodes pass their start gates one by one).
                with self._lock:
                    if self.cmd_step < 0:
                        link.hold_start(self.active, self.damping, timeout=0.0)
                if self.cmd_step < 0:
                    time.sleep(0.0002)
                continue
            for out in link.next_step():
                self._publish(out)
                if out.trip is not None:
                    self._trip(out.trip)
                    break
                if out.step >= self.n_steps - 1:
                    self.finished = True
                    self._done_at = time.monotonic()
                    # The command of the last step is not applied: the run ends there, as the engine's.
                    link.disable(self.damping)
                    break

    def _publish(self, o: StepOut) -> None:
        m, k = o.m, o.step
        # Before publishing: the graph's answer (on the executor thread) may come back at once.
        self.last_step = k
        # The link's record first: the recorder closes the bag once the per-step topics are complete.
        rtt = o.round_trip if math.isfinite(o.round_trip) else -1.0
        if rtt >= 0:
            self.rtts.append(rtt)
        self.pubs[C.TOPIC_BENCH_LINK].publish(
            self.enc[C.TOPIC_BENCH_LINK](k, round_trip=rtt, misses=float(o.misses), status=float(o.status))
        )
        self.meas[k] = (m.theta_out, m.load_cell)
        self.meas.pop(k - 64, None)
        torque = self.gearbox * self.rrsa_kt * m.rrsa_current
        self.pubs[C.TOPIC_MEASURED].publish(
            self.enc[C.TOPIC_MEASURED](k, theta_out=m.theta_out, omega_out=m.omega_out, torque=torque)
        )
        self.pubs[C.TOPIC_LOAD_CELL].publish(self.enc[C.TOPIC_LOAD_CELL](k, load_cell=m.load_cell))
        self.pubs[C.TOPIC_RRSA_CURRENT].publish(self.enc[C.TOPIC_RRSA_CURRENT](k, current=m.rrsa_current))

    def _publish_damping(self, k: int) -> None:
        d = self.damping
        self.pubs[C.TOPIC_DAMPING].publish(C.CODECS[C.TOPIC_DAMPING].encode(k, damping=d, step=float(k), previous=d))

    def _trip(self, cause: str) -> None:
        self.trip = cause
        self._disable()
        self.get_logger().error(f'TRIP: {cause}; zero current commanded, deactivating')

    def _supervise(self) -> None:
        now = time.monotonic()
        if not self.gate_open:
            p = self.params
            ok = (
                self.pubs[C.TOPIC_MEASURED].get_subscription_count() >= p.measured_subscribers
                and self.pubs[C.TOPIC_LOAD_CELL].get_subscription_count() >= p.load_cell_subscribers
            )
            if not ok:
                self._gate_since = None
            elif self._gate_since is None:
                self._gate_since = now
            elif now - self._gate_since >= START_SETTLE_S:
                self.gate_open = True
        if self.trip is not None and not self._trip_handled:
            self._trip_handled = True
            self.publish_diagnostics(2, f'TRIP: {self.trip}')
            if self._state_machine.current_state[1] == 'active':
                self.trigger_deactivate()
            if self.params.exit_on_trip:
                self.exit_code = ExitCode.TRIPPED
        if self.finished and self._done_at is not None and now - self._done_at >= DONE_LINGER_S:
            self.publish_diagnostics()
            if self.params.exit_when_done and self.exit_code is None:
                self.get_logger().info(f'run complete ({self.n_steps} steps): leaving')
                self.flush_outputs()
                self.exit_code = ExitCode.OK
        if now - self._last_diag > DIAG_PERIOD_S:
            self._last_diag = now
            self.publish_diagnostics()

    def flush_outputs(self, timeout: float = 5.0) -> None:
        """Wait (``timeout`` s at most in all) until the subscribers (the recorder) hold every sample."""
        end = time.monotonic() + timeout
        for pub in [*self.pubs.values(), self.pub_diag]:
            left = end - time.monotonic()
            if left <= 0:
                return
            try:
                pub.wait_for_all_acked(Duration(seconds=left))
            except RCLError:
                return

    # ------------------------------------------------------------------------ report
    def summary(self) -> dict[str, Any]:
        link = self.link
        c = self.counters
        rtts = sorted(self.rtts)

        def pct(q: float) -> float:
            return rtts[min(len(rtts) - 1, int(q * len(rtts)))] * 1e6 if rtts else -1.0

        return {
            'state': self._state_machine.current_state[1],
            'bench': self.params.bench,
            'step': self.last_step,
            'steps': self.n_steps,
            'misses': c.misses if c else 0,
            'stale_commands': c.stale if c else 0,
            'refused': dict(c.refused) if c else {},
            'refused_commands': dict(self.refused_cmds),
            'round_trip_p50_us': round(pct(0.5), 1),
            'round_trip_p99_us': round(pct(0.99), 1),
            'bench_status': link.bench_status if link is not None else self._last_status,
        }

    def publish_diagnostics(self, level: int | None = None, message: str | None = None) -> None:
        s = self.summary()
        lvl, msg = 0, 'running' if self.started and not self.finished else ('done' if self.finished else 'waiting to start')
        if s['misses'] or s['refused'] or s['refused_commands']:
            lvl, msg = 1, f'{msg}; {s["misses"]} missed deadlines, {sum(s["refused"].values())} datagrams refused'
        if self.trip is not None:
            lvl, msg = 2, f'TRIP: {self.trip}'
        if level is not None:
            lvl, msg = level, message or msg
        values = {k: str(v) for k, v in s.items() if k not in ('refused', 'refused_commands')}
        for reason, n in s['refused'].items():
            values[f'refused datagrams ({reason})'] = str(n)
        for reason, n in s['refused_commands'].items():
            values[f'refused {C.TOPIC_KOLLMORGEN_CURRENT} ({reason})'] = str(n)
        if self.trip is not None:
            values.update(trip_cause=self.trip, trip_step=str(self.last_step), trip_time_s=repr(self.last_step * C.DT))
        st = C.diagnostic_status(self.get_name(), msg, lvl, self.get_name(), values)
        self.pub_diag.publish(C.diagnostic_array(max(0, min(self.last_step, self.n_steps - 1)), [st]))


def main(args: list[str] | None = None) -> None:
    rclpy.init(args=args)
    node: BenchIoNode | None = None
    code = 0
    try:
        node = BenchIoNode()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while rclpy.ok() and node.exit_code is None:
            executor.spin_once(timeout_sec=0.05)
        code = int(node.exit_code or 0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ParameterError as exc:
        sys.stderr.write(f'bench_io: error: {exc}\n')
        code = 2
    finally:
        if node is not None:
            node._close()
            sys.stderr.write(f'bench_io: {json.dumps(node.summary())}\n')
            node.destroy_node()
        rclpy.try_shutdown()
    sys.exit(code)
