"""bench_plant node: the simulated hydraulic bench with the RRSA, stepped by the Kollmorgen current.

Step k: publishes /rrsa/measured(k) (theta_out, speed, RRSA torque), /bench/load_cell(k)
and /rrsa/current(k) from its state; on /kollmorgen/current(k) and /rrsa/reference(k) it
checks the interlocks and advances to k+1. A damping change accepted while step k is in
progress acts from step k+1 (outputs and dynamics) and is announced on /bench/damping
stamped with that step; a change of another bench parameter (``interlocks``, a limit) is no damping
event.

On an interlock trip at step k the current is forced to zero, the piston is brought to rest, the
cause and the step go out on /diagnostics at ERROR (values ``trip_cause``, ``trip_step``,
``trip_time_s``; recorded in the bag), and the node exits with :attr:`ExitCode.TRIPPED` (4) so that
the run stops. Step k is the run's last (no outputs of k+1), as in the in-process engine.
"""

from __future__ import annotations

from collections.abc import Callable

from rrsa_msgs_py import contract as C
from rrsa_msgs_py.exit_codes import ExitCode
from rrsa_msgs_py.lockstep import Frame, LockstepNode, run_node

from .bench import BenchParams, BenchPlant
from .interlock import Interlock, Trip


class BenchStep:
    """The bench's step (the node's in its own process and the composed loop's), on the slots of
    :class:`Frame`. :meth:`outputs` (start of step k): applies an accepted parameter change (``take``:
    the node's hand-over, None if none) and writes /rrsa/measured, /bench/load_cell, /rrsa/current of
    step k from the state; :meth:`advance` (end of step k): checks the interlocks with
    /kollmorgen/current(k) and /rrsa/reference(k) and advances the plant (on a trip: current zero,
    piston at rest, the trip returned)."""

    def __init__(self, plant: BenchPlant, interlock: Interlock, take: Callable[[], BenchParams | None], frame: Frame) -> None:
        self.plant = plant
        self.interlock = interlock
        self.take = take
        self.values = frame.values
        ix = frame.index
        self.i_meas = (ix(C.TOPIC_MEASURED, 'theta_out'), ix(C.TOPIC_MEASURED, 'omega_out'), ix(C.TOPIC_MEASURED, 'torque'))
        self.i_lc = ix(C.TOPIC_LOAD_CELL, 'load_cell')
        self.i_cur = ix(C.TOPIC_RRSA_CURRENT, 'current')
        self.i_koll = (ix(C.TOPIC_KOLLMORGEN_CURRENT, 'current'), ix(C.TOPIC_KOLLMORGEN_CURRENT, 'current_request'))
        self.i_ref = ix(C.TOPIC_REFERENCE, 'theta_ref')

    def outputs(self) -> tuple[float, float] | None:
        """Step k's outputs; ``(old, new)`` damping if a parameter change acts from this step (``old ==
        new`` when another bench parameter changed: see :func:`is_damping_event`)."""
        change = None
        new = self.take()
        if new is not None:
            change = (self.plant.params.damping, new.damping)
            self.plant.set_params(new)
            self.interlock.params = new
        b = self.plant.output()
        v, i = self.values, self.i_meas
        v[i[0]], v[i[1]], v[i[2]] = b.theta_out, b.omega_out, b.rrsa_torque
        v[self.i_lc] = b.load_cell
        v[self.i_cur] = b.rrsa_current
        return change

    def advance(self, k: int) -> Trip | None:
        v = self.values
        i, request = v[self.i_koll[0]], v[self.i_koll[1]]
        b = self.plant.output()
        trip = self.interlock.check(k, i, request, v[self.i_ref], b.theta_out, b.load_cell)
        if trip is not None:
            # Current forced to zero, piston at rest. Step k is the run's last, as in the engine.
            self.plant.bring_to_rest()
            self.plant.advance(0.0)
            return trip
        self.plant.advance(i)
        return None


