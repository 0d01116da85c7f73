"""The loop nodes of the graph in one process: ROS 2 composition for rclpy (``ros2 run rrsa_hil graph``).

``graph [--mode hil|vehicle] [--recorder] --ros-args --params-file FILE`` builds the nodes of a run
(:data:`LOOP_NODES`: road_profile, quarter_car, compensator + bench_plant or rrsa_controller,
power_monitor; the recorder too with ``--recorder``) in one rclpy context. Each is the very node
class its own executable runs, under its own name, with its own parameters from the same parameter
file: ``ros2 node list``, ``ros2 param set /bench_plant damping ...`` and ``ros2 topic echo`` see the
same graph as with one process per node, and the bag is the same.

The nodes do not message each other: a controller-manager loop (:mod:`rrsa_msgs_py.lockstep.loop`)
calls each node's step (the ``*Step`` component the node runs in its own process) in the engine's
schedule order (:func:`schedule`) on one thread, the values through the process's in-memory
interfaces. The step ring takes every step to the recorder's thread (``--recorder``); outside readers
get the topics from the publisher thread; the main thread serves parameters, services and
diagnostics. Without ``--recorder`` (``--compose loop``) the recorder is another process: every
loop topic then goes to it as messages, and the loop waits for them rather than lose one.

The process exits 0 when the run is complete (the recorder closed its bag, or, without it, every
step was sent and acknowledged). A fault of one node (a trip) ends the process with that node's exit
code, after one stderr line naming it (``[graph] node bench_plant tripped: TRIP: ...``) that the
run script reads; the recorder first writes every step the loop made, then closes the bag.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from functools import partial
from typing import Any

from rclpy.node import Node

from rrsa_bench_sim.bench_plant_node import BenchPlantNode, damping_message, is_damping_event, unchanged_line
from rrsa_bench_sim.power_monitor_node import PowerMonitorNode
from rrsa_compensator.compensator_node import CompensatorNode
from rrsa_compensator.rrsa_controller_node import RrsaControllerNode
from rrsa_hil.nodes.recorder import RecorderNode
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.exit_codes import ExitCode
from rrsa_msgs_py.lockstep import PROCESS, LockstepNode, run_nodes, set_timer_slack
from rrsa_msgs_py.lockstep.loop import ControlLoop, LoopFault, spin_loop
from rrsa_msgs_py.lockstep.ring import DEFAULT_CAPACITY, RingSpec, StepRing, ring_topics
from rrsa_qcm.quarter_car_node import QuarterCarNode
from rrsa_qcm.road_profile_node import RoadProfileNode

#: The console script's name (``ros2 run rrsa_hil graph``); also the name of its log in a run.
EXECUTABLE = 'graph'

#: Node name -> class, per mode, in the order they are built (sinks first: they are subscribed
#: when the step driver, last, starts). The recorder, with ``--recorder``, is built before them all.
LOOP_NODES: dict[str, dict[str, Callable[[], Node]]] = {
    'hil': {
        C.NODE_POWER_MONITOR: PowerMonitorNode,
        C.NODE_BENCH_PLANT: BenchPlantNode,
        C.NODE_COMPENSATOR: CompensatorNode,
        C.NODE_QUARTER_CAR: QuarterCarNode,
        C.NODE_ROAD_PROFILE: RoadProfileNode,
    },
    'vehicle': {
        C.NODE_POWER_MONITOR: PowerMonitorNode,
        C.NODE_RRSA_CONTROLLER: RrsaControllerNode,
        C.NODE_QUARTER_CAR: QuarterCarNode,
        C.NODE_ROAD_PROFILE: RoadProfileNode,
    },
}


def factories(mode: str, recorder: bool) -> list[Callable[[], Node]]:
    """The node classes of a composed process, in build order."""
    return ([RecorderNode] if recorder else []) + list(LOOP_NODES[mode].values())


def schedule(mode: str, nodes: dict[str, Any], loop: ControlLoop) -> list[tuple[str, Callable[[int], None]]]:
    """The steps of one loop step in the engine's order (docs/architecture.md "The loop schedule"), each
    ``(node name, step(k))`` over the nodes' components; the bench's damping changes go to the
    compensator directly, to /bench/damping through the publisher thread."""
    road = nodes[C.NODE_ROAD_PROFILE].step
    qc = nodes[C.NODE_QUARTER_CAR].step
    power = nodes[C.NODE_POWER_MONITOR].step
    events = loop.publisher.events if loop.publisher is not None else None

    def announce(pub: Any, node: str, k: int, old: float, new: float, log: bool = True) -> None:
        if events is not None:
            events.append((pub, damping_message(k, new, old)))
        if log:
            loop.log(node, 'info', f'damping {old:g} -> {new:g} Ns/m from step {k}')

    def road_step(k: int) -> None:
        road.sample(k)

    def reference(k: int) -> None:
        qc.reference()

    def qc_step(k: int) -> None:
        qc.step()

    steps: list[tuple[str, Callable[[int], None]]] = [(C.NODE_ROAD_PROFILE, road_step), (C.NODE_QUARTER_CAR, reference)]
    if mode == 'hil':
        bench_node = nodes[C.NODE_BENCH_PLANT]
        bench = bench_node.step
        comp = nodes[C.NODE_COMPENSATOR].step
        comp.log = lambda level, text: loop.log(C.NODE_COMPENSATOR, level, text)

        def outputs(k: int) -> None:
            change = bench.outputs()
            if change is not None and is_damping_event(*change):
                announce(bench_node.pub_damping, C.NODE_BENCH_PLANT, k, *change)
                comp.note_damping(k, change[1])
            elif change is not None:
                loop.log(C.NODE_BENCH_PLANT, 'info', unchanged_line(k, change[0]))

        def advance(k: int) -> None:
            trip = bench.advance(k)
            if trip is not None:
                raise LoopFault(C.NODE_BENCH_PLANT, ExitCode.TRIPPED, f'TRIP: {trip.message}')

        steps += [(C.NODE_BENCH_PLANT, outputs), (C.NODE_COMPENSATOR, comp.step), (C.NODE_BENCH_PLANT, advance)]
    else:
        ctrl_node = nodes[C.NODE_RRSA_CONTROLLER]
        ctrl = ctrl_node.step

        def control(k: int) -> None:
            change = ctrl.step(k)
            if change is not None:
                announce(ctrl_node.pub_damping, C.NODE_RRSA_CONTROLLER, k, change[0], change[1], log=False)

        steps.append((C.NODE_RRSA_CONTROLLER, control))
    steps += [(C.NODE_QUARTER_CAR, qc_step), (C.NODE_POWER_MONITOR, power.step)]
    return steps


class ChangeSteps:
    """The step at which each node's step last took an accepted parameter change (its hand-over from
    the main thread): where the bag logs that change's /parameter_events message."""

    def __init__(self, loop: ControlLoop, nodes: dict[str, Any]) -> None:
        self.loop = loop
        self.nodes = nodes
        self.last: dict[str, int] = {}
        #: /parameter_events messages of a change the loop has not taken yet: (node, bytes).
        self.deferred: list[tuple[str, bytes]] = []

    def watch(self, name: str, step: Any) -> None:
        """Note the step at which ``step.take()`` (the node's hand-over) returns a change."""
        take = step.take

        def taken() -> Any:
            new = take()
            if new is not None:
                self.last[name] = self.loop.k  # the step being computed
            return new

        step.take = taken

    def step_of(self, buf: bytes) -> int | None:
        """The step a /parameter_events message is logged at: its node's change taken at that step;
        None while the change waits for its step (or the message is not of a loop node's change)."""
        name = _event_node(buf)
        node = self.nodes.get(name)
        if not isinstance(node, LockstepNode) or node.get_name() == C.NODE_RECORDER:
            return self.loop.k
        if node._pending:
            return None
        return self.last.get(name, self.loop.k)


