"""rrsa_controller node (vehicle mode): the RRSA control strategy and the RRSA machine.

Step k: on /rrsa/reference(k) (theta_ref, omega_ref and joint 'sprung': zs, zs') it computes
the strategy force, passes it through the machine model, and publishes
/quarter_car/damper_force(k) (force.z on the sprung mass) and /rrsa/current(k). With the
refined machine (inertia) it also needs /quarter_car/state(k-1) for the relative
acceleration, exactly as the engine does. ``c`` and ``c_s`` change while running (from the
next step; changes of ``c`` are announced on /bench/damping).
"""

from __future__ import annotations

from collections.abc import Callable

from rrsa_bench_sim.rrsa_electric import RrsaMachine, RrsaParams
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.lockstep import Frame, LockstepNode, run_node

from .strategies import StrategyParams, strategy_force, strategy_gains


class RrsaControllerStep:
    """The RRSA controller's step (the node's in its own process and the composed loop's), on the slots
    of :class:`Frame`: an accepted strategy change (``take``), /rrsa/reference(k) and (refined machine)
    /quarter_car/state(k-1) to /quarter_car/damper_force(k) and /rrsa/current(k)."""

    def __init__(
        self,
        strategy: StrategyParams,
        machine: RrsaMachine,
        ideal: bool,
        tau_qc: float,
        take: Callable[[], StrategyParams | None],
        frame: Frame,
    ) -> None:
        self.strategy = strategy
        self.gains = strategy_gains(strategy)
        self.machine = machine
        self.ideal = ideal
        self.tau_qc = tau_qc
        self.take = take
        self.values = frame.values
        ix = frame.index
        self.i_ref = tuple(ix(C.TOPIC_REFERENCE, f) for f in ('theta_ref', 'omega_ref', 'vs'))
        self.i_acc = (ix(C.TOPIC_QC_STATE, 'acc_s'), ix(C.TOPIC_QC_STATE, 'acc_u'))
        self.i_force = ix(C.TOPIC_DAMPER_FORCE, 'force')
        self.i_cur = ix(C.TOPIC_RRSA_CURRENT, 'current')

    def step(self, k: int) -> tuple[float, float] | None:
        """Step k; ``(old, new)`` damping ``c`` if a change acts from this step."""
        change = None
        new = self.take()
        if new is not None:
            change = (self.strategy.c, new.c)
            self.strategy = new
            self.gains = strategy_gains(new)
        v = self.values
        theta_ref, omega_ref, vs = v[self.i_ref[0]], v[self.i_ref[1]], v[self.i_ref[2]]
        v_rel = omega_ref * self.tau_qc
        f_cmd = strategy_force(self.gains, theta_ref * self.tau_qc, vs, v_rel)
        if self.ideal:
            force = f_cmd
        else:
            a_rel = v[self.i_acc[0]] - v[self.i_acc[1]] if k > 0 else 0.0
            force = float(self.machine.delivered_force(f_cmd, v_rel, a_rel))
        v[self.i_force] = force
        v[self.i_cur] = float(self.machine.current_for_force(force))
        return change


class RrsaControllerNode(LockstepNode):
    def __init__(self) -> None:
        super().__init__(C.NODE_RRSA_CONTROLLER)
        self.strategy = self.declare_section('strategy', StrategyParams, runtime=True)
        self.rrsa = self.declare_section('rrsa', RrsaParams)
        self.machine = RrsaMachine(self.rrsa)
        self.ideal = self.rrsa.model == 'ideal'
        self.tau_qc = self.rrsa.tau_qc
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
        self.step = RrsaControllerStep(
            self.strategy,
            self.machine,
            self.ideal,
            self.tau_qc,
            lambda: self.take_pending('strategy', StrategyParams),
            self.frame,
        )
        self.start_when_ready()

    def announce(self, k: int, old: float, new: float) -> None:
        """A damping ``c`` of ``new`` acts from step ``k``: /bench/damping."""
        self.pub_damping.publish(C.CODECS[C.TOPIC_DAMPING].encode(k, damping=new, step=float(k), previous=old))

    def on_start(self) -> None:
        c = self.strategy.c
        self.announce(0, c, c)

    def try_step(self) -> None:
        if not self.started:
            return
        put = self.frame.put
        while self.k < self.n_steps and self.k in self.ref and (self.ideal or self.k == 0 or (self.k - 1) in self.state):
            k = self.k
            put(C.TOPIC_REFERENCE, self.ref.pop(k))
            if not self.ideal and k > 0:
                put(C.TOPIC_QC_STATE, self.state.pop(k - 1))
            self.state.pop(k - 1, None)
            change = self.step.step(k)
            if change is not None:
                self.announce(k, *change)
            self.pub_force(k)
            self.pub_current(k)
            self.k = k + 1


def main(args: list[str] | None = None) -> None:
    run_node(RrsaControllerNode, args)
