"""road_profile node: the road under the tyre, one sample per step, and the simulated clock.

It is the step driver: it publishes /clock and /road/profile for step k once the quarter car
has finished step k-1 (its /quarter_car/state of step k-1), so the graph never runs ahead of
its slowest member.
"""

from __future__ import annotations

from rrsa_msgs_py import contract as C
from rrsa_msgs_py.lockstep import LockstepNode, run_node

from .road import RoadParams, RoadProfile


class RoadProfileNode(LockstepNode):
    def __init__(self) -> None:
        super().__init__(C.NODE_ROAD_PROFILE)
        params = self.declare_section('road', RoadParams)
        self.road = RoadProfile(params, self.n_steps, float(C.STEP_HZ))
        self.pub_clock = self.loop_publisher(C.TOPIC_CLOCK, 1)
        self.pub_road = self.loop_publisher(C.TOPIC_ROAD, 2)
        self.loop_subscription(C.TOPIC_QC_STATE)
        self.done = self.inbox[C.TOPIC_QC_STATE]
        self.start_when_ready()

    def _publish(self, k: int) -> None:
        z, w = self.road.sample(k)
        self.pub_clock(k)
        self.pub_road(k, z, w, 0.0)

    def on_start(self) -> None:
        self._publish(0)
        self.k = 1

    def try_step(self) -> None:
        if not self.started:
            return
        while self.k < self.n_steps and (self.k - 1) in self.done:
            del self.done[self.k - 1]
            self._publish(self.k)
            self.k += 1


def main(args: list[str] | None = None) -> None:
    run_node(RoadProfileNode, args)
