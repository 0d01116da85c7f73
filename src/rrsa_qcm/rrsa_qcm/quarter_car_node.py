"""quarter_car node: the 2-DOF quarter car, stepped when the road and the damper force of the step are in.

Step k: publishes /rrsa/reference(k) from its state (theta_ref, omega_ref; joint 'sprung'
with zs and zs' for the vehicle-mode strategies), waits for /road/profile(k) and the force
of step k (/bench/load_cell in hil, /quarter_car/damper_force in vehicle), steps, publishes
/quarter_car/state(k).
"""

from __future__ import annotations

from rcl_interfaces.msg import ParameterDescriptor

from rrsa_msgs_py import contract as C
from rrsa_msgs_py.lockstep import Frame, LockstepNode, run_node

from .quarter_car import QuarterCar, QuarterCarParams, preset


class QuarterCarStep:
    """The quarter car's step (the node's in its own process and the composed loop's), on the
    slots of :class:`Frame`: :meth:`reference` writes /rrsa/reference(k) from the state, :meth:`step`
    takes /road/profile(k) and the force of step k and writes /quarter_car/state(k)."""

    def __init__(self, qc: QuarterCar, force_topic: str, force_field: str, force_gain: float, frame: Frame) -> None:
        self.qc = qc
        self.force_gain = force_gain
        self.values = frame.values
        ix = frame.index
        self.i_ref = (ix(C.TOPIC_REFERENCE, 'theta_ref'), ix(C.TOPIC_REFERENCE, 'zs'))
        self.i_om = (ix(C.TOPIC_REFERENCE, 'omega_ref'), ix(C.TOPIC_REFERENCE, 'vs'))
        self.i_zr, self.i_w = ix(C.TOPIC_ROAD, 'zr'), ix(C.TOPIC_ROAD, 'vr')
        self.i_force = ix(force_topic, force_field)
        self.i_state = tuple(
            ix(C.TOPIC_QC_STATE, f) for f in ('zs', 'zu', 'zr', 'vs', 'vu', 'vr', 'acc_s', 'acc_u', 'tyre_force')
        )

    def reference(self) -> None:
        qc, v = self.qc, self.values
        x = qc.x
        v[self.i_ref[0]], v[self.i_ref[1]] = qc.theta_ref, x[0]
        v[self.i_om[0]], v[self.i_om[1]] = qc.omega_ref, x[1]

    def step(self) -> None:
        v = self.values
        zr, w = v[self.i_zr], v[self.i_w]
        q = self.qc.step(zr, w, v[self.i_force] * self.force_gain)
        i = self.i_state
        v[i[0]], v[i[1]], v[i[2]], v[i[3]], v[i[4]] = q.zs, q.zu, zr, q.vs, q.vu
        v[i[5]], v[i[6]], v[i[7]], v[i[8]] = w, q.acc_s, q.acc_u, q.tyre_force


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
        self.force_topic = force_topic
        self.step = QuarterCarStep(self.qc, force_topic, 'load_cell' if self.hil else 'force', self.force_gain, self.frame)
        self.start_when_ready()

    def _reference(self, k: int) -> None:
        self.step.reference()
        self.pub_ref(k)

    def on_start(self) -> None:
        self._reference(0)

    def try_step(self) -> None:
        if not self.started:
            return
        k = self.k
        put = self.frame.put
        while k < self.n_steps and k in self.road and k in self.force:
            put(C.TOPIC_ROAD, self.road.pop(k))
            put(self.force_topic, self.force.pop(k))
            self.step.step()
            self.pub_state(k)
            k += 1
            self.k = k
            if k < self.n_steps:
                self._reference(k)


def main(args: list[str] | None = None) -> None:
    run_node(QuarterCarNode, args)
