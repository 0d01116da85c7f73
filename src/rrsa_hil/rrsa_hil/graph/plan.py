"""What a run starts: its nodes, their parameters, their command lines.

Pure functions of the run's configuration (no process is started here): :func:`nodes_for` (which
nodes, recorder first), :func:`node_parameters` (the run's ``params.yaml``),
:func:`live_view_parameters`, :func:`check_nodes` (a ``--nodes`` list) and :func:`command` (``ros2 run``
or the installed executable).
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rrsa_bench_sim.bench_io import INTERLOCK_PARAMS
from rrsa_hil.bag.runfiles import PARAMS_FILE, RESERVE_FILE, STATS_FILE
from rrsa_hil.config.run import RunConfig
from rrsa_hil.errors import HilError
from rrsa_hil.output import UsageError
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.envvars import NO_ROS2CLI_ENV

#: The workspace (its install/ holds the executables when ``ros2`` is not on PATH; runs/ the default --out).
ROOT = Path(__file__).resolve().parents[4]

#: Every node name of the graph (both modes): any of these alive on the domain belongs to another run.
GRAPH_NODES = (
    C.NODE_RECORDER,
    C.NODE_POWER_MONITOR,
    C.NODE_BENCH_PLANT,
    C.NODE_BENCH_IO,
    C.NODE_COMPENSATOR,
    C.NODE_RRSA_CONTROLLER,
    C.NODE_QUARTER_CAR,
    C.NODE_ROAD_PROFILE,
)
#: The live view's executable (package rrsa_hil): not a loop node, started only with ``--live``.
LIVE_VIEW = 'live_view'
#: The live view's parameter file in the run's logs (the run's params.yaml travels with the bag).
LIVE_VIEW_PARAMS = 'live_view_params.yaml'
#: The composed graph's executable (package rrsa_hil, :mod:`rrsa_hil.nodes.composed`): the loop
#: nodes (``--compose loop``), or the loop nodes and the recorder (``--compose all``), in one process.
COMPOSED = 'graph'
#: Chunk compressions of the recorder's MCAP bag (its parameter ``compression``).
COMPRESSIONS = ('zstd', 'none')
#: ``--compose`` choices: what goes into the one process.
COMPOSE_MODES = ('loop', 'all')


def nodes_for(mode: str, bench: bool = False) -> list[str]:
    """Nodes of a run, recorder first (it must be subscribed before step 0); ``bench``: the real bench
    (bench_io) in bench_plant's place."""
    plant = C.NODE_BENCH_IO if bench else C.NODE_BENCH_PLANT
    loop = [plant, C.NODE_COMPENSATOR] if mode == 'hil' else [C.NODE_RRSA_CONTROLLER]
    return [C.NODE_RECORDER, C.NODE_POWER_MONITOR, *loop, C.NODE_QUARTER_CAR, C.NODE_ROAD_PROFILE]


def bag_compression(compression: str | None, rate: float | None) -> str:
    """The bag's chunk compression: ``compression``, or by default zstd, none when paced (``rate``).

    Why none when paced: compressing a 256 KiB chunk holds the recorder's thread ~1-2 ms; composed at
    real time that made 3x more late steps (README "Speed")."""
    if compression is not None:
        return compression
    return 'none' if rate else 'zstd'


