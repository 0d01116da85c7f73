"""rrsa_controller node (vehicle mode): the RRSA control strategy and the RRSA machine.

Step k: on /rrsa/reference(k) (theta_ref, omega_ref and joint 'sprung': zs, zs') it computes
the strategy force, passes it through the machine model, and publishes
/quarter_car/damper_force(k) (force.z on the sprung mass) and /rrsa/current(k). With the
refined machine (inertia) it also needs /quarter_car/state(k-1) for the relative
acceleration, exactly as the engine does. ``c`` and ``c_s`` change while running (from the
next step; changes of ``c`` are announced on /bench/damping).
"""

from __future__ import annotations

from rrsa_bench_sim.rrsa_electric import RrsaMachine, RrsaParams
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.lockstep import LockstepNode, run_node

from .strategies import StrategyParams, strategy_force, strategy_gains


class RrsaControllerNode(LockstepNode):
    def __init__(self) -> None:
        super().__init__(C.NODE_RRSA_CONTROLLER)
        self.strategy = self.declare_section('strategy', StrategyParams, runtime=True)
        self.rrsa = self.declare_section('rrsa', RrsaParams)
        self.machine = RrsaMachine(self.rrsa)
        self.ideal = self.rrsa.model == 'ideal'
        self.tau_qc = self.rrsa.tau_qc
        self.gains = strategy_gains(self.strategy)
        self.pub_force = self.loop_publisher(C.TOPIC_DAMPER_FORCE, 3)
        self.pub_current = self.loop_publisher(C.TOPIC_RRSA_CURRENT, 1)
        spec = C.topic(C.TOPIC_DAMPING)
        self.pub_damping = self.create_publisher(spec.msg_class, C.TOPIC_DAMPING, C.qos_profile(spec.qos_spec))
        self.loop_subscription(C.TOPIC_REFERENCE)
        self.ref = self.inbox[C.TOPIC_REFERENCE]
        self.state: dict[int, tuple[float, ...]] = {}
        if not self.ideal:
            self.loop_subscription(C.TOPIC_QC_STATE, offset=-1)
            self.state = self.inbox[C.TOPIC_QC_STATE]
        self.start_when_ready()

    def on_start(self) -> None:
        c = self.strategy.c
        self.pub_damping.publish(C.CODECS[C.TOPIC_DAMPING].encode(0, damping=c, step=0.0, previous=c))

    def try_step(self) -> None:
        if not self.started:
            return
        while self.k < self.n_steps and self.k in self.ref and (self.ideal or self.k == 0 or (self.k - 1) in self.state):
            k = self.k
            new = self.take_pending('strategy', StrategyParams)
            if new is not None:
                old = self.strategy.c
                self.strategy = new
                self.gains = strategy_gains(new)
                self.pub_damping.publish(C.CODECS[C.TOPIC_DAMPING].encode(k, damping=new.c, step=float(k), previous=old))
            theta_ref, zs, omega_ref, vs, _, _ = self.ref.pop(k)
            v_rel = omega_ref * self.tau_qc
            f_cmd = strategy_force(self.gains, theta_ref * self.tau_qc, vs, v_rel)
            if self.ideal:
                force = f_cmd
            else:
                a_rel = 0.0
                if k > 0:
                    st = self.state.pop(k - 1)
                    a_rel = st[6] - st[7]
                force = float(self.machine.delivered_force(f_cmd, v_rel, a_rel))
            self.state.pop(k - 1, None)
            self.pub_force(k, force=force)
            self.pub_current(k, current=float(self.machine.current_for_force(force)))
            self.k = k + 1


def main(args: list[str] | None = None) -> None:
    run_node(RrsaControllerNode, args)
