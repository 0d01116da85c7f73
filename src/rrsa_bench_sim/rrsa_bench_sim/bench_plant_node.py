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

from rrsa_msgs_py import contract as C
from rrsa_msgs_py.exit_codes import ExitCode
from rrsa_msgs_py.lockstep import LockstepNode, run_node

from .bench import BenchParams, BenchPlant
from .interlock import Interlock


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
        self.start_when_ready()

    def _outputs(self, k: int) -> None:
        new = self.take_pending('bench', BenchParams)
        if new is not None:
            old = self.plant.params.damping
            self.plant.set_params(new)
            self.interlock.params = new
            # An event only for a new damping: another bench parameter (interlocks, limits) changes
            # nothing the damping's readers see, and a "1500 -> 1500" event would read as a change.
            if new.damping != old:
                self.pub_damping.publish(C.CODECS[C.TOPIC_DAMPING].encode(k, damping=new.damping, step=float(k), previous=old))
                self.get_logger().info(f'damping {old:g} -> {new.damping:g} Ns/m from step {k}')
            else:
                self.get_logger().info(f'bench parameters changed from step {k} (damping {old:g} Ns/m unchanged)')
        b = self.plant.output()
        self.pub_measured(k, theta_out=b.theta_out, omega_out=b.omega_out, torque=b.rrsa_torque)
        self.pub_load_cell(k, load_cell=b.load_cell)
        self.pub_current(k, current=b.rrsa_current)

    def on_start(self) -> None:
        d = self.plant.params.damping
        self.pub_damping.publish(C.CODECS[C.TOPIC_DAMPING].encode(0, damping=d, step=0.0, previous=d))
        self._outputs(0)

    def try_step(self) -> None:
        if not self.started:
            return
        while self.k in self.current and self.k in self.ref:
            i, request, _ = self.current.pop(self.k)
            theta_ref = self.ref.pop(self.k)[0]
            b = self.plant.output()
            trip = self.interlock.check(self.k, i, request, theta_ref, b.theta_out, b.load_cell)
            if trip is not None:
                # Current forced to zero, piston at rest. Step k is the run's last, as in the engine:
                # no outputs of step k+1, so no node computes (and the bag holds) a step after the trip.
                self.plant.bring_to_rest()
                self.plant.advance(0.0)
                self.stop_with(ExitCode.TRIPPED, f'TRIP: {trip.message}')
            self.plant.advance(i)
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