def node_parameters(
    cfg: RunConfig,
    bag: Path,
    storage: str,
    stall_timeout: float,
    start_timeout: float = 60.0,
    rate: float | None = None,
    compression: str | None = None,
    bench: str | None = None,
) -> dict[str, dict[str, Any]]:
    """node -> ros__parameters for a run (``rate``: the pace, for the step driver and the recorder; None: full
    speed; ``compression``: the bag's chunk compression, :func:`bag_compression`; ``bench``: the bench's
    ``udp://HOST:PORT``, bench_io in bench_plant's place). The values are taken as given:
    :class:`rrsa_hil.graph.options.GraphOptions` checked them."""
    run = {'mode': cfg.mode, 'duration': float(cfg.duration), 'use_sim_time': True}
    pace = {'rate': float(rate or 0.0)}
    by = cfg.node_parameters()
    folder = bag.parent
    out = {
        C.NODE_ROAD_PROFILE: {**run, **pace, **by['road_profile']},
        C.NODE_QUARTER_CAR: {**run, 'vehicle': cfg.vehicle, 'tau_bench': cfg.bench.tau_bench, **by['quarter_car']},
        C.NODE_BENCH_PLANT: {**run, **by['bench_plant']},
        C.NODE_COMPENSATOR: {**run, **by['compensator']},
        C.NODE_RRSA_CONTROLLER: {**run, **by['rrsa_controller'], **by['power_monitor']},
        C.NODE_POWER_MONITOR: {**run, **by['power_monitor']},
        C.NODE_BENCH_IO: {
            'duration': float(cfg.duration),
            'bench': bench or '',
            'damping': float(cfg.bench.damping),
            'rrsa_kt': float(cfg.bench.rrsa_kt),
            'gearbox_ratio': float(cfg.bench.gearbox_ratio),
            # As bench_plant's start gate: the compensator, the power monitor and the recorder on
            # /rrsa/measured; the quarter car and the recorder on /bench/load_cell.
            'measured_subscribers': 3,
            'load_cell_subscribers': 2,
            'exit_on_trip': True,
            # bench_plant's interlock thresholds (their home): bench_io checks them on the real readings.
            **{n: by['bench_plant'][n] for n in INTERLOCK_PARAMS},
        },
        C.NODE_RECORDER: {
            **run,
            'bag': str(bag),
            'storage': storage,
            'stall_timeout': stall_timeout,
            'start_timeout': start_timeout,
            'stats_file': str(folder / STATS_FILE),
            # Disk full: the recorder frees this reserve for its last line and the repair; it copies the run's
            # parameters into the bag as soon as it is created (see nodes/recorder.py).
            'reserve_file': str(folder / RESERVE_FILE),
            'run_params': str(folder / PARAMS_FILE),
            'compression': bag_compression(compression, rate),
            'comfort_weighting': cfg.comfort_weighting,
            **pace,
        },
    }
    return {n: {'ros__parameters': p} for n, p in out.items() if n in nodes_for(cfg.mode, bench is not None)}


def live_view_parameters(cfg: RunConfig, port: int) -> dict[str, dict[str, Any]]:
    """ros__parameters of the live view (its own file: the run's params.yaml travels with the bag)."""
    limit = float(cfg.controller.current_limit)
    return {LIVE_VIEW: {'ros__parameters': {'mode': cfg.mode, 'port': int(port), 'current_limit': limit, 'use_sim_time': True}}}


def check_nodes(nodes: Sequence[str] | None, mode: str, compose: str | None = None, bench: bool = False) -> None:
    """Refuse (:class:`UsageError`, naming the name and the valid ones) a ``--nodes`` list with a name
    that is not a node of a ``mode`` run, an empty one, or one with ``--compose`` (a split graph runs a
    process per node: the composed executable builds the whole loop)."""
    if nodes is None:
        return
    every = nodes_for(mode, bench)
    unknown = [n for n in nodes if n not in every]
    if unknown or not nodes:
        what = f'unknown node {", ".join(repr(n) for n in unknown)}' if unknown else 'no node named'
        msg = f'--nodes: {what} (the nodes of a {mode} run: {", ".join(every)})'
        raise UsageError(msg)
    if compose is not None and set(nodes) != set(every):
        msg = '--compose cannot be combined with --nodes: a graph split across hosts runs one process per node'
        raise UsageError(msg)


def command(node: str, params_file: Path, options: Sequence[str] = ()) -> list[str]:
    """``ros2 run`` command line of a node (or of :data:`LIVE_VIEW`, :data:`COMPOSED`), or the
    installed executable itself; ``options`` go before ``--ros-args``."""
    pkg = 'rrsa_hil' if node in (LIVE_VIEW, COMPOSED) else C.NODE_PACKAGES[node]
    tail = [*options, '--ros-args', '--params-file', str(params_file)]
    if shutil.which('ros2') and not os.environ.get(NO_ROS2CLI_ENV):
        return ['ros2', 'run', pkg, node, *tail]
    exe = ROOT / 'install' / pkg / 'lib' / pkg / node
    if not exe.exists():
        msg = f'{exe} not found: run scripts/setup.sh (colcon build) first'
        raise HilError(msg)
    return [str(exe), *tail]
