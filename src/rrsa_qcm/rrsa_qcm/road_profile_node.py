"""road_profile node: the road under the tyre, one sample per step, and the simulated clock.

It is the step driver: it advances to step k once the quarter car has finished step k-1 (its
/quarter_car/state of step k-1), so simulated time never runs ahead of the loop, and publishes
/clock at ``road.clock_rate`` Hz of sim time (every ``round(4000 / clock_rate)`` steps from step 0,
default 100 Hz, as simulators do): the nodes' clocks serve log stamps only (every loop message
carries its own step), and a /clock per step cost every process a message per step. The
road samples themselves are known in advance and go out up to ``lead_steps`` ahead of the
quarter car (keep-all QoS: nothing is dropped), which keeps the road off the loop's critical
path without changing any value.

Paced (parameter ``rate`` > 0, the run script's ``--rate``): the road sample of step k goes out
no earlier than its release on the wall clock (:class:`rrsa_msgs_py.pacing.Pacer`, step 0 at the
start), so the whole loop, which needs it, follows the wall clock; simulated time still advances
in exact steps. ``rate`` 0 (default): as fast as the loop goes.
"""

from __future__ import annotations

import time

from rcl_interfaces.msg import ParameterDescriptor

from rrsa_msgs_py import contract as C
from rrsa_msgs_py.lockstep import Frame, LockstepNode, run_node, set_timer_slack
from rrsa_msgs_py.pacing import Pacer, PacingError, check_rate
from rrsa_msgs_py.params import ParameterError

from .road import RoadParams, RoadProfile


class RoadStep:
    """The road's step (the node's in its own process and the composed loop's): sample k into
    /road/profile's slots."""

    def __init__(self, road: RoadProfile, frame: Frame) -> None:
        self.road = road
        self.values = frame.values
        self.i_z = frame.index(C.TOPIC_ROAD, 'zr')
        self.i_w = frame.index(C.TOPIC_ROAD, 'vr')

    def sample(self, k: int) -> None:
        v = self.values
        v[self.i_z], v[self.i_w] = self.road.sample(k)


class RoadProfileNode(LockstepNode):
    def __init__(self) -> None:
        super().__init__(C.NODE_ROAD_PROFILE)
        params = self.declare_section('road', RoadParams)
        self.lead = int(
            self.declare_parameter(
                'lead_steps',
                64,
                ParameterDescriptor(description='road samples published ahead of the quarter car [steps]', read_only=True),
            ).value
        )
        rate_desc = ParameterDescriptor(
            description='pace: factor of real time (1.0 real time, 0.25 quarter speed; 0 as fast as possible)',
            read_only=True,
        )
        try:
            rate = check_rate(self.declare_parameter('rate', 0.0, rate_desc).value)
        except PacingError as exc:
            raise ParameterError(f'road_profile: {exc}') from None
        self.pacer = Pacer(rate) if rate > 0.0 else None
        if self.pacer is not None:
            self.realtime = True  # the process's collector out of the steps (--rt: SCHED_FIFO too)
            set_timer_slack()  # releases within ~1 us of their time, not the default 50 us
        self.road = RoadProfile(params, self.n_steps, float(C.STEP_HZ))
        self.step = RoadStep(self.road, self.frame)
        #: /clock every this many steps (road.clock_rate).
        self.clock_every = max(1, round(C.STEP_HZ / params.clock_rate))
        self.k_road = 0
        # The recorder must hold /clock from step 0; other nodes' TimeSources may come and go.
        self.pub_clock = self.loop_publisher(C.TOPIC_CLOCK, 1, required=(C.NODE_RECORDER,))
        self.pub_road = self.loop_publisher(C.TOPIC_ROAD, 2)
        self.loop_subscription(C.TOPIC_QC_STATE, offset=-1)
        self.done = self.inbox[C.TOPIC_QC_STATE]
        self.start_when_ready()

    def _road_ahead(self) -> None:
        limit = min(self.n_steps, self.k + self.lead)
        pacer = self.pacer
        if pacer is not None:
            released = pacer.released(time.monotonic())
            if released < limit:
                limit = released
                # Woken by the spin loop at the next release, message or not.
                self.wake_at = pacer.release(released)
        sample = self.step.sample
        while self.k_road < limit:
            sample(self.k_road)
            self.pub_road(self.k_road)
            self.k_road += 1

    def on_start(self) -> None:
        if self.pacer is not None:
            self.pacer.start(time.monotonic())
        self.pub_clock(0)
        self._road_ahead()
        self.k = 1

    def try_step(self) -> None:
        if not self.started:
            return
        while self.k < self.n_steps and (self.k - 1) in self.done:
            del self.done[self.k - 1]
            if not self.k % self.clock_every:
                self.pub_clock(self.k)
            self.k += 1
        self._road_ahead()


def main(args: list[str] | None = None) -> None:
    run_node(RoadProfileNode, args)
