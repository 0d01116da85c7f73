"""A run's configuration: every block's parameters, from a scenario plus ``node.parameter`` overrides.

Override names are the node parameters of the graph: ``road_profile.*``, ``quarter_car.*``,
``bench_plant.*``, ``compensator.*``, ``rrsa_controller.*``, ``power_monitor.*`` (the RRSA
machine and its loss model), plus the run-level ``vehicle`` (jeep|stelvio), ``mode``
(hil|vehicle), ``duration`` (s), ``seed`` and ``comfort_weighting`` (thesis|iso2631: how the
comfort metrics weight the sprung acceleration; it changes the analysis, never the run).

A fact that several nodes' parameter sets carry has one home (:data:`SHARED`): the linkage ratio
is ``quarter_car.tau_qc``, the RRSA machine's constants are ``power_monitor.kt`` and
``power_monitor.tau_gb`` (the machine's parameter set, :class:`RrsaParams`, which the power monitor
and the vehicle-mode RRSA controller both declare). The copies (``bench_plant.tau_qc``,
``power_monitor.tau_qc``, ``bench_plant.rrsa_kt``, ``bench_plant.gearbox_ratio``) are taken from
the home; a value given for a copy that disagrees with its home is refused, naming both.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from rrsa_bench_sim.bench import BenchParams
from rrsa_bench_sim.indicators import WEIGHTINGS
from rrsa_bench_sim.rrsa_electric import RrsaParams
from rrsa_compensator.controller import ControllerParams
from rrsa_compensator.strategies import StrategyParams
from rrsa_hil.errors import HilParameterError
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.oneline import shown
from rrsa_msgs_py.params import ParameterError, ParamSet
from rrsa_qcm.errors import QcmError
from rrsa_qcm.quarter_car import QuarterCarParams, preset
from rrsa_qcm.road import RoadParams, check_road_file

#: Sample rate of a run (the lockstep rate of the contract's time base), Hz.
FS = float(C.STEP_HZ)

#: node name -> parameter dataclass of that node.
NODE_PARAMS: dict[str, type[ParamSet]] = {
    C.NODE_ROAD_PROFILE: RoadParams,
    C.NODE_QUARTER_CAR: QuarterCarParams,
    C.NODE_BENCH_PLANT: BenchParams,
    C.NODE_COMPENSATOR: ControllerParams,
    C.NODE_RRSA_CONTROLLER: StrategyParams,
    C.NODE_POWER_MONITOR: RrsaParams,
}


@dataclass(frozen=True)
class Shared:
    """One fact carried by several nodes' parameter sets: ``home`` (``node.parameter``) is where it
    is set, each of ``copies`` takes its value from there (``what``: the fact, for the error line)."""

    home: str
    copies: tuple[str, ...]
    what: str


#: The facts with one home and their copies (what a node's parameter set needs of another's).
SHARED: tuple[Shared, ...] = (
    Shared(f'{C.NODE_QUARTER_CAR}.tau_qc', (f'{C.NODE_BENCH_PLANT}.tau_qc', f'{C.NODE_POWER_MONITOR}.tau_qc'), 'linkage ratio'),
    Shared(f'{C.NODE_POWER_MONITOR}.kt', (f'{C.NODE_BENCH_PLANT}.rrsa_kt',), 'RRSA torque constant'),
    Shared(f'{C.NODE_POWER_MONITOR}.tau_gb', (f'{C.NODE_BENCH_PLANT}.gearbox_ratio',), 'RRSA gearbox ratio'),
)

RUN_KEYS = ('mode', 'duration', 'vehicle', 'seed', 'comfort_weighting')
#: Nodes that apply parameter changes while running (the others' parameters are read-only).
RUNTIME_NODES = (C.NODE_BENCH_PLANT, C.NODE_COMPENSATOR, C.NODE_RRSA_CONTROLLER)


@dataclass(frozen=True)
class RunConfig:
    """Everything a run needs. ``duration`` in s; the loop runs at ``fs`` Hz."""

    mode: str
    duration: float
    vehicle: str
    seed: int
    road: RoadParams
    quarter_car: QuarterCarParams
    bench: BenchParams
    controller: ControllerParams
    strategy: StrategyParams
    rrsa: RrsaParams
    fs: float = FS
    name: str = ''
    #: Weighting of the comfort metrics (:data:`rrsa_bench_sim.indicators.WEIGHTINGS`); analysis only.
    comfort_weighting: str = 'thesis'

    @property
    def n_steps(self) -> int:
        """Number of loop steps: samples at 0, 1/fs, ..., duration."""
        return int(round(self.duration * self.fs)) + 1

    def by_node(self) -> dict[str, ParamSet]:
        return {
            C.NODE_ROAD_PROFILE: self.road,
            C.NODE_QUARTER_CAR: self.quarter_car,
            C.NODE_BENCH_PLANT: self.bench,
            C.NODE_COMPENSATOR: self.controller,
            C.NODE_RRSA_CONTROLLER: self.strategy,
            C.NODE_POWER_MONITOR: self.rrsa,
        }

    def node_parameters(self) -> dict[str, dict[str, Any]]:
        """node -> {parameter: value} (what the graph's nodes are started with)."""
        return {node: ps.as_dict() for node, ps in self.by_node().items()}


def _fail(msg: str) -> HilParameterError:
    return HilParameterError(msg)


def _field(sections: Mapping[str, ParamSet], key: str) -> Any:
    node, _, name = key.partition('.')
    return getattr(sections[node], name)


def _check_shared(values: Mapping[str, Any], sections: Mapping[str, ParamSet]) -> None:
    """Refuse a copy of a :data:`SHARED` fact given a value that disagrees with its home's."""
    for fact in SHARED:
        home = _field(sections, fact.home)
        for copy in fact.copies:
            if copy in values and _field(sections, copy) != home:
                msg = (
                    f'{copy}={shown(values[copy])} disagrees with {fact.home}={home!r}: '
                    f'set {fact.home} (the one home of the {fact.what})'
                )
                raise _fail(msg)


def build_config(values: Mapping[str, Any], name: str = '', *, check_files: bool = True) -> RunConfig:
    """Build and validate a configuration from flat ``node.parameter`` (and run-level) values; with
    ``check_files`` (the default) a road file is read and checked line by line too (:func:`check_road_file`)."""
    unknown = [k for k in values if k not in RUN_KEYS and k.split('.', 1)[0] not in NODE_PARAMS]
    if unknown:
        raise _fail(f'unknown parameter {shown(unknown[0])} (nodes: {", ".join(NODE_PARAMS)}; run: {", ".join(RUN_KEYS)})')
    mode = values.get('mode', 'hil')
    if mode not in ('hil', 'vehicle'):
        raise _fail(f'invalid parameter mode: must be hil or vehicle, got {shown(mode)}')
    vehicle = values.get('vehicle', 'jeep' if mode == 'hil' else 'stelvio')
    duration = values.get('duration', 30.0)
    if (
        isinstance(duration, bool)
        or not isinstance(duration, (int, float))
        or not math.isfinite(duration)
        or not 0.0 < duration <= 3600.0
    ):
        raise _fail(f'invalid parameter duration: must be a number in (0, 3600] s, got {shown(duration)}')
    seed = values.get('seed', 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise _fail(f'invalid parameter seed: must be a non-negative integer, got {shown(seed)}')
    weighting = values.get('comfort_weighting', 'thesis')
    if weighting not in WEIGHTINGS:
        raise _fail(f'invalid parameter comfort_weighting: must be one of {", ".join(WEIGHTINGS)}, got {shown(weighting)}')
    per_node: dict[str, dict[str, Any]] = {n: {} for n in NODE_PARAMS}
    for key, val in values.items():
        if key in RUN_KEYS:
            continue
        node, _, field = key.partition('.')
        if field not in NODE_PARAMS[node].specs():
            raise _fail(f'unknown parameter {shown(key)}; {node} has: {", ".join(NODE_PARAMS[node].specs())}')
        if key == 'compensator.design_model' and isinstance(val, str) and val:
            # Taken from where the run is started: the nodes' and workers' directories may differ.
            val = os.path.abspath(val)
        per_node[node][field] = val
    try:
        qc = dataclasses.replace(preset(str(vehicle)), **per_node[C.NODE_QUARTER_CAR])
        road = RoadParams(**{'seed': seed, **per_node[C.NODE_ROAD_PROFILE]})
        # The copies of the shared facts start from their homes (a given copy is checked below).
        rrsa = RrsaParams(**{'tau_qc': qc.tau_qc, **per_node[C.NODE_POWER_MONITOR]})
        bench_shared = {'tau_qc': qc.tau_qc, 'rrsa_kt': rrsa.kt, 'gearbox_ratio': rrsa.tau_gb}
        bench = BenchParams(**{**bench_shared, **per_node[C.NODE_BENCH_PLANT]})
        controller = ControllerParams(**per_node[C.NODE_COMPENSATOR])
        strategy = StrategyParams(**{'spring_stiffness': qc.spring_stiffness, **per_node[C.NODE_RRSA_CONTROLLER]})
        if road.kind == 'file' and check_files:
            # Every line of the file checked now, before anything starts (a NaN found by the road node
            # would end a started run); the path as found, absolute: the nodes may start elsewhere.
            road = dataclasses.replace(road, file=check_road_file(road, float(duration)))
    except ParameterError as exc:
        raise _fail(str(exc)) from None
    except QcmError as exc:
        raise _fail(str(exc)) from None
    except TypeError as exc:  # dataclass rejected a keyword
        raise _fail(f'invalid parameter: {shown(str(exc), 200)}') from None
    _check_shared(values, {C.NODE_QUARTER_CAR: qc, C.NODE_BENCH_PLANT: bench, C.NODE_POWER_MONITOR: rrsa})
    return RunConfig(
        str(mode), float(duration), str(vehicle), int(seed), road, qc, bench, controller, strategy, rrsa, FS, name, str(weighting)
    )
