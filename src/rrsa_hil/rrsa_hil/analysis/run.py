"""A recorded run and its analysis (``rrsa analyze``, :mod:`rrsa_hil.cli.analyze`): metrics, completeness, CSV.

:func:`load` reads a bag into an :class:`Analysis`; :mod:`rrsa_hil.analysis.plots` draws it and
:mod:`rrsa_hil.analysis.report` writes the plots, the CSV and the Markdown report. The bag is
read with ``rosbags`` alone (:mod:`rrsa_hil.bag.reader`); nothing here imports rclpy, so a bag
can be analysed on any machine with the Python dependencies.

* The static wheel load ``(ms + mu) g`` and the Kollmorgen current limit come from the run's
  parameters (``rrsa_params.yaml``, copied into the bag by the run script); without them the
  defaults of :func:`rrsa_hil.config.run.build_config` for the bag's mode are used, and stderr
  says so. The metrics are :func:`rrsa_hil.bag.reader.metrics_of` of the bag, i.e. the very
  numbers the run script prints.
* A run is *complete* when every per-step topic holds ``round(duration * 4000) + 1``
  messages (``duration`` from the run's parameters) and the bench did not trip; otherwise stderr
  and the report say ``run incomplete: reached t = X s of Y s``, and the metrics JSON has
  ``complete: false`` with ``steps``, ``duration_reached`` and ``trip`` (bench_plant's ERROR
  status in the bag, :func:`rrsa_hil.bag.reader.read_trip`). ``complete`` is null when the
  duration is unknown (no parameters). ``rrsa analyze`` still exits 0: the analysis succeeded.
* A fragment shorter than :data:`rrsa_hil.sim.metrics.MIN_RATED_DURATION` (1 s) keeps its
  measured numbers but no comfort rating (``comfort_class``, ``comfort_rms_sufficient`` null).
* ``--out DIR`` writes the plots (:mod:`rrsa_hil.analysis.plots`), ``signals.csv`` (column ``t_s``
  then every recorded signal, one row per step, :func:`write_csv`) and ``report.md``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rrsa_bench_sim.bench import BenchParams
from rrsa_bench_sim.indicators import WEIGHTINGS
from rrsa_hil.bag.reader import BagRun, metrics_of, params_file, params_of, read_run, read_trip
from rrsa_hil.config.run import RunConfig, build_config
from rrsa_hil.errors import HilError
from rrsa_hil.sim.engine import COMMON_SIGNALS, HIL_SIGNALS, VEHICLE_SIGNALS
from rrsa_msgs_py import contract as C
from rrsa_qcm.quarter_car import G, QuarterCarParams

#: Unit of each recorded signal (CSV header comment in the report, plot labels).
SIGNAL_UNITS: dict[str, str] = {
    'zr': 'm',
    'w': 'm/s',
    'zs': 'm',
    'zu': 'm',
    'vs': 'm/s',
    'vu': 'm/s',
    'acc_s': 'm/s^2',
    'acc_u': 'm/s^2',
    'tyre_force': 'N',
    'force': 'N',
    'theta_ref': 'rad',
    'omega_ref': 'rad/s',
    'theta_out': 'rad',
    'omega_out': 'rad/s',
    'rrsa_torque': 'N m',
    'load_cell': 'N',
    'koll_current': 'A',
    'koll_request': 'A',
    'theta_target': 'rad',
    'rrsa_current': 'A',
    'p_mech': 'W',
    'e_mech': 'J',
    'p_elec': 'W',
    'e_elec': 'J',
    'p_loss': 'W',
    'e_loss': 'J',
}

CSV_NAME = 'signals.csv'
REPORT_NAME = 'report.md'


@dataclass
class Analysis:
    """A recorded run with what its analysis needs.

    ``run``: the decoded bag; ``params``: node -> parameters ({} when absent);
    ``static_load`` N and ``current_limit`` A (None in vehicle mode); ``duration`` s from the
    parameters (None when unknown); ``notes``: what stderr should say (defaults used,
    incomplete run); ``metrics``: the metrics JSON.
    """

    bag: Path
    run: Any
    params: Mapping[str, Mapping[str, Any]]
    static_load: float
    current_limit: float | None
    duration: float | None
    metrics: dict[str, Any]
    notes: list[str] = field(default_factory=list)
    params_source: str = ''

    @property
    def mode(self) -> str:
        return str(self.run.mode)

    @property
    def steps(self) -> int:
        return int(self.run.steps)

    @property
    def fs(self) -> float:
        return float(C.STEP_HZ)

    @property
    def t(self) -> np.ndarray:
        """Time of each step, s (k / 4000)."""
        return np.arange(self.steps) / self.fs

    @property
    def expected_steps(self) -> int | None:
        """Steps the run's ``duration`` implies: round(duration * 4000) + 1."""
        return None if self.duration is None else int(round(self.duration * C.STEP_HZ)) + 1

    @property
    def per_step_counts(self) -> dict[str, int]:
        """Messages of each per-step topic of the mode (0 when missing)."""
        return {s.name: int(self.run.counts.get(s.name, 0)) for s in C.topics_for_mode(self.mode, per_step=True)}

    @property
    def steps_recorded(self) -> int:
        """Steps every per-step topic recorded: the fewest messages over them (and no more than the
        steps decoded without a gap)."""
        return min(min(self.per_step_counts.values(), default=0), self.steps)

    @property
    def t_reached(self) -> float:
        """Simulated time of the last step every per-step topic recorded, s."""
        return max(self.steps_recorded - 1, 0) / self.fs

    @property
    def complete(self) -> bool | None:
        """True when every per-step topic has all the run's steps and the metrics found no trip and
        no divergence (None: duration unknown)."""
        n = self.expected_steps
        return None if n is None else bool(self.steps_recorded >= n and self.metrics.get('complete') is not False)

    def param(self, node: str, name: str, default: Any = None) -> Any:
        return self.params.get(node, {}).get(name, default)

    @property
    def tau_qc(self) -> float:
        """Linkage ratio of the run, m/rad."""
        return float(self.param(C.NODE_QUARTER_CAR, 'tau_qc', QuarterCarParams().tau_qc))

    @property
    def load_cell_full_scale(self) -> float:
        """Load-cell full scale of the run, N (SPEC: 5 kN)."""
        return float(self.param(C.NODE_BENCH_PLANT, 'load_cell_full_scale', BenchParams().load_cell_full_scale))

    def damper(self) -> tuple[np.ndarray, np.ndarray]:
        """(relative speed m/s, damper force N) of the four-quadrant map.

        The force is F_damp, the force *resisting* the relative motion (SPEC power convention,
        ``P_mech = F_damp v_rel`` > 0 regenerative), i.e. minus the force F on the sprung mass.
        HIL: the RRSA on the bench seen from the suspension, ``F = -T / tau_qc`` and
        ``v_rel = omega_out tau_qc`` (what the power monitor uses); vehicle: the damper force on
        the sprung mass and ``v_rel = zs' - zu'``.
        """
        s = self.run.signals
        if self.mode == 'hil':
            tau_qc = self.tau_qc
            f_sprung = -s['rrsa_torque'] / tau_qc
            v = s['omega_out'] * tau_qc
        else:
            f_sprung = s['force']
            v = s['vs'] - s['vu']
        return v, -f_sprung


