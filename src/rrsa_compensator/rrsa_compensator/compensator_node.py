"""compensator node: Kollmorgen PID with the bench compensator in front of it.

Step k: on /rrsa/reference(k) and /rrsa/measured(k) it publishes /kollmorgen/current(k)
(x: saturated command, y: request before saturation). The compensator is designed from the
nominal bench model (bench_plant defaults, or ``design_model``) at ``design_damping``; changing
kind, f_cut, design_damping or the gains re-designs it from the next step.

/bench/damping (latched; bench_plant announces the value of step 0 and each change, stamped with
the step it acts from) is taken on the hot path: before computing step k the node applies every
announcement for a step <= k (``KollmorgenController.observe_damping``), so a ``scheduled``
compensator switches at the step the bench's damping changes, as in the engine. bench_plant sends
the announcement of step k before its /rrsa/measured(k), on the same participant, so it arrives
first on one host (DDS orders one writer's samples, not two topics': across hosts a lost and resent
announcement could come after /rrsa/measured(k)); a ``scheduled`` compensator also waits for the
announcement of step 0 before its step 0. An announcement that still arrives after its step is
applied at once and, for a scheduled compensator, logged as an error with both steps (the run then
differs from the engine from there on) and counted in /diagnostics (``late_damping``).
"""

from __future__ import annotations

from collections.abc import Callable

from rrsa_msgs_py import contract as C
from rrsa_msgs_py.lockstep import Frame, LockstepNode, run_node

from .controller import ControllerParams, KollmorgenController


class CompensatorStep:
    """The compensator's step (the node's in its own process and the composed loop's), on the slots of
    :class:`Frame`: applies the damping announcements due (:meth:`note_damping`) and an accepted
    parameter change (``take``), reads /rrsa/reference(k) and /rrsa/measured(k), writes
    /kollmorgen/current(k). ``log(level, text)``: where its rare log lines go."""

    def __init__(
        self,
        ctrl: KollmorgenController,
        take: Callable[[], ControllerParams | None],
        log: Callable[[str, str], None],
        frame: Frame,
    ) -> None:
        self.ctrl = ctrl
        self.take = take
        self.log = log
        #: (step it acts from, damping Ns/m) announced and not applied yet.
        self.damping_due: list[tuple[int, float]] = []
        self.damping_seen = False
        self.late_damping = 0
        self.peak = 0.0
        self.values = frame.values
        ix = frame.index
        self.i_ref = ix(C.TOPIC_REFERENCE, 'theta_ref')
        self.i_out = ix(C.TOPIC_MEASURED, 'theta_out')
        self.i_cur = tuple(ix(C.TOPIC_KOLLMORGEN_CURRENT, f) for f in ('current', 'current_request', 'target'))

    def note_damping(self, k: int, value: float) -> None:
        """The bench's damping is ``value`` from step ``k`` on."""
        self.damping_due.append((k, value))
        self.damping_due.sort()
        self.damping_seen = True

    @property
    def ready(self) -> bool:
        """Whether the step can be computed: a ``scheduled`` design needs the damping of step 0."""
        return self.damping_seen or self.ctrl.params.kind != 'scheduled'

    def _apply_damping(self, k: int) -> None:
        due = self.damping_due
        while due and due[0][0] <= k:
            step, value = due.pop(0)
            if step < k and self.ctrl.params.kind == 'scheduled':  # the others only note the value
                self.late_damping += 1
                self.log(
                    'error',
                    f'/bench/damping {value:g} Ns/m for step {step} arrived at step {k}: applied {k - step} steps late '
                    '(the engine applies it at its step)',
                )
            self.ctrl.observe_damping(value)

    def step(self, k: int) -> None:
        if self.damping_due:
            self._apply_damping(k)
        new = self.take()
        if new is not None:
            self.ctrl.set_params(new)
            self.log('info', f'controller parameters changed from step {k}')
        v = self.values
        c = self.ctrl.step(v[self.i_ref], v[self.i_out])
        i = self.i_cur
        v[i[0]], v[i[1]], v[i[2]] = c.current, c.current_request, c.target
        a = abs(c.current)
        if a > self.peak:
            self.peak = a