def _event_node(buf: bytes) -> str:
    """The node name of a /parameter_events message (without the leading slash)."""
    from rcl_interfaces.msg import ParameterEvent  # lazy: only a parameter change needs it
    from rclpy.serialization import deserialize_message  # lazy: as above

    return str(deserialize_message(buf, ParameterEvent).node).lstrip('/')


def begin(mode: str, nodes: dict[str, Any], paced: bool) -> None:
    """Before step 0, on the loop thread: the damping of step 0 announced (as the nodes do when they
    start), a paced loop's timer slack."""
    if paced:
        set_timer_slack()
    if mode == 'hil':
        bench = nodes[C.NODE_BENCH_PLANT]
        d = bench.plant.params.damping
        bench.pub_damping.publish(damping_message(0, d, d))
        nodes[C.NODE_COMPENSATOR].step.note_damping(0, d)
    else:
        ctrl = nodes[C.NODE_RRSA_CONTROLLER]
        c = ctrl.strategy.c
        ctrl.pub_damping.publish(damping_message(0, c, c))


#: Steps of a paced run's ring (8 s at 4 kHz): the recorder may fall that far behind (a loaded
#: machine, a compressed chunk) before the run ends incomplete.
RING_PACED_STEPS = 32768
#: Seconds the loop waits, before step 0, for the outside recorder to subscribe every loop topic.
GATE_TIMEOUT_S = 60.0
#: Settle time after the subscriptions are there (endpoint matching completes after discovery), s.
GATE_SETTLE_S = 0.3


