"""power_monitor node: mechanical and electric power of the RRSA and its losses, per step.

hil: from /rrsa/measured(k) (RRSA torque T and speed w at the RRSA shaft: the suspension
sees F = -T / tau_qc at v = w tau_qc). vehicle: from /quarter_car/damper_force(k) and
/rrsa/reference(k). Publishes /power/mech, /power/elec, /power/loss (x: power W, y: energy
since step 0 by the trapezoidal rule J). It is outside the loop: nothing waits for it.
"""

from __future__ import annotations

from rrsa_msgs_py import contract as C
from rrsa_msgs_py.lockstep import LockstepNode, run_node

from .rrsa_electric import RrsaMachine, RrsaParams


class PowerMonitorNode(LockstepNode):
    def __init__(self) -> None:
        super().__init__(C.NODE_POWER_MONITOR)
        self.rrsa = self.declare_section('rrsa', RrsaParams)
        self.machine = RrsaMachine(self.rrsa)
        self.tau_qc = self.rrsa.tau_qc
        self.pubs = [self.loop_publisher(t, 1) for t in (C.TOPIC_POWER_MECH, C.TOPIC_POWER_ELEC, C.TOPIC_POWER_LOSS)]
        if self.mode == 'hil':
            self.loop_subscription(C.TOPIC_MEASURED)
            self.meas = self.inbox[C.TOPIC_MEASURED]
        else:
            self.loop_subscription(C.TOPIC_DAMPER_FORCE)
            self.loop_subscription(C.TOPIC_REFERENCE)
            self.force = self.inbox[C.TOPIC_DAMPER_FORCE]
            self.ref = self.inbox[C.TOPIC_REFERENCE]
        self.energy = [0.0, 0.0, 0.0]
        self.last = [0.0, 0.0, 0.0]
        self.dt = C.DT
        self.start_when_ready()

    def _inputs(self, k: int) -> tuple[float, float] | None:
        if self.mode == 'hil':
            if k not in self.meas:
                return None
            _, omega, torque = self.meas.pop(k)
            return -torque / self.tau_qc, omega * self.tau_qc
        if k not in self.force or k not in self.ref:
            return None
        force = self.force.pop(k)[2]
        return force, self.ref.pop(k)[2] * self.tau_qc

    def try_step(self) -> None:
        if not self.started:
            return
        while self.k < self.n_steps:
            k = self.k
            got = self._inputs(k)
            if got is None:
                return
            pw = self.machine.power(got[0], got[1])
            powers = (float(pw.p_mech), float(pw.p_elec), float(pw.p_loss))
            for j, p in enumerate(powers):
                if k > 0:
                    self.energy[j] += 0.5 * (self.last[j] + p) * self.dt
                self.last[j] = p
                self.pubs[j](k, power=p, energy=self.energy[j])
            self.k = k + 1


def main(args: list[str] | None = None) -> None:
    run_node(PowerMonitorNode, args)
