"""power_monitor node: mechanical and electric power of the RRSA and its losses, per step.

hil: from /rrsa/measured(k) (RRSA torque T and speed w at the RRSA shaft: the suspension
sees F = -T / tau_qc at v = w tau_qc). vehicle: from /quarter_car/damper_force(k) and
/rrsa/reference(k). Publishes /power/mech, /power/elec, /power/loss (x: power W, y: energy
since step 0 by the trapezoidal rule J). It is outside the loop: nothing waits for it.
"""

from __future__ import annotations

from rrsa_msgs_py import contract as C
from rrsa_msgs_py.lockstep import Frame, LockstepNode, run_node

from .rrsa_electric import RrsaMachine, RrsaParams

POWER_TOPICS = (C.TOPIC_POWER_MECH, C.TOPIC_POWER_ELEC, C.TOPIC_POWER_LOSS)


class PowerStep:
    """The power monitor's step (the node's in its own process and the composed loop's), on the slots of
    :class:`Frame`: the RRSA's force and speed of step k (hil: /rrsa/measured; vehicle:
    /quarter_car/damper_force and /rrsa/reference) to /power/mech, /power/elec, /power/loss of step k
    (power, energy since step 0 by the trapezoidal rule)."""

    def __init__(self, machine: RrsaMachine, tau_qc: float, mode: str, frame: Frame) -> None:
        self.machine = machine
        self.tau_qc = tau_qc
        self.hil = mode == 'hil'
        self.energy = [0.0, 0.0, 0.0]
        self.last = [0.0, 0.0, 0.0]
        self.dt = C.DT
        self.values = frame.values
        ix = frame.index
        self.i_omega, self.i_torque = ix(C.TOPIC_MEASURED, 'omega_out'), ix(C.TOPIC_MEASURED, 'torque')
        self.i_force, self.i_omref = ix(C.TOPIC_DAMPER_FORCE, 'force'), ix(C.TOPIC_REFERENCE, 'omega_ref')
        self.i_out = tuple((ix(t, 'power'), ix(t, 'energy')) for t in POWER_TOPICS)

    def step(self, k: int) -> None:
        v = self.values
        if self.hil:
            force, speed = -v[self.i_torque] / self.tau_qc, v[self.i_omega] * self.tau_qc
        else:
            force, speed = v[self.i_force], v[self.i_omref] * self.tau_qc
        pw = self.machine.power(force, speed)
        energy, last = self.energy, self.last
        for j, p in enumerate((float(pw.p_mech), float(pw.p_elec), float(pw.p_loss))):
            if k > 0:
                energy[j] += 0.5 * (last[j] + p) * self.dt
            last[j] = p
            ip, ie = self.i_out[j]
            v[ip], v[ie] = p, energy[j]


class PowerMonitorNode(LockstepNode):
    def __init__(self) -> None:
        super().__init__(C.NODE_POWER_MONITOR)
        self.rrsa = self.declare_section('rrsa', RrsaParams)
        self.machine = RrsaMachine(self.rrsa)
        self.tau_qc = self.rrsa.tau_qc
        self.pubs = [self.loop_publisher(t, 1) for t in POWER_TOPICS]
        self.inputs = (C.TOPIC_MEASURED,) if self.mode == 'hil' else (C.TOPIC_DAMPER_FORCE, C.TOPIC_REFERENCE)
        for t in self.inputs:
            self.loop_subscription(t)
        self.step = PowerStep(self.machine, self.tau_qc, self.mode, self.frame)
        self.start_when_ready()

    def try_step(self) -> None:
        if not self.started:
            return
        boxes = [(t, self.inbox[t]) for t in self.inputs]
        put = self.frame.put
        while self.k < self.n_steps:
            k = self.k
            if not all(k in box for _, box in boxes):
                return
            for t, box in boxes:
                put(t, box.pop(k))
            self.step.step(k)
            for pub in self.pubs:
                pub(k)
            self.k = k + 1


def main(args: list[str] | None = None) -> None:
    run_node(PowerMonitorNode, args)