def _on_event(recorder: RecorderNode, changes: ChangeSteps, buf: bytes) -> None:
    """A /parameter_events message into the bag at the step its change took effect (deferred until then)."""
    changes.deferred.append((_event_node(buf), buf))
    _post_deferred(recorder, changes)


def _post_deferred(recorder: RecorderNode, changes: ChangeSteps) -> None:
    """Hand the recorder's ring consumer the deferred /parameter_events whose change the loop has taken."""
    keep = []
    for name, buf in changes.deferred:
        k = changes.step_of(buf)
        if k is None and changes.loop.finished.is_set():
            k = changes.loop.k  # the run ended before the change's step: logged at the last one
        if k is None:
            keep.append((name, buf))
            continue
        if not recorder.closed and recorder.consumer is not None:
            recorder.consumer.post(C.TOPIC_PARAMETER_EVENTS, max(0, min(k, recorder.n_steps - 1)) * C.STEP_NS, buf)
            recorder.counts[C.TOPIC_PARAMETER_EVENTS] += 1
    changes.deferred[:] = keep


def spin_composed(nodes: list[Node], mode: str) -> int | None:
    """Spin the composed process: the loop thread, the publisher thread, the recorder's ring consumer
    (with ``--recorder``), the main thread serving the nodes (:func:`~rrsa_msgs_py.lockstep.loop.spin_loop`)."""
    by_name: dict[str, Any] = {n.get_name(): n for n in nodes}
    road = by_name[C.NODE_ROAD_PROFILE]
    loop_nodes = [n for n in nodes if isinstance(n, LockstepNode) and n.get_name() != C.NODE_RECORDER]
    rate = road.pacer.rate if road.pacer is not None else 0.0
    recorder: RecorderNode | None = by_name.get(C.NODE_RECORDER)
    topics = ring_topics(mode)
    ring = None
    if recorder is not None:
        # Laid out like the frame (one pack per step); paced, room for RING_PACED_STEPS of the recorder falling behind.
        frame = PROCESS.frame
        capacity = RING_PACED_STEPS if rate > 0 else DEFAULT_CAPACITY
        spec = RingSpec.for_frame(topics, frame.spans, frame.width, capacity)
        ring = StepRing.create(spec, on_full='overflow' if rate > 0 else 'wait', should_stop=lambda: loop.stopping())
    loop = ControlLoop(
        road.n_steps,
        [],
        loop_nodes,
        PROCESS.frame,
        ring,
        topics if ring is not None else (),
        rate,
        begin=lambda: begin(mode, by_name, rate > 0),
    )
    publisher = loop.add_outboxes(dict(PROCESS.publishers), (*topics, C.TOPIC_CLOCK), road.clock_every)
    loop.set_schedule(schedule(mode, by_name, loop))
    changes = ChangeSteps(loop, by_name)
    for name in (C.NODE_BENCH_PLANT, C.NODE_COMPENSATOR, C.NODE_RRSA_CONTROLLER):
        if name in by_name:
            changes.watch(name, by_name[name].step)
    side: list[tuple[Any, Callable[[bytes], None]]] = []
    if recorder is not None and ring is not None:
        # The recorder takes the loop topics from the ring (its consumer thread writes the bag); its
        # other subscriptions queue for that thread; /parameter_events at the step its change took effect.
        recorder.use_ring(ring)

        # At the end (the recorder's stats): the outboxes published or dropped first, so that per topic
        # published + dropped are the steps offered.
        def loop_stats() -> dict[str, Any]:
            publisher.stop()
            return loop.as_dict()

        recorder.loop_stats = loop_stats
        for i, (sub, _cb) in enumerate(recorder._fast):
            if sub.topic_name == C.TOPIC_PARAMETER_EVENTS:
                cb = partial(_on_event, recorder, changes)
                sub.callback = cb
                recorder._fast[i] = (sub, cb)
        side = list(recorder._fast)
    else:
        _gate(loop_nodes[0], [PROCESS.publishers[t] for t in topics if t in PROCESS.publishers])
        for box in loop.outboxes:
            box.lossless = True
    for n in loop_nodes:
        n.begin()

    def done() -> bool:
        if changes.deferred and recorder is not None:
            _post_deferred(recorder, changes)
        if recorder is not None:
            return False  # the recorder ends the run (its timer: every step in, or the ring overflowed)
        if loop.finished.is_set() and loop.fault is None and loop.error is None:
            publisher.stop()
            for n in loop_nodes:
                n.flush_outputs()
            return True
        return False

    try:
        spin_loop(nodes, loop, side, done)
    finally:
        loop.stop()
        publisher.stop()
    return None


