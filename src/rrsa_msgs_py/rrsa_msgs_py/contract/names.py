"""Names of the graph: nodes (and the packages that hold them), graph modes, joints, frame ids."""

from __future__ import annotations

#: Node (and executable) names; ``ros2 run PACKAGE EXECUTABLE`` with PACKAGE from NODE_PACKAGES.
NODE_ROAD_PROFILE = 'road_profile'
NODE_QUARTER_CAR = 'quarter_car'
NODE_COMPENSATOR = 'compensator'
NODE_RRSA_CONTROLLER = 'rrsa_controller'
NODE_BENCH_PLANT = 'bench_plant'
#: The real bench's I/O node (a managed node), in bench_plant's place when the bench is in the loop.
NODE_BENCH_IO = 'bench_io'
NODE_POWER_MONITOR = 'power_monitor'
NODE_RECORDER = 'recorder'

NODE_PACKAGES: dict[str, str] = {
    NODE_ROAD_PROFILE: 'rrsa_qcm',
    NODE_QUARTER_CAR: 'rrsa_qcm',
    NODE_COMPENSATOR: 'rrsa_compensator',
    NODE_RRSA_CONTROLLER: 'rrsa_compensator',
    NODE_BENCH_PLANT: 'rrsa_bench_sim',
    NODE_BENCH_IO: 'rrsa_bench_sim',
    NODE_POWER_MONITOR: 'rrsa_bench_sim',
    NODE_RECORDER: 'rrsa_hil',
}

#: Graph modes: 'hil' (quarter car + bench), 'vehicle' (quarter car + RRSA strategy, no bench).
MODES = ('hil', 'vehicle')

#: Joint names.
JOINT_RRSA = 'rrsa'
JOINT_ROAD = 'road'
JOINT_SPRUNG = 'sprung'
JOINT_UNSPRUNG = 'unsprung'
JOINT_TYRE = 'tyre'
QC_JOINTS = (JOINT_SPRUNG, JOINT_UNSPRUNG, JOINT_TYRE)

#: Frame ids (header.frame_id).
FRAME_ROAD = 'road'
FRAME_RRSA = 'rrsa'
FRAME_LOAD_CELL = 'load_cell'
FRAME_SUSPENSION = 'suspension'
FRAME_QUARTER_CAR = 'quarter_car'
FRAME_KOLLMORGEN = 'kollmorgen'
FRAME_POWER = 'power_monitor'
FRAME_BENCH = 'bench_plant'
FRAME_BENCH_IO = 'bench_io'
