"""rclpy round-trip latency between two processes on this machine (publish -> echo -> receive).

``measure_roundtrip_us(n)`` starts an echo process (``python -m rrsa_hil.tools.roundtrip --echo``)
on the same ROS_DOMAIN_ID (localhost discovery only), sends ``n`` pings carrying a contract
``/rrsa/measured``-like JointState, waits for each pong before the next ping (what a lockstep
step costs at least) and reports median / p90 in microseconds for several ways of running the
loop in rclpy; the same method runs on both sides. ``python -m rrsa_hil.tools.roundtrip [-n N]``
prints the result as JSON.

Methods
-------
``spin_once``       ``rclpy.spin_once(node)``: the global executor, typed messages.
``executor``        a dedicated ``SingleThreadedExecutor.spin_once(timeout_sec)``, typed.
``executor_raw``    the same with ``raw=True`` subscriptions and ``publish(bytes)``; payloads
                    decoded / encoded with the contract's fixed-layout CDR codecs.
``events_raw``      ``rclpy.experimental.EventsExecutor.spin_once`` (C++ event queue), raw.
``waitset``         no executor: one ``_rclpy.WaitSet`` built once around the subscription,
                    ``wait`` then ``take_message`` directly, typed messages.
``waitset_raw``     the same with raw bytes + contract codecs.
``waitset_raw_srv`` ``waitset_raw`` with the node's parameter services in the same wait set,
                    served by ``executor.spin_once(0)`` when one is ready (the lockstep pattern).
``poll_raw``        (only on request) non-blocking ``take_message`` in a busy loop: burns a
                    core per process, not for a 7-process graph on a small machine.

Findings (this machine: 2 cores shared with the lead's 7-process graph runs, Fast DDS /
rmw_fastrtps_cpp of the Jazzy wheels, Python 3.11; n = 2000 after 200 warm-up, three runs,
round trip = 2 hops; absolute values are noisy under load, the ranking was stable):

================  ================  =========  ==========
method            median (us)       p90 (us)   min (us)
================  ================  =========  ==========
spin_once         660 - 840         880-3000   295-415
executor          390 - 700         640-1000   255-405
executor_raw      370 - 630         800-1200   165-200
waitset           300 - 350         360-470    200-220
waitset_raw       185 - 220         220-280    115-135
waitset_raw_srv   175 - 245         260-295    105-135
poll_raw          145 - 195         220-8000   75-135
================  ================  =========  ==========

* The executor is the cost, not DDS: every ``spin_once`` rebuilds its wait set from all the
  node's entities (6 parameter services, guard conditions, ...) and runs the callback through
  a task; that is ~100-200 us per hop here. ``raw=True`` barely helps *inside* an executor.
* A wait set built once and ``take_message`` directly halves the round trip; with raw bytes
  and the contract codecs (1-1.5 us to encode or decode, against ~14 us to build + serialize
  and ~20 us to deserialize + read a JointState in rclpy) it is ~2.5x faster than the executor.
* ``waitset_raw_srv`` is the recommended lockstep loop: the node's parameter services go into
  the same wait set (no measurable cost) and, when one is ready, ``executor.spin_once(0)``
  serves it, so ``ros2 param set`` / ``rrsa param set`` keep working mid-run (checked).
* Busy polling (``poll_raw``) wins the median only when a core is free; under contention its
  p90 explodes (milliseconds), so it is a bad idea with 7 processes on 2 cores.
* Transport / publication mode barely matter: SHM (default with UDPv4) ~ SHM-only ~ UDPv4
  (+20 %); ``RMW_FASTRTPS_PUBLICATION_MODE=ASYNCHRONOUS`` is worse (p90 x3).
* So one DDS hop costs ~90-110 us here at best: a lockstep step that needs four sequential
  hops (quarter_car -> compensator -> bench_plant -> quarter_car + the step release) costs
  ~0.4 ms, i.e. a real-time factor near 0.6 at 4 kHz before any computation.
* Measured 2026-12-15 (quiet machine, n = 2000): ``events_raw`` (``rclpy.experimental.EventsExecutor``)
  between two processes 305 us median (p90 401) against ``waitset_raw`` 149 (194) and ``executor_raw``
  193 (284). Inside one process (``--inprocess``, two nodes of one context; what composition costs):
  ``waitset_raw`` 28 us (p90 35, 31 us of CPU), ``events_raw`` 31 (32, 33), ``executor_raw`` 249
  (304, 281). The wait-set loop stays the lockstep's default; ``RRSA_EXECUTOR=events`` selects the
  other (the graph ran slower with it in both modes: README "Speed").
* Discovery of a new participant on localhost takes 0-2.5 s (uniform-looking; Fast DDS's
  periodic announcements), so tools and tests should wait on matching, never sleep a fixed time.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from contextlib import ExitStack
from types import FrameType
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState

from rrsa_hil.graph.domain import held_domain
from rrsa_hil.graph.processes import die_with_parent
from rrsa_msgs_py import contract as C

PING = '/rrsa_roundtrip/ping'
PONG = '/rrsa_roundtrip/pong'
METHODS = ('spin_once', 'executor', 'executor_raw', 'events_raw', 'waitset', 'waitset_raw', 'waitset_raw_srv')
ALL_METHODS = METHODS + ('poll_raw',)
_TYPED = ('spin_once', 'executor', 'waitset')


def _values(k: int) -> tuple[float, float, float]:
    return k * 1e-4, 0.5, -1.25


class _Endpoint:
    """One side: a node with a publisher on ``out_topic`` and a subscription on ``in_topic``."""

    def __init__(self, name: str, method: str, in_topic: str, out_topic: str, domain_id: int) -> None:
        if method not in ALL_METHODS:
            raise ValueError(f'unknown method {method!r}; one of {ALL_METHODS}')
        self.method = method
        self.raw = method not in _TYPED
        self.codec = C.CODECS[C.TOPIC_MEASURED]
        # rclpy.spin_once uses the global executor, bound to the default context.
        self.context = rclpy.get_default_context() if method == 'spin_once' else Context()
        rclpy.init(args=[], context=self.context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(
            name, context=self.context, enable_rosout=False, start_parameter_services=method == 'waitset_raw_srv'
        )
        qos = C.qos_profile('loop')
        self.inbox: list[Any] = []
        self.pub = self.node.create_publisher(JointState, out_topic, qos)
        self.sub = self.node.create_subscription(JointState, in_topic, self.inbox.append, qos, raw=self.raw)
        self.executor: Executor | None = None
        if method in ('executor', 'executor_raw', 'waitset_raw_srv'):
            self.executor = SingleThreadedExecutor(context=self.context)
            self.executor.add_node(self.node)
        elif method == 'events_raw':
            self.executor = EventsExecutor(context=self.context)
            self.executor.add_node(self.node)
        self.waitset = None
        self.services = [srv.handle for srv in self.node.services] if method == 'waitset_raw_srv' else []
        if method.startswith('waitset'):
            self.waitset = _rclpy.WaitSet(1, 0, 0, 0, len(self.services), 0, self.context.handle)
        self._take = self.sub.handle.take_message
        self._msg_type = JointState

    def receive(self, timeout_s: float) -> Any | None:
        """The next message (raw bytes or a JointState), or None after ``timeout_s``."""
        m = self.method
        if m == 'spin_once':
            if not self.inbox:
                rclpy.spin_once(self.node, timeout_sec=timeout_s)
        elif self.waitset is not None:
            ws = self.waitset
            got = self._take(self._msg_type, self.raw)
            if got is None:
                ws.clear_entities()
                ws.add_subscription(self.sub.handle)
                for h in self.services:
                    ws.add_service(h)
                ws.wait(int(timeout_s * 1e9))
                got = self._take(self._msg_type, self.raw)
                if got is None and self.services and self.executor is not None:
                    # Not our loop topic: a parameter request (or a timeout); let rclpy serve it.
                    self.executor.spin_once(timeout_sec=0.0)
            if got is not None:
                self.inbox.append(got[0])
        elif self.executor is not None:
            if not self.inbox:
                self.executor.spin_once(timeout_sec=timeout_s)
        else:  # poll_raw
            deadline = time.perf_counter() + timeout_s
            while True:
                got = self._take(self._msg_type, True)
                if got is not None:
                    self.inbox.append(got[0])
                    break
                if time.perf_counter() > deadline:
                    break
        return self.inbox.pop(0) if self.inbox else None

    def send(self, k: int, theta: float, omega: float, torque: float) -> None:
        if self.raw:
            self.pub.publish(self.codec.encode_values(k, theta, omega, torque))
        else:
            self.pub.publish(C.rrsa_state(k, theta, omega, torque))

    def decode(self, msg: Any) -> tuple[int, float, float, float]:
        if self.raw:
            return self.codec.decode(msg)
        return C.read_rrsa_state(msg)

    def close(self) -> None:
        try:
            if self.executor is not None:
                self.executor.shutdown(timeout_sec=0.5)
            self.node.destroy_node()
        finally:
            self.context.try_shutdown()


def _domain(domain_id: int | None) -> int | None:
    """``domain_id``, else ``$ROS_DOMAIN_ID``, else None (a free one is to be held)."""
    if domain_id is not None:
        return int(domain_id)
    env = os.environ.get('ROS_DOMAIN_ID')
    return int(env) if env else None


def _stop(signum: int, frame: FrameType | None) -> None:
    """SIGTERM handler of the echo process: leave its loop as Ctrl-C does."""
    raise KeyboardInterrupt


def echo_main(method: str, domain_id: int, idle_timeout: float = 30.0) -> int:
    """Echo side: every ping (decoded, then re-encoded) straight back as a pong."""
    signal.signal(signal.SIGTERM, _stop)
    ep = _Endpoint(f'rrsa_roundtrip_echo_{os.getpid()}', method, PING, PONG, domain_id)
    parent = os.getppid()
    print('READY', flush=True)
    idle = 0.0
    try:
        while idle < idle_timeout:
            msg = ep.receive(0.5)
            if msg is None:
                idle += 0.5
                if os.getppid() != parent:
                    break
                continue
            idle = 0.0
            if ep.raw:
                ep.send(*ep.codec.decode(msg))
            else:
                ep.pub.publish(msg)
    except KeyboardInterrupt:
        pass
    finally:
        ep.close()
    return 0


def _stats(samples_ns: list[int]) -> dict[str, float]:
    us = sorted(s / 1000.0 for s in samples_ns)
    n = len(us)
    return {
        'median_us': round(statistics.median(us), 1),
        'p90_us': round(us[min(n - 1, int(0.9 * n))], 1),
        'mean_us': round(statistics.fmean(us), 1),
        'min_us': round(us[0], 1),
        'max_us': round(us[-1], 1),
        'n': n,
    }


def _measure_one(method: str, n: int, warmup: int, domain_id: int, timeout_s: float) -> dict[str, Any]:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    child = subprocess.Popen(
        [sys.executable, '-m', 'rrsa_hil.tools.roundtrip', '--echo', '--method', method],
        env=env,
        stdout=subprocess.PIPE,
        text=True,
        preexec_fn=die_with_parent(),  # the peer ends with the bench however it ends
    )
    ep = None
    try:
        line = child.stdout.readline() if child.stdout else ''
        if 'READY' not in line:
            raise RuntimeError(f'echo process did not start ({line!r}, rc={child.poll()})')
        ep = _Endpoint(f'rrsa_roundtrip_{os.getpid()}', method, PONG, PING, domain_id)
        t0 = time.monotonic()
        while ep.pub.get_subscription_count() < 1 or ep.sub.get_publisher_count() < 1:
            if time.monotonic() - t0 > timeout_s:
                raise RuntimeError(f'echo not discovered within {timeout_s:g} s')
            time.sleep(0.01)
        # First contact: repeat a ping until the echo answers (its matching may lag ours).
        k = 0
        while True:
            ep.send(k, *_values(k))
            msg = ep.receive(0.2)
            if msg is not None and ep.decode(msg)[0] == k:
                break
            if time.monotonic() - t0 > timeout_s:
                raise RuntimeError('echo does not answer')
            while ep.receive(0.0) is not None:  # drop stale pongs
                pass
        samples: list[int] = []
        perf = time.perf_counter_ns
        for k in range(1, warmup + n + 1):
            vals = _values(k)
            t_start = perf()
            ep.send(k, *vals)
            while True:
                msg = ep.receive(timeout_s)
                if msg is None:
                    raise RuntimeError(f'{method}: no pong for ping {k} within {timeout_s:g} s')
                got = ep.decode(msg)
                if got[0] == k:
                    break
            t_end = perf()
            if got[1:] != vals:
                raise RuntimeError(f'{method}: pong {k} carries {got[1:]}, sent {vals}')
            if k > warmup:
                samples.append(t_end - t_start)
        return _stats(samples)
    finally:
        if ep is not None:
            ep.close()
        child.terminate()
        try:
            child.wait(timeout=5)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait(timeout=5)


def measure_roundtrip_us(
    n: int = 2000,
    *,
    methods: tuple[str, ...] = METHODS,
    warmup: int = 200,
    domain_id: int | None = None,
    timeout_s: float = 10.0,
) -> dict[str, Any]:
    """Round-trip latency per method; top level: the fastest method's median / p90 (us).

    Returns ``{'median_us', 'p90_us', 'method', 'methods': {name: stats}, 'n', 'domain_id',
    'loadavg'}``. The domain is ``domain_id``, else ``$ROS_DOMAIN_ID``, else a free one held
    for the measurement (:func:`rrsa_hil.graph.domain.held_domain`).
    """
    return _measure_methods(lambda m, dom: _measure_one(m, n, warmup, dom, timeout_s), methods, n, domain_id)


def _measure_methods(
    one: Callable[[str, int], dict[str, Any]], methods: tuple[str, ...], n: int, domain_id: int | None
) -> dict[str, Any]:
    """``one(method, domain)`` for each method on the run's domain (held if none is given); the summary of
    :func:`measure_roundtrip_us` around the fastest method's figures."""
    results: dict[str, Any] = {}
    with ExitStack() as stack:
        dom = _domain(domain_id)
        if dom is None:
            dom = stack.enter_context(held_domain())
        for m in methods:
            results[m] = one(m, dom)
    best = min(results, key=lambda m: results[m]['median_us'])
    return {
        'median_us': results[best]['median_us'],
        'p90_us': results[best]['p90_us'],
        'method': best,
        'methods': results,
        'n': n,
        'domain_id': dom,
        'loadavg': [round(x, 2) for x in os.getloadavg()],
    }