def _run_parameters(params: Mapping[str, Mapping[str, Any]], mode: str) -> tuple[float, float | None, list[str]]:
    """(static load N, current limit A or None, notes) from the run's parameters or the defaults."""
    notes: list[str] = []
    qc = params.get(C.NODE_QUARTER_CAR, {})
    comp = params.get(C.NODE_COMPENSATOR, {})
    defaults: RunConfig | None = None

    def default_cfg() -> RunConfig:
        nonlocal defaults
        if defaults is None:
            defaults = build_config({'mode': mode})
        return defaults

    if 'sprung_mass' in qc and 'unsprung_mass' in qc:
        # Same expression as QuarterCarParams.static_load (bit-identical to the run script).
        static_load = (float(qc['sprung_mass']) + float(qc['unsprung_mass'])) * G
    else:
        cfg = default_cfg()
        static_load = cfg.quarter_car.static_load
        notes.append(
            f'no quarter_car masses in the run parameters: static load {static_load:g} N from the '
            f'defaults of mode {mode} (vehicle {cfg.vehicle})'
        )
    current_limit: float | None = None
    if mode == 'hil':
        if 'current_limit' in comp:
            current_limit = float(comp['current_limit'])
        else:
            current_limit = float(default_cfg().controller.current_limit)
            notes.append(
                f'no compensator current_limit in the run parameters: {current_limit:g} A from the defaults of mode {mode}'
            )
    return static_load, current_limit, notes