class CompensatorNode(LockstepNode):
    def __init__(self) -> None:
        super().__init__(C.NODE_COMPENSATOR)
        params = self.declare_section('controller', ControllerParams, runtime=True)
        self.ctrl = KollmorgenController(params, None, C.DT)
        self.pub_current = self.loop_publisher(C.TOPIC_KOLLMORGEN_CURRENT, 2)
        self.loop_subscription(C.TOPIC_REFERENCE)
        self.loop_subscription(C.TOPIC_MEASURED)
        self.ref = self.inbox[C.TOPIC_REFERENCE]
        self.meas = self.inbox[C.TOPIC_MEASURED]
        self.step = CompensatorStep(self.ctrl, lambda: self.take_pending('controller', ControllerParams), self.log, self.frame)
        dec = C.CODECS[C.TOPIC_DAMPING].decode

        def note_damping(buf: bytes) -> None:
            try:
                k, value, _, _ = dec(buf)
            except ValueError as exc:  # e.g. a hand-typed `ros2 topic pub`: the bench's own never is
                self.get_logger().error(f'/bench/damping message refused: {exc}')
                return
            self.step.note_damping(k, value)

        def on_damping(buf: bytes) -> None:
            note_damping(buf)
            self.try_step()

        self._note_damping = note_damping
        # Composed, the loop hands the bench's damping to the step directly (no message).
        self._damping_sub = None if self.in_loop else self.fast_subscription(C.TOPIC_DAMPING, on_damping)
        self.start_when_ready()

    def log(self, level: str, text: str) -> None:
        """One log line of the node at ``level`` (``info``, ``error``)."""
        getattr(self.get_logger(), level)(text)

    def _drain_damping(self) -> None:
        """Take what /bench/damping holds now: the wait set may hand this node /rrsa/measured(k)
        before the announcement of step k that arrived ahead of it (seen: one step late)."""
        sub = self._damping_sub
        while sub is not None:
            got = sub.handle.take_message(sub.msg_type, True)
            if got is None:
                return
            self._note_damping(got[0])

    def try_step(self) -> None:
        if not self.started:
            return
        put = self.frame.put
        while self.k in self.ref and self.k in self.meas:
            k = self.k
            # Every kind (a change to scheduled may land at this step); one empty take costs ~2 us.
            self._drain_damping()
            if not self.step.ready:
                return  # its design needs the damping of step 0 (on_damping steps again)
            put(C.TOPIC_REFERENCE, self.ref.pop(k))
            put(C.TOPIC_MEASURED, self.meas.pop(k))
            self.step.step(k)
            self.pub_current(k)
            self.k = k + 1

    def diag_level(self) -> tuple[int, str]:
        level, msg = super().diag_level()
        limit = self.ctrl.params.current_limit
        peak = self.step.peak
        if level == 0 and peak > 0.8 * limit:
            level, msg = 1, f'Kollmorgen current near its limit (peak {peak:.1f} A of {limit:g} A since last report)'
        return level, msg

    def diag_values(self) -> dict[str, object]:
        ctrl = self.ctrl
        out: dict[str, object] = {'current_peak_a': f'{self.step.peak:.2f}', 'current_limit_a': ctrl.params.current_limit}
        if ctrl.params.kind in ('scheduled', 'adaptive'):
            out['late_damping'] = self.step.late_damping
            out['design_switches'] = ctrl.switches
            if ctrl.ats is not None:
                c = ctrl.ats.coefficients
                out.update(ats_a0=repr(c.a0), ats_a1=repr(c.a1), ats_a2=repr(c.a2), ats_updates=ctrl.ats.updates)
        self.step.peak = 0.0
        return out


def main(args: list[str] | None = None) -> None:
    run_node(CompensatorNode, args)