#: Ways to spin two nodes of one process (composition): see :func:`measure_inprocess_us`.
INPROCESS_METHODS = ('executor_raw', 'events_raw', 'waitset_raw')


def _inprocess_one(method: str, n: int, warmup: int, domain_id: int) -> dict[str, Any]:
    """Round trips between two nodes of this process (a ping node and an echo node, raw)."""
    ctx = Context()
    rclpy.init(args=[], context=ctx, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
    codec = C.CODECS[C.TOPIC_MEASURED]
    qos = C.qos_profile('loop')
    try:
        a = rclpy.create_node('rrsa_rt_ping', context=ctx, enable_rosout=False)
        b = rclpy.create_node('rrsa_rt_echo', context=ctx, enable_rosout=False)
        pa = a.create_publisher(JointState, PING, qos)
        pb = b.create_publisher(JointState, PONG, qos)
        state: dict[str, Any] = {'k': 0, 'samples': [], 't0': 0}
        perf = time.perf_counter_ns

        def on_ping(buf: bytes) -> None:
            pb.publish(codec.encode_values(*codec.decode(buf)))

        def on_pong(buf: bytes) -> None:
            k = codec.decode(buf)[0]
            now = perf()
            if k > warmup:
                state['samples'].append(now - state['t0'])
            if k < warmup + n:
                state['t0'] = perf()
                pa.publish(codec.encode_values(k + 1, *_values(k + 1)))
            else:
                state['done'] = True

        sb = b.create_subscription(JointState, PING, on_ping, qos, raw=True)
        sa = a.create_subscription(JointState, PONG, on_pong, qos, raw=True)
        t_wait = time.monotonic()
        while pa.get_subscription_count() < 1 or pb.get_subscription_count() < 1:
            if time.monotonic() - t_wait > 10.0:
                raise RuntimeError('in-process endpoints did not match within 10 s')
            time.sleep(0.01)
        state['t0'] = perf()
        pa.publish(codec.encode_values(0, *_values(0)))
        cpu0 = time.process_time()
        if method == 'waitset_raw':
            entries = [(sb.handle, on_ping), (sa.handle, on_pong)]
            ws = _rclpy.WaitSet(2, 0, 0, 0, 0, 0, ctx.handle)
            while not state.get('done'):
                ws.clear_entities()
                for h, _ in entries:
                    ws.add_subscription(h)
                ws.wait(100_000_000)
                ready = ws.get_ready_entities('subscription')
                for h, cb in entries:
                    if h.pointer in ready:
                        while (got := h.take_message(JointState, True)) is not None:
                            cb(got[0])
        else:
            ex: Any = EventsExecutor(context=ctx) if method == 'events_raw' else SingleThreadedExecutor(context=ctx)
            ex.add_node(a)
            ex.add_node(b)
            while not state.get('done'):
                ex.spin_once(timeout_sec=0.1)
            ex.remove_node(a)
            ex.remove_node(b)
        cpu = time.process_time() - cpu0
        out = _stats(state['samples'])
        out['cpu_us'] = round(cpu / (n + warmup) * 1e6, 1)
        a.destroy_node()
        b.destroy_node()
        return out
    finally:
        ctx.try_shutdown()


def measure_inprocess_us(
    n: int = 2000, *, methods: tuple[str, ...] = INPROCESS_METHODS, warmup: int = 200, domain_id: int | None = None
) -> dict[str, Any]:
    """Round-trip latency between two nodes of one process (what composition costs per hop pair),
    per method; ``cpu_us`` is the CPU time per round trip. Same result shape as :func:`measure_roundtrip_us`."""
    return _measure_methods(lambda m, dom: _inprocess_one(m, n, warmup, dom), methods, n, domain_id)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog='python -m rrsa_hil.tools.roundtrip', description=__doc__.split('\n')[0])
    p.add_argument('-n', type=int, default=2000, help='round trips per method (default %(default)s)')
    p.add_argument('--warmup', type=int, default=200)
    p.add_argument('--methods', nargs='+', default=list(METHODS), choices=ALL_METHODS)
    p.add_argument('--domain-id', type=int, default=None)
    p.add_argument('--inprocess', action='store_true', help='two nodes in this process (composition) instead')
    p.add_argument('--echo', action='store_true', help='run the echo side (internal)')
    p.add_argument('--method', default='executor_raw', choices=ALL_METHODS, help='echo method (internal)')
    a = p.parse_args(argv)
    if a.echo:
        return echo_main(a.method, _domain(a.domain_id) or 0)  # the parent sets $ROS_DOMAIN_ID
    if a.inprocess:
        methods = tuple(m for m in a.methods if m in INPROCESS_METHODS) or INPROCESS_METHODS
        print(json.dumps(measure_inprocess_us(a.n, methods=methods, warmup=a.warmup, domain_id=a.domain_id)))
        return 0
    print(json.dumps(measure_roundtrip_us(a.n, methods=tuple(a.methods), warmup=a.warmup, domain_id=a.domain_id)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