def is_damping_event(old: float, new: float) -> bool:
    """Whether a bench parameter change is a damping event. Another bench parameter (interlocks, limits)
    changes nothing the damping's readers see, and a "1500 -> 1500" event would read as a change."""
    return new != old


def unchanged_line(k: int, damping: float) -> str:
    """The log line of a bench parameter change that leaves the damping as it is."""
    return f'bench parameters changed from step {k} (damping {damping:g} Ns/m unchanged)'


def damping_message(k: int, new: float, old: float) -> bytes:
    """/bench/damping of a damping ``new`` acting from step ``k`` (``old`` before)."""
    return C.CODECS[C.TOPIC_DAMPING].encode(k, damping=new, step=float(k), previous=old)


class BenchPlantNode(LockstepNode):
    def __init__(self) -> None:
        super().__init__(C.NODE_BENCH_PLANT)
        params = self.declare_section('bench', BenchParams, runtime=True)
        self.plant = BenchPlant(params, C.DT)
        self.interlock = Interlock(params, C.DT)
        self.pub_measured = self.loop_publisher(C.TOPIC_MEASURED, 3)
        self.pub_load_cell = self.loop_publisher(C.TOPIC_LOAD_CELL, 2)
        self.pub_current = self.loop_publisher(C.TOPIC_RRSA_CURRENT, 1)
        spec = C.topic(C.TOPIC_DAMPING)
        self.pub_damping = self.create_publisher(spec.msg_class, C.TOPIC_DAMPING, C.qos_profile(spec.qos_spec))
        self.loop_subscription(C.TOPIC_KOLLMORGEN_CURRENT)
        self.loop_subscription(C.TOPIC_REFERENCE)
        self.current = self.inbox[C.TOPIC_KOLLMORGEN_CURRENT]
        self.ref = self.inbox[C.TOPIC_REFERENCE]
        self.step = BenchStep(self.plant, self.interlock, lambda: self.take_pending('bench', BenchParams), self.frame)
        self.start_when_ready()

    def announce(self, k: int, old: float, new: float, log: bool = True) -> None:
        """A damping ``new`` acts from step ``k``: /bench/damping and (a change) one log line."""
        self.pub_damping.publish(damping_message(k, new, old))
        if log:
            self.get_logger().info(f'damping {old:g} -> {new:g} Ns/m from step {k}')

    def _outputs(self, k: int) -> None:
        change = self.step.outputs()
        if change is not None and is_damping_event(*change):
            self.announce(k, *change)
        elif change is not None:
            self.get_logger().info(unchanged_line(k, change[0]))
        self.pub_measured(k)
        self.pub_load_cell(k)
        self.pub_current(k)

    def on_start(self) -> None:
        d = self.plant.params.damping
        self.announce(0, d, d, log=False)
        self._outputs(0)

    def try_step(self) -> None:
        if not self.started:
            return
        put = self.frame.put
        while self.k in self.current and self.k in self.ref:
            put(C.TOPIC_KOLLMORGEN_CURRENT, self.current.pop(self.k))
            put(C.TOPIC_REFERENCE, self.ref.pop(self.k))
            trip = self.step.advance(self.k)
            if trip is not None:
                # No outputs of step k+1, so no node computes (and the bag holds) a step after the trip.
                self.stop_with(ExitCode.TRIPPED, f'TRIP: {trip.message}')
            self.k += 1
            if self.k >= self.n_steps:
                return
            self._outputs(self.k)

    def diag_level(self) -> tuple[int, str]:
        level, msg = super().diag_level()
        if self.interlock.warnings and level == 0:
            return 1, '; '.join(sorted(self.interlock.warnings))
        return level, msg

    def diag_values(self) -> dict[str, object]:
        values: dict[str, object] = {'damping_ns_per_m': self.plant.params.damping}
        trip = self.interlock.trip
        if trip is not None:  # what rrsa_hil.bag.reader.read_trip takes from the bag
            values.update(trip_cause=trip.cause, trip_step=trip.step, trip_time_s=repr(trip.time))
        return values


def main(args: list[str] | None = None) -> None:
    run_node(BenchPlantNode, args)
