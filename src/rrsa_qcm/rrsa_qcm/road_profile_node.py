"""road_profile node: the road under the tyre, one sample per step, and the simulated clock.

It is the step driver: it publishes /clock for step k once the quarter car has finished step
k-1 (its /quarter_car/state of step k-1), so simulated time never runs ahead of the loop. The
road samples themselves are known in advance and go out up to ``lead_steps`` ahead of the
quarter car (keep-all QoS: nothing is dropped), which keeps the road off the loop's critical
path without changing any value.
"""

from __future__ import annotations

from rcl_interfaces.msg import ParameterDescriptor

from rrsa_msgs_py import contract as C
from rrsa_msgs_py.lockstep import LockstepNode, run_node

from .road import RoadParams, RoadProfile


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
        self.road = RoadProfile(params, self.n_steps, float(C.STEP_HZ))
        self.k_road = 0
        # The recorder must hold /clock from step 0; other nodes' TimeSources may come and go.
        self.pub_clock = self.loop_publisher(C.TOPIC_CLOCK, 1, required=(C.NODE_RECORDER,))
        self.pub_road = self.loop_publisher(C.TOPIC_ROAD, 2)
        self.loop_subscription(C.TOPIC_QC_STATE, offset=-1)
        self.done = self.inbox[C.TOPIC_QC_STATE]
        self.start_when_ready()

    def _road_ahead(self) -> None:
        limit = min(self.n_steps, self.k + self.lead)
        while self.k_road < limit:
            z, w = self.road.sample(self.k_road)
            self.pub_road(self.k_road, zr=z, vr=w)
            self.k_road += 1

    def on_start(self) -> None:
        self.pub_clock(0)
        self._road_ahead()
        self.k = 1

    def try_step(self) -> None:
        if not self.started:
            return
        while self.k < self.n_steps and (self.k - 1) in self.done:
            del self.done[self.k - 1]
            self.pub_clock(self.k)
            self.k += 1
        self._road_ahead()


def main(args: list[str] | None = None) -> None:
    run_node(RoadProfileNode, args)
