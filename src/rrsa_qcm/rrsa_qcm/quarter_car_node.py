"""quarter_car node: the 2-DOF quarter car, stepped when the road and the damper force of the step are in.

Step k: publishes /rrsa/reference(k) from its state (theta_ref, omega_ref; joint 'sprung'
with zs and zs' for the vehicle-mode strategies), waits for /road/profile(k) and the force
of step k (/bench/load_cell in hil, /quarter_car/damper_force in vehicle), steps, publishes
/quarter_car/state(k).
"""

from __future__ import annotations

from rcl_interfaces.msg import ParameterDescriptor

from rrsa_msgs_py import contract as C
from rrsa_msgs_py.lockstep import LockstepNode, run_node

from .quarter_car import QuarterCar, QuarterCarParams, preset


class QuarterCarNode(LockstepNode):
    def __init__(self) -> None:
        super().__init__(C.NODE_QUARTER_CAR)
        vehicle = self.declare_parameter(
            'vehicle',
            'jeep',
            ParameterDescriptor(description='vehicle preset the quarter-car defaults come from (jeep|stelvio)', read_only=True),
        ).value
        params = self.declare_section('qc', QuarterCarParams, preset(vehicle))
        self.qc = QuarterCar(params, C.DT)
        self.hil = self.mode == 'hil'
        # Force on the sprung mass per unit of the force input: -tau_bench/tau_qc for the load cell.
        self.declare_parameter(
            'tau_bench',
            0.125,
            ParameterDescriptor(
                description='bench lever ratio: load-cell force -> suspension force F_lc tau_bench / tau_qc [m/rad]',
                read_only=True,
            ),
        )
        self.force_gain = -float(self.get_parameter('tau_bench').value) / params.tau_qc if self.hil else 1.0
        self.pub_ref = self.loop_publisher(C.TOPIC_REFERENCE, 3)
        self.pub_state = self.loop_publisher(C.TOPIC_QC_STATE, 2)
        self.loop_subscription(C.TOPIC_ROAD)
        force_topic = C.TOPIC_LOAD_CELL if self.hil else C.TOPIC_DAMPER_FORCE
        self.loop_subscription(force_topic)
        self.road = self.inbox[C.TOPIC_ROAD]
        self.force = self.inbox[force_topic]
        self.force_index = C.CODECS[force_topic].index('load_cell' if self.hil else 'force')
        self.start_when_ready()

    def _reference(self, k: int) -> None:
        x = self.qc.x
        self.pub_ref(k, theta_ref=self.qc.theta_ref, zs=x[0], omega_ref=self.qc.omega_ref, vs=x[1])

    def on_start(self) -> None:
        self._reference(0)

    def try_step(self) -> None:
        if not self.started:
            return
        k = self.k
        while k < self.n_steps and k in self.road and k in self.force:
            zr, w, _ = self.road.pop(k)
            force = self.force.pop(k)[self.force_index] * self.force_gain
            q = self.qc.step(zr, w, force)
            self.pub_state(
                k, zs=q.zs, zu=q.zu, zr=zr, vs=q.vs, vu=q.vu, vr=w, acc_s=q.acc_s, acc_u=q.acc_u, tyre_force=q.tyre_force
            )
            k += 1
            self.k = k
            if k < self.n_steps:
                self._reference(k)


def main(args: list[str] | None = None) -> None:
    run_node(QuarterCarNode, args)
