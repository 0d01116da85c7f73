"""The loop nodes of the graph in one process: ROS 2 composition for rclpy (``ros2 run rrsa_hil graph``).

``graph [--mode hil|vehicle] [--recorder] --ros-args --params-file FILE`` builds the nodes of a run
(:data:`LOOP_NODES`: road_profile, quarter_car, compensator + bench_plant or rrsa_controller,
power_monitor; the recorder too with ``--recorder``) in one rclpy context and spins them on one
loop (:func:`rrsa_msgs_py.lockstep.spin_nodes`). Each is the very node class its own executable
runs, under its own name, with its own parameters from the same parameter file: ``ros2 node
list``, ``ros2 param set /bench_plant damping ...`` and ``ros2 topic echo`` see the same graph
as with one process per node, and the bag is the same.

Why: every message between two processes costs two context switches and a trip through the
DDS shared-memory transport; on the lab's 2-core PC the six processes of the graph saturate
both cores with that alone. In one process Fast DDS hands a sample to a local reader directly
(intra-process delivery), and the loop needs no scheduler to go round. The recorder is best
left in its own process (the default: it then has the second core to itself).

A node whose run is complete leaves (its name leaves the graph) while the others go on; the
process exits 0 when all have left. A fault of one node (a trip, a watchdog) ends the process
with that node's exit code, after one stderr line naming it (``[graph] node bench_plant
tripped: TRIP: ...``) that the run script reads; the recorder, when composed, first takes what
the others had sent, then closes the bag.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from rclpy.node import Node

from rrsa_bench_sim.bench_plant_node import BenchPlantNode
from rrsa_bench_sim.power_monitor_node import PowerMonitorNode
from rrsa_compensator.compensator_node import CompensatorNode
from rrsa_compensator.rrsa_controller_node import RrsaControllerNode
from rrsa_hil.nodes.recorder import RecorderNode
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.exit_codes import ExitCode
from rrsa_msgs_py.lockstep import run_nodes
from rrsa_qcm.quarter_car_node import QuarterCarNode
from rrsa_qcm.road_profile_node import RoadProfileNode

#: The console script's name (``ros2 run rrsa_hil graph``); also the name of its log in a run.
EXECUTABLE = 'graph'

#: Node name -> class, per mode, in the order they are built (sinks first: they are subscribed
#: when the step driver, last, starts). The recorder, with ``--recorder``, is built before them all.
LOOP_NODES: dict[str, dict[str, Callable[[], Node]]] = {
    'hil': {
        C.NODE_POWER_MONITOR: PowerMonitorNode,
        C.NODE_BENCH_PLANT: BenchPlantNode,
        C.NODE_COMPENSATOR: CompensatorNode,
        C.NODE_QUARTER_CAR: QuarterCarNode,
        C.NODE_ROAD_PROFILE: RoadProfileNode,
    },
    'vehicle': {
        C.NODE_POWER_MONITOR: PowerMonitorNode,
        C.NODE_RRSA_CONTROLLER: RrsaControllerNode,
        C.NODE_QUARTER_CAR: QuarterCarNode,
        C.NODE_ROAD_PROFILE: RoadProfileNode,
    },
}


def factories(mode: str, recorder: bool) -> list[Callable[[], Node]]:
    """The node classes of a composed process, in build order."""
    return ([RecorderNode] if recorder else []) + list(LOOP_NODES[mode].values())


def main(args: list[str] | None = None) -> None:
    argv = list(sys.argv if args is None else args)
    # Our own options come before --ros-args (rclpy takes everything from --ros-args on).
    cut = argv.index('--ros-args') if '--ros-args' in argv else len(argv)
    ap = argparse.ArgumentParser(prog=f'ros2 run rrsa_hil {EXECUTABLE}', description=__doc__.split('\n')[0])
    ap.add_argument('--mode', choices=C.MODES, default='hil', help='loop nodes of this mode (default hil)')
    ap.add_argument('--recorder', action='store_true', help='the recorder in this process too')
    opts = ap.parse_args(argv[1:cut])
    run_nodes(
        factories(opts.mode, opts.recorder),
        argv,
        interrupted=ExitCode.INTERRUPTED if opts.recorder else ExitCode.OK,
        drain=(C.NODE_RECORDER,),
    )