def _duration(params: Mapping[str, Mapping[str, Any]]) -> float | None:
    for node in (C.NODE_RECORDER, C.NODE_QUARTER_CAR, C.NODE_ROAD_PROFILE):
        d = params.get(node, {}).get('duration')
        if isinstance(d, (int, float)) and not isinstance(d, bool) and math.isfinite(d):
            return float(d)
    return None


def read_bag(path: Path) -> tuple[BagRun, Mapping[str, Mapping[str, Any]]]:
    """The decoded run and the run's parameters (node -> parameters) of the bag ``path``; a path that is
    no bag (missing, a plain folder, a file of another kind, unreadable) is a :class:`HilError` in one line."""
    if path.is_dir() and not (path / 'metadata.yaml').is_file():
        msg = f'{path} is not a rosbag2 bag (no metadata.yaml); pass the bag directory, e.g. RUN_DIR/bag'
        raise HilError(msg)
    if path.is_file() and path.suffix not in ('.mcap', '.db3'):
        msg = f'{path} is not a rosbag2 bag (a file, not a bag directory); pass the bag directory, e.g. RUN_DIR/bag'
        raise HilError(msg)
    try:
        return read_run(path), params_of(path)
    except HilError:
        raise
    except Exception as exc:  # noqa: BLE001 - rosbags/yaml/decoding errors become one clear line
        why = ' '.join(str(exc).split())
        msg = f'cannot read bag {path}: {type(exc).__name__}: {why}'
        raise HilError(msg) from None


def load(bag: str | Path, weighting: str | None = None) -> Analysis:
    """Read and analyse a bag (metrics, completeness); raises :class:`HilError` on a bad bag.

    ``weighting``: comfort weighting (thesis|iso2631); default: the run's own (the recorder's
    ``comfort_weighting`` parameter), else 'thesis'.
    """
    path = Path(bag)
    run, params = read_bag(path)
    # A bag of 0 or 1 steps (a run stopped right after its start) is analysed too: steps 0, complete false.
    static_load, current_limit, notes = _run_parameters(params, run.mode)
    if not params:
        notes.insert(0, f'no run parameters found ({params_file(path)} missing): using the defaults')
    if weighting is None:
        weighting = str(params.get(C.NODE_RECORDER, {}).get('comfort_weighting', 'thesis'))
    if weighting not in WEIGHTINGS:
        msg = f'comfort weighting must be one of {", ".join(WEIGHTINGS)}, got {weighting!r}'
        raise HilError(msg)
    duration = _duration(params)
    expected = None if duration is None else int(round(duration * C.STEP_HZ)) + 1
    trip = read_trip(path) if run.mode == 'hil' else None
    metrics = metrics_of(run, static_load, current_limit, weighting, expected, trip)
    a = Analysis(
        path,
        run,
        params,
        static_load,
        current_limit,
        duration,
        metrics,
        notes,
        str(params_file(path)) if params else 'defaults (no parameter file)',
    )
    if a.complete is False:
        # Every per-step topic counts (the power topics too), not only those the metrics read.
        metrics['complete'] = False
        a.notes.append(f'run incomplete: reached t = {a.t_reached:.6g} s of {a.duration:.6g} s')
    if trip is not None:
        a.notes.append(f'bench interlock trip ({trip["cause"]}) at step {trip["step"]} (t = {trip["time"]:.4f} s)')
    elif a.complete is None:
        a.notes.append('run duration unknown (no parameters): completeness not checked')
    return a


# --------------------------------------------------------------------------- CSV


def signal_names(a: Analysis) -> list[str]:
    """Recorded signals in the engine's order (then any other, in bag order)."""
    order = [*COMMON_SIGNALS, *HIL_SIGNALS, *VEHICLE_SIGNALS]
    sig = a.run.signals
    names = [n for n in order if n in sig]
    return names + [n for n in sig if n not in names]


def write_csv(a: Analysis, path: Path) -> Path:
    """Every recorded signal on the step time base: ``t_s``, then the signal names; one row a step."""
    names = signal_names(a)
    data = np.column_stack([a.t, *(a.run.signals[n] for n in names)])
    # t_s is on the 0.25 ms grid (5 decimals exact); the signals with 17 significant digits, so
    # the CSV carries the bag's values unchanged (they parse back to the same doubles).
    np.savetxt(path, data, fmt=['%.5f'] + ['%.17g'] * len(names), delimiter=',', header=','.join(['t_s', *names]), comments='')
    return path
