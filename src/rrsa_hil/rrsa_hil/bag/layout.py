"""What a run's bag holds as signals: the topic/field -> signal table, :class:`BagRun`, and the
one assembly step both bag readers end with.

The signal names are the engine's (:mod:`rrsa_hil.sim.engine`), so
:func:`rrsa_hil.sim.metrics.compute_metrics` gives the same numbers from a bag as from an
in-process run. Which value of a message a signal is comes from the contract's named fields
(``C.CODECS[topic].fields``), never from a position written here.

Both readers (:func:`rrsa_hil.bag.reader.read_bag_messages`, message by message, and
:func:`rrsa_hil.bag.mcap_fast.read_fast`, vectorised over an MCAP file) decode each per-step
topic into rows ``(steps, values)`` and hand them to :func:`assemble`, which checks the steps,
picks the signals and derives the suspension force from the load cell.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from rrsa_bench_sim.bench import BenchParams
from rrsa_hil.errors import HilError
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.textfiles import InputFileError, load_yaml
from rrsa_qcm.quarter_car import QuarterCarParams

#: (topic, field of its layout) -> signal name, for every value a run's analysis keeps.
SIGNALS: dict[tuple[str, str], str] = {
    (C.TOPIC_ROAD, 'zr'): 'zr',
    (C.TOPIC_ROAD, 'vr'): 'w',
    (C.TOPIC_REFERENCE, 'theta_ref'): 'theta_ref',
    (C.TOPIC_REFERENCE, 'omega_ref'): 'omega_ref',
    (C.TOPIC_QC_STATE, 'zs'): 'zs',
    (C.TOPIC_QC_STATE, 'zu'): 'zu',
    (C.TOPIC_QC_STATE, 'vs'): 'vs',
    (C.TOPIC_QC_STATE, 'vu'): 'vu',
    (C.TOPIC_QC_STATE, 'acc_s'): 'acc_s',
    (C.TOPIC_QC_STATE, 'acc_u'): 'acc_u',
    (C.TOPIC_QC_STATE, 'tyre_force'): 'tyre_force',
    (C.TOPIC_MEASURED, 'theta_out'): 'theta_out',
    (C.TOPIC_MEASURED, 'omega_out'): 'omega_out',
    (C.TOPIC_MEASURED, 'torque'): 'rrsa_torque',
    (C.TOPIC_LOAD_CELL, 'load_cell'): 'load_cell',
    (C.TOPIC_DAMPER_FORCE, 'force'): 'force',
    (C.TOPIC_KOLLMORGEN_CURRENT, 'current'): 'koll_current',
    (C.TOPIC_KOLLMORGEN_CURRENT, 'current_request'): 'koll_request',
    (C.TOPIC_KOLLMORGEN_CURRENT, 'target'): 'theta_target',
    (C.TOPIC_RRSA_CURRENT, 'current'): 'rrsa_current',
    (C.TOPIC_POWER_MECH, 'power'): 'p_mech',
    (C.TOPIC_POWER_MECH, 'energy'): 'e_mech',
    (C.TOPIC_POWER_ELEC, 'power'): 'p_elec',
    (C.TOPIC_POWER_ELEC, 'energy'): 'e_elec',
    (C.TOPIC_POWER_LOSS, 'power'): 'p_loss',
    (C.TOPIC_POWER_LOSS, 'energy'): 'e_loss',
}


def _fields() -> dict[str, tuple[str | None, ...]]:
    topics = list(dict.fromkeys(t for t, _ in SIGNALS))
    for t, f in SIGNALS:
        C.CODECS[t].index(f)  # LayoutError names the field a layout does not have
    return {t: tuple(SIGNALS.get((t, f)) for f in C.CODECS[t].fields) for t in topics}


#: Per-step topic -> signal name of each decoded value, in layout order (None: not kept).
#: Derived from :data:`SIGNALS` and the contract's layouts.
FIELDS: dict[str, tuple[str | None, ...]] = _fields()

#: Rows of one per-step topic: its distinct steps in increasing order (int, shape (n,)) and the
#: decoded values of each (float, shape (n, n_values), in the layout's field order).
Rows = tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]


@dataclass
class BagRun:
    """Arrays by signal name (shape (steps,)), message counts by topic, damping events
    ``(effective_step, value, previous)``, steps fully recorded, and the mode."""

    signals: dict[str, np.ndarray]
    counts: dict[str, int]
    damping_events: list[tuple[int, float, float]] = field(default_factory=list)
    steps: int = 0
    mode: str = 'hil'
    duplicates: int = 0
    #: Messages of a per-step topic that are not the contract's layout or stamp (e.g. from a
    #: foreign publisher): every loop receiver refuses them, so they are counted and skipped.
    refused: int = 0


class BagGapError(HilError):
    """A per-step topic of a bag misses steps that the other topics hold."""


def assemble(
    path: Path,
    rows: Mapping[str, Rows],
    counts: dict[str, int],
    events: list[tuple[int, float, float]],
    duplicates: int = 0,
    refused: int = 0,
) -> BagRun:
    """The BagRun of a bag whose per-step topics decoded to ``rows`` (topics of :data:`FIELDS`).

    The run's steps are the fewest any recorded topic holds; every topic must hold all of
    them (:class:`BagGapError` otherwise). In hil mode the force on the sprung mass is the
    load-cell force times ``-tau_bench / tau_qc`` of the run (:func:`tau_ratio`).
    """
    mode = 'hil' if counts.get(C.TOPIC_MEASURED) else 'vehicle'
    present = [t for t in FIELDS if t in rows and len(rows[t][0])]
    if not present:
        # No loop step at all (a run stopped right after its start): the mode is the run's parameter.
        recorded = params_of(path).get(C.NODE_RECORDER, {}).get('mode')
        mode = recorded if recorded in ('hil', 'vehicle') else mode
    steps = min((len(rows[t][0]) for t in present), default=0)
    sig: dict[str, np.ndarray] = {}
    for topic in present:
        ks, vals = rows[topic]
        if steps and ks[steps - 1] != steps - 1:  # distinct, increasing, >= 0: 0..steps-1 iff the last is
            msg = f'bag {path}: topic {topic} has gaps in steps 0..{steps - 1}'
            raise BagGapError(msg)
        for j, name in enumerate(FIELDS[topic]):
            if name is not None:
                sig[name] = vals[:steps, j].copy()
    if mode == 'hil' and 'load_cell' in sig:
        sig['force'] = -sig['load_cell'] * tau_ratio(params_of(path))
    return BagRun(sig, counts, sorted(events), steps, mode, duplicates, refused)


def tau_ratio(params: Mapping[str, Mapping[str, Any]]) -> float:
    """tau_bench / tau_qc of a run's parameters (node -> parameters); the parameter classes' defaults where absent."""
    tb = params.get(C.NODE_BENCH_PLANT, {}).get('tau_bench', BenchParams().tau_bench)
    tq = params.get(C.NODE_QUARTER_CAR, {}).get('tau_qc', QuarterCarParams().tau_qc)
    return float(tb) / float(tq)


def params_file(bag: str | Path) -> Path:
    """rrsa_params.yaml inside the bag (copied there by the run script), else params.yaml beside it."""
    bag = Path(bag)
    inside = bag / 'rrsa_params.yaml'
    return inside if inside.is_file() else bag.parent / 'params.yaml'


def params_of(path: str | Path) -> Mapping[str, Any]:
    """node -> parameters of the run (its parameter file, see :func:`params_file`), {} if absent."""
    p = params_file(path)
    if not p.is_file():
        return {}
    try:  # the one bounded reader of YAML input (no aliases, bounded size)
        data = load_yaml(p, 'parameter file') or {}
    except InputFileError as exc:
        raise HilError(str(exc)) from None
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        msg = f'parameter file {p}: not a run parameter file (node: {{ros__parameters: {{...}}}})'
        raise HilError(msg)
    return {node: v.get('ros__parameters', {}) for node, v in data.items()}