def _gate(node: Node, pubs: list[Any]) -> None:
    """``--compose loop``: wait until the outside recorder subscribes every loop topic (step 0 must reach it)."""
    t0 = time.monotonic()
    ready_since: float | None = None
    while time.monotonic() - t0 < GATE_TIMEOUT_S:
        now = time.monotonic()
        if all(p.get_subscription_count() > 0 for p in pubs):
            ready_since = ready_since or now
            if now - ready_since >= GATE_SETTLE_S:
                return
        else:
            ready_since = None
        time.sleep(0.02)
    node.get_logger().warning(f'the recorder did not subscribe every loop topic within {GATE_TIMEOUT_S:g} s: starting')


def main(args: list[str] | None = None) -> None:
    argv = list(sys.argv if args is None else args)
    # Our own options come before --ros-args (rclpy takes everything from --ros-args on).
    cut = argv.index('--ros-args') if '--ros-args' in argv else len(argv)
    ap = argparse.ArgumentParser(prog=f'ros2 run rrsa_hil {EXECUTABLE}', description=__doc__.split('\n')[0])
    ap.add_argument('--mode', choices=C.MODES, default='hil', help='loop nodes of this mode (default hil)')
    ap.add_argument('--recorder', action='store_true', help='the recorder in this process too')
    opts = ap.parse_args(argv[1:cut])
    PROCESS.in_loop = True
    run_nodes(
        factories(opts.mode, opts.recorder),
        argv,
        spin=partial(spin_composed, mode=opts.mode),
        interrupted=ExitCode.INTERRUPTED if opts.recorder else ExitCode.OK,
        drain=(C.NODE_RECORDER,),
    )
