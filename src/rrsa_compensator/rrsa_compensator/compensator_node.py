"""compensator node: Kollmorgen PID with the bench compensator in front of it.

Step k: on /rrsa/reference(k) and /rrsa/measured(k) it publishes /kollmorgen/current(k)
(x: saturated command, y: request before saturation). The compensator is designed from the
nominal bench model (bench_plant defaults) at ``design_damping``; changing kind, f_cut,
design_damping or the gains re-designs it from the next step.
"""

from __future__ import annotations

from rrsa_msgs_py import contract as C
from rrsa_msgs_py.lockstep import LockstepNode, run_node

from .controller import ControllerParams, KollmorgenController


class CompensatorNode(LockstepNode):
    def __init__(self) -> None:
        super().__init__(C.NODE_COMPENSATOR)
        params = self.declare_section('controller', ControllerParams, runtime=True)
        self.ctrl = KollmorgenController(params, None, C.DT)
        self.pub_current = self.loop_publisher(C.TOPIC_KOLLMORGEN_CURRENT, 2)
        self.loop_subscription(C.TOPIC_REFERENCE)
        self.loop_subscription(C.TOPIC_MEASURED)
        self.ref = self.inbox[C.TOPIC_REFERENCE]
        self.peak = 0.0
        self.meas = self.inbox[C.TOPIC_MEASURED]
        self.start_when_ready()

    def try_step(self) -> None:
        if not self.started:
            return
        while self.k in self.ref and self.k in self.meas:
            k = self.k
            new = self.take_pending('controller', ControllerParams)
            if new is not None:
                self.ctrl.set_params(new)
                self.get_logger().info(f'controller parameters changed from step {k}')
            theta_ref = self.ref.pop(k)[0]
            theta_out = self.meas.pop(k)[0]
            c = self.ctrl.step(theta_ref, theta_out)
            self.pub_current(k, current=c.current, current_request=c.current_request, target=c.target)
            self.peak = max(self.peak, abs(c.current))
            self.k = k + 1

    def diag_level(self) -> tuple[int, str]:
        level, msg = super().diag_level()
        limit = self.ctrl.params.current_limit
        if level == 0 and self.peak > 0.8 * limit:
            level, msg = 1, f'Kollmorgen current near its limit (peak {self.peak:.1f} A of {limit:g} A since last report)'
        return level, msg

    def diag_values(self) -> dict[str, object]:
        out = {'current_peak_a': f'{self.peak:.2f}', 'current_limit_a': self.ctrl.params.current_limit}
        self.peak = 0.0
        return out


def main(args: list[str] | None = None) -> None:
    run_node(CompensatorNode, args)
