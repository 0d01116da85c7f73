"""Bench identification from a recorded run: output-error least squares of the bench model.

The bench core (:func:`rrsa_bench_sim.bench.discrete_model`, the very discretisation the
bench_plant node steps) is driven open loop by the recorded Kollmorgen current; the chosen
``bench_plant`` parameters are fitted so that its theta_out (rad) and load-cell force (N)
match the recorded ones (``scipy.optimize.least_squares``). Everything else about the bench
(damping schedule, lever ratios, the parameters not fitted) is the run's own.

Why open loop on the recorded current: the bench's response to the current it really got is
what the twin must reproduce; the compensator and quarter car are known code, so closing the
loop would only mix their (exact) dynamics into the fit. The bench needs no other input: its
outputs come from its state, the current of step k moves it to step k+1, and the MPPM damping
acts from the step ``/bench/damping`` names.

Fit details:

* parameters in log scale (all fitted parameters are positive; a relative step is what a
  scale-free problem needs), started at SPEC's nominal bench unless told otherwise;
* residuals of each output divided by a per-output scale: first the measured signal's RMS,
  then (a second pass) the RMS of that output's residual, i.e. its noise level: with white
  sensor noise this makes the fit the maximum-likelihood one with unknown per-output variances;
* 95 % confidence intervals from the Jacobian at the optimum, ``cov = s^2 (J^T J)^-1`` in log
  scale, mapped back (asymmetric in the parameter);
* fit quality per output as MATLAB's ``compare``: ``fit = 100 (1 - NRMSE)`` with
  ``NRMSE = ||y - y_sim|| / ||y - mean(y)||``, against the measured signal (noise included).
  With the lab's sensor noise (SPEC: +-250 N on the load cell) that number is bounded by the
  noise, not by the model, so the noise level of each measured signal is also estimated (from
  its second differences: the signals' content lies far below the 4 kHz sample rate) and
  ``fit_denoised`` is the same figure with that noise power taken out of both norms (100 when the
  residual is no larger than the estimated noise: a model error far below the noise is not resolved).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.optimize import least_squares

from rrsa_bench_sim.bench import SENSOR_FILTERS, BenchParams, discrete_model, sensor_filter
from rrsa_hil.analysis.figures import figure, save
from rrsa_hil.analysis.run import read_bag
from rrsa_hil.bag.reader import BagRun, params_file, params_of
from rrsa_hil.config.run import build_config
from rrsa_hil.errors import HilError
from rrsa_hil.output import check_output_dir, emit, fmt
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.oneline import shown
from rrsa_msgs_py.textfiles import MAX_SIGNAL_CSV_BYTES, InputFileError, csv_rows

#: Default fitted parameters: the motor + pump inertia Jm, the oil volume V and the piston viscous coefficient cp.
DEFAULT_FIT = ('bench_plant.motor_inertia', 'bench_plant.oil_volume', 'bench_plant.piston_viscous')
#: Fitted outputs: signal name of the run -> (row of the bench model's outputs, unit).
OUTPUTS: dict[str, tuple[int, str]] = {'theta_out': (0, 'rad'), 'load_cell': (2, 'N')}
#: Confidence level of the reported intervals and its two-sided normal quantile.
CONFIDENCE = 0.95
Z95 = 1.959963984540054


#: Least RMS of the Kollmorgen current (A) a run must have to be identified: the current is the only input
#: of the fitted model. The installed scenarios drive 2.4 A (sine 1 Hz, 10 mm) to 36 A (ISO-C, 35 km/h)
#: RMS; a run with the drive off has 0, and its "fit" converges to any value with intervals [0, inf].
MIN_CURRENT_RMS = 0.1


class IdentifyError(HilError):
    """A run cannot be identified (signals missing, a parameter that cannot be fitted, no convergence)."""


@dataclass(frozen=True)
class IdentData:
    """What the fit needs of a run: the Kollmorgen current (A) applied at each step, the measured
    theta_out (rad) and load-cell force (N) of each step, and the damping schedule
    ``((step, Ns/m), ...)`` (the first entry at step 0), at ``fs`` Hz."""

    current: np.ndarray
    theta_out: np.ndarray
    load_cell: np.ndarray
    damping: tuple[tuple[int, float], ...]
    fs: float = float(C.STEP_HZ)

    @property
    def steps(self) -> int:
        return len(self.current)


@dataclass(frozen=True)
class FittedParam:
    """One fitted parameter: ``name`` (node.parameter), ``unit``, the ``start`` value, the fitted
    ``value`` and its 95 % interval [``low``, ``high``], the relative standard deviation (of the
    log, ~ sd/value), and the value the run itself declared (its params file), if any."""

    name: str
    unit: str
    start: float
    value: float
    low: float
    high: float
    rel_sd: float
    recorded: float | None


@dataclass(frozen=True)
class OutputFit:
    """Fit quality of one output: ``fit`` and ``nrmse`` in %, against the measured signal;
    ``noise_rms`` the measured signal's estimated noise (its unit); ``fit_denoised`` (%) the fit with
    that noise power taken out; ``residual_rms`` in the output's unit."""

    name: str
    unit: str
    nrmse: float
    fit: float
    noise_rms: float
    fit_denoised: float
    residual_rms: float


@dataclass
class IdentifyResult:
    """The identification of one run: fitted parameters, per-output fit, the fitted bench (all its
    parameters), the optimiser's outcome, the parameters' correlation matrix (order of ``params``)
    and the measured / simulated outputs (name -> array, for the plots)."""

    params: list[FittedParam]
    outputs: list[OutputFit]
    bench: BenchParams
    start: BenchParams
    steps: int
    fs: float
    success: bool
    message: str
    nfev: int
    correlation: np.ndarray
    measured: dict[str, np.ndarray] = field(default_factory=dict)
    simulated: dict[str, np.ndarray] = field(default_factory=dict)
    source: str = ''
    notes: list[str] = field(default_factory=list)

    @property
    def t(self) -> np.ndarray:
        return np.arange(self.steps) / self.fs

    def values(self) -> dict[str, float]:
        """node.parameter -> fitted value."""
        return {p.name: p.value for p in self.params}

    def param_file(self) -> dict[str, dict[str, dict[str, float]]]:
        """The fitted values as a parameter file: ``{bench_plant: {ros__parameters: {name: value}}}``, the
        structure of the run's params.yaml (``rrsa simulate --params FILE`` applies it)."""
        out: dict[str, dict[str, dict[str, float]]] = {}
        for p in self.params:
            node, _, name = p.name.partition('.')
            out.setdefault(node, {'ros__parameters': {}})['ros__parameters'][name] = float(p.value)
        return out

    def as_json(self) -> dict[str, Any]:
        return {
            'source': self.source,
            'steps': self.steps,
            'duration': (self.steps - 1) / self.fs if self.steps else 0.0,
            'success': self.success,
            'message': self.message,
            'nfev': self.nfev,
            'confidence': CONFIDENCE,
            'params': [p.__dict__ for p in self.params],
            'outputs': [o.__dict__ for o in self.outputs],
            'correlation': self.correlation.tolist(),
            'notes': list(self.notes),
        }


def fittable() -> list[str]:
    """The bench_plant parameters that can be fitted: the positive, fixed-during-a-run floats of the model
    (not the damping, which the run sets, nor sensor noise, seeds, interlock thresholds, integration)."""
    skip = {'damping', 'load_cell_noise', 'position_noise', 'load_cell_full_scale', 'saturation_trip_time'}
    # A sensor cut-off does nothing at filter order 0 (the default): not a parameter of the model's fit.
    skip |= {name for pair in SENSOR_FILTERS.values() for name in pair}
    # kT and the gearbox only scale the RRSA current, which the fit does not see.
    skip |= {'tracking_limit', 'warn_fraction', 'rrsa_kt', 'gearbox_ratio'}
    out = []
    for name, (default, spec) in BenchParams.specs().items():
        if name in skip or isinstance(default, bool) or not isinstance(default, float):
            continue
        if spec.lo is None or spec.lo < 0.0:
            continue
        out.append(f'{BenchParams.prefix}.{name}')
    return out


def _field(name: str) -> str:
    node, sep, field_name = name.partition('.')
    if not sep:
        node, field_name = BenchParams.prefix, name
    allowed = fittable()
    full = f'{node}.{field_name}'
    if full not in allowed:
        msg = f'cannot fit {name!r}: fittable are {", ".join(allowed)}'
        raise IdentifyError(msg)
    return field_name


def simulate(bench: BenchParams, current: np.ndarray, damping: Sequence[tuple[int, float]] = ()) -> np.ndarray:
    """The bench model's outputs (steps, 5: :data:`rrsa_bench_sim.bench.OUTPUTS`, noise-free) from rest,
    driven by ``current`` (A per step), with the damping (Ns/m) changed at the steps of ``damping``.

    The arithmetic of :class:`rrsa_bench_sim.bench.BenchPlant` (same discretisation, same step
    function; a damping change keeps the state, as ``set_params``; theta_out and load_cell through
    the bench's sensor filters when their order is above 0), without its sensor noise.
    """
    n = len(current)
    out = np.empty((n, 5))
    changes = sorted((int(k), float(v)) for k, v in damping)
    lti = discrete_model(bench, 1.0 / C.STEP_HZ)
    k0 = 0
    while changes and changes[0][0] <= 0:
        lti = discrete_model(bench.replace(damping=changes.pop(0)[1]), 1.0 / C.STEP_HZ)
    bounds = [k for k, _ in changes] + [n]
    u = [float(v) for v in current]
    for j, k1 in enumerate(bounds):
        step = lti.step
        for k in range(k0, min(k1, n)):
            out[k] = step([u[k]])
        if k1 >= n:
            break
        x = lti.x
        lti = discrete_model(bench.replace(damping=changes[j][1]), 1.0 / C.STEP_HZ)
        lti.x = x
        k0 = k1
    for name, (row, _) in OUTPUTS.items():
        flt = sensor_filter(bench, name, 1.0 / C.STEP_HZ)
        if flt is not None:  # the sensor's low-pass, linear: filtering the noise-free reading is the reading's noise-free part
            fstep = flt.step
            out[:, row] = [fstep([v])[0] for v in out[:, row]]
    return out


def noise_rms(y: np.ndarray) -> float:
    """White-noise level of a sampled signal (its unit) from its second differences: for a signal much
    slower than the sample rate, ``var(d2 y) = 6 sigma^2``."""
    if len(y) < 3:
        return 0.0
    d2 = np.diff(np.asarray(y, dtype=float), 2)
    return float(np.sqrt(np.mean(d2**2) / 6.0))


def output_fit(name: str, unit: str, measured: np.ndarray, sim: np.ndarray) -> OutputFit:
    """:class:`OutputFit` of one output (``measured`` and ``sim`` of equal length)."""
    e = measured - sim
    n = len(measured)
    ref2 = float(np.sum((measured - np.mean(measured)) ** 2))
    err2 = float(np.sum(e**2))
    nrmse = math.sqrt(err2 / ref2) if ref2 > 0.0 else math.inf
    sigma = noise_rms(measured)
    noise2 = n * sigma**2
    fit_dn = 100.0 * (1.0 - math.sqrt(max(err2 - noise2, 0.0) / (ref2 - noise2))) if ref2 > noise2 else math.nan
    return OutputFit(name, unit, 100.0 * nrmse, 100.0 * (1.0 - nrmse), sigma, fit_dn, math.sqrt(err2 / max(n, 1)))


def check_excitation(data: IdentData, source: str = 'the run') -> None:
    """Refuse (:class:`IdentifyError`, one line naming the signal, its RMS and the minimum) a run that does not
    excite what the fit needs: every value finite, the Kollmorgen current's RMS at least :data:`MIN_CURRENT_RMS`,
    each fitted output not constant (a sensor that reads). Why before the fit:
    without excitation least squares still "converges", to any value, with intervals [0, inf]."""
    signals = {
        f'{C.TOPIC_KOLLMORGEN_CURRENT} (koll_current)': (np.asarray(data.current, dtype=float), 'A'),
        f'{C.TOPIC_MEASURED} (theta_out)': (np.asarray(data.theta_out, dtype=float), 'rad'),
        f'{C.TOPIC_LOAD_CELL} (load_cell)': (np.asarray(data.load_cell, dtype=float), 'N'),
    }
    for name, (y, _) in signals.items():
        bad = np.flatnonzero(~np.isfinite(y))
        if bad.size:
            msg = f'{source}: {name} is not finite at step {int(bad[0])} ({bad.size} steps): nothing can be fitted to it'
            raise IdentifyError(msg)
    current = signals[f'{C.TOPIC_KOLLMORGEN_CURRENT} (koll_current)'][0]
    rms = float(np.sqrt(np.mean(current**2))) if current.size else 0.0
    if not rms >= MIN_CURRENT_RMS:
        msg = (
            f'{source}: too little excitation: {C.TOPIC_KOLLMORGEN_CURRENT} (koll_current) RMS {rms:.3g} A, '
            f'at least {MIN_CURRENT_RMS:g} A needed to identify the bench (was the drive on?); no parameters written'
        )
        raise IdentifyError(msg)
    for name, (y, unit) in list(signals.items())[1:]:
        spread = float(np.std(y)) if y.size else 0.0
        if not spread > 0.0:
            msg = (
                f'{source}: too little excitation: {name} varies by RMS {spread:.3g} {unit} (constant at '
                f'{float(y[0]) if y.size else 0.0:.6g} {unit}), more than 0 needed: does the sensor read?; no parameters written'
            )
            raise IdentifyError(msg)


def identify(
    data: IdentData,
    fixed: BenchParams,
    fit: Sequence[str] = DEFAULT_FIT,
    start: Mapping[str, float] | None = None,
    recorded: Mapping[str, float] | None = None,
) -> IdentifyResult:
    """Fit ``fit`` (node.parameter names, :func:`fittable`) of the bench to ``data``.

    ``fixed``: the bench whose other parameters are taken as they are; ``start``: start values
    (name -> value; default SPEC's nominal, the parameter defaults); ``recorded``: the values the
    run declared, only reported beside the fit.
    """
    names = [_field(n) for n in fit]
    if not names or len(set(names)) != len(names):
        msg = f'--fit needs distinct parameter names, got {", ".join(fit) or "none"}'
        raise IdentifyError(msg)
    n = data.steps
    if n < 10 * (len(names) + 1):
        msg = f'{n} steps are too few to fit {len(names)} parameters'
        raise IdentifyError(msg)
    meas = {'theta_out': np.asarray(data.theta_out, dtype=float), 'load_cell': np.asarray(data.load_cell, dtype=float)}
    check_excitation(data)
    current = np.asarray(data.current, dtype=float)
    for key, arr in (('current', current), *meas.items()):
        if len(arr) != n or not np.all(np.isfinite(arr)):
            msg = f'signal {key}: {len(arr)} samples for {n} steps, or not finite'
            raise IdentifyError(msg)
    specs = BenchParams.specs()
    start_vals = {nm: float(specs[nm][0]) for nm in names}
    for key, val in (start or {}).items():
        start_vals[_field(key)] = float(val)
    base = fixed.replace(**start_vals)
    p0 = np.array([start_vals[nm] for nm in names])
    # Bounds in log scale: the parameters' own ranges (a zero lower bound is no bound for a log).
    lo, hi = np.full(len(names), -np.inf), np.full(len(names), np.inf)
    for j, (nm, v) in enumerate(zip(names, p0)):
        spec = specs[nm][1]
        if spec.lo is not None and spec.lo > 0.0:
            lo[j] = math.log(spec.lo / v)
        if spec.hi is not None:
            hi[j] = math.log(spec.hi / v)

    def bench_at(q: np.ndarray) -> BenchParams:
        vals = p0 * np.exp(q)
        return base.replace(**{nm: float(min(max(v, 1e-300), 1e300)) for nm, v in zip(names, vals)})

    def sim_outputs(q: np.ndarray) -> dict[str, np.ndarray]:
        y = simulate(bench_at(q), current, data.damping)
        return {key: y[:, OUTPUTS[key][0]] for key in OUTPUTS}

    scale = {key: float(np.sqrt(np.mean(v**2))) or 1.0 for key, v in meas.items()}

    def residuals(q: np.ndarray) -> np.ndarray:
        y = sim_outputs(q)
        r = np.concatenate([(y[key] - meas[key]) / scale[key] for key in OUTPUTS])
        # A diverging trial (far from the optimum) must not stop the optimiser with inf/nan.
        return np.nan_to_num(r, nan=1e6, posinf=1e6, neginf=-1e6)

    q = np.zeros(len(names))
    nfev = 0
    sol = None
    # Pass 1 scales each output by its signal RMS; pass 2 by its residual RMS (its noise level).
    for _ in range(2):
        sol = least_squares(residuals, q, bounds=(lo, hi), method='trf', x_scale=1.0, diff_step=1e-6, xtol=1e-10, ftol=1e-10)
        q = sol.x
        nfev += int(sol.nfev)
        y = sim_outputs(q)
        scale = {key: float(np.sqrt(np.mean((y[key] - meas[key]) ** 2))) or scale[key] for key in OUTPUTS}
    assert sol is not None  # noqa: S101 - narrows the type: the loop above ran at least once
    sol_final = least_squares(residuals, q, bounds=(lo, hi), method='trf', x_scale=1.0, diff_step=1e-6, max_nfev=1)
    nfev += int(sol_final.nfev)
    jac = np.asarray(sol_final.jac)
    dof = max(len(sol_final.fun) - len(names), 1)
    s2 = float(np.sum(sol_final.fun**2)) / dof
    try:
        cov = s2 * np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        cov = np.full((len(names), len(names)), np.inf)
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(invalid='ignore', divide='ignore'):
        corr = cov / np.outer(sd, sd)
    values = p0 * np.exp(q)
    # The interval's ends; a parameter the run does not determine has an sd so large that they overflow: 0 and inf.
    with np.errstate(over='ignore', invalid='ignore'):
        lows, highs = values * np.exp(-Z95 * sd), values * np.exp(Z95 * sd)
    rec = {_field(k): float(v) for k, v in (recorded or {}).items()}
    params = []
    for j, nm in enumerate(names):
        spec = specs[nm][1]
        params.append(
            FittedParam(
                f'{BenchParams.prefix}.{nm}',
                spec.units,
                float(p0[j]),
                float(values[j]),
                float(lows[j]),
                float(highs[j]),
                float(sd[j]),
                rec.get(nm),
            )
        )
    fitted = bench_at(q)
    sim = sim_outputs(q)
    outputs = [output_fit(key, OUTPUTS[key][1], meas[key], sim[key]) for key in OUTPUTS]
    notes = []
    at_bound = [nm for j, nm in enumerate(names) if not lo[j] + 1e-9 < q[j] < hi[j] - 1e-9]
    if at_bound:
        notes.append(f'at the bound of its range: {", ".join(at_bound)} (the interval is not meaningful)')
    if np.any(sd > 0.5):
        notes.append('some parameters are poorly determined by this run (relative sd > 50 %): fit fewer or excite more')
    success, message = bool(sol.success), str(sol.message)
    open_ended = [p.name for p in params if not all(math.isfinite(v) for v in (p.value, p.low, p.high, p.rel_sd))]
    if open_ended:
        # An interval without an end is no estimate, whatever the optimiser says about its steps.
        success = False
        them = 'them' if len(open_ended) > 1 else 'it'
        message = f'the 95 % interval of {", ".join(open_ended)} is not finite: this run does not determine {them} ({message})'
        notes.append(f'not finite: the 95 % interval of {", ".join(open_ended)}; fit fewer parameters or excite more')
    return IdentifyResult(
        params,
        outputs,
        fitted,
        base,
        n,
        data.fs,
        success,
        message,
        nfev,
        corr,
        meas,
        sim,
        notes=notes,
    )


def damping_schedule(initial: float, events: Sequence[tuple[int, float, float]]) -> tuple[tuple[int, float], ...]:
    """The damping schedule ``((step, Ns/m), ...)`` of a run: ``initial`` from step 0, then each
    ``/bench/damping`` event ``(effective_step, value, previous)``."""
    out = [(0, float(initial))]
    for k, value, _ in sorted(events):
        out.append((max(int(k), 0), float(value)))
    return tuple(out)


def schedule_of(damping: np.ndarray) -> tuple[tuple[int, float], ...]:
    """The damping schedule of a per-step damping signal (the engine's ``damping``)."""
    d = np.asarray(damping, dtype=float)
    if not len(d):
        return ()
    steps = [0, *(int(k) + 1 for k in np.flatnonzero(np.diff(d) != 0.0))]
    return tuple((k, float(d[k])) for k in steps)


def bench_of_params(params: Mapping[str, Mapping[str, Any]], overrides: Mapping[str, Any] | None = None) -> BenchParams:
    """The bench of a run's parameters (node -> parameters, e.g. :func:`rrsa_hil.bag.reader.params_of`;
    keys that are no bench_plant parameter, such as the runner's ``mode``, are left out) with
    ``overrides`` (node.parameter -> value) applied; SPEC's nominal bench where absent."""
    specs = BenchParams.specs()
    values: dict[str, Any] = {}
    for node in (C.NODE_QUARTER_CAR, C.NODE_BENCH_PLANT):
        for key, val in (params.get(node) or {}).items():
            if node == C.NODE_BENCH_PLANT and key in specs:
                values[f'{node}.{key}'] = val
            elif node == C.NODE_QUARTER_CAR and key == 'vehicle':
                values['vehicle'] = val
    values.update(overrides or {})
    return build_config(values).bench


#: The bench's topics a HIL run records and the fit reads (a vehicle-mode run has none of them).
BENCH_TOPICS = (C.TOPIC_KOLLMORGEN_CURRENT, C.TOPIC_MEASURED, C.TOPIC_LOAD_CELL)


def data_of_bag(path: str | Path, bench: BenchParams) -> tuple[IdentData, list[str]]:
    """The fit's inputs from a run's bag (and notes): /kollmorgen/current ``current``, /rrsa/measured
    ``theta_out``, /bench/load_cell ``load_cell``, the damping from /bench/damping (else ``bench.damping``)."""
    run, _ = read_bag(Path(path))
    return data_of_run(run, path, bench)


def data_of_run(run: BagRun, path: str | Path, bench: BenchParams) -> tuple[IdentData, list[str]]:
    """:func:`data_of_bag` of the run already read from the bag ``path``."""
    notes = []
    if run.mode == 'vehicle':
        msg = f'bag {path} is a vehicle-mode run: no bench topics ({", ".join(BENCH_TOPICS)}) to identify the bench from'
        raise IdentifyError(msg)
    missing = [k for k in ('koll_current', 'theta_out', 'load_cell') if k not in run.signals]
    if missing:
        msg = f'bag {path}: no {", ".join(missing)} (a HIL run records {", ".join(BENCH_TOPICS)})'
        raise IdentifyError(msg)
    if not run.damping_events:
        notes.append(f'no {C.TOPIC_DAMPING} in the bag: damping {bench.damping:g} Ns/m for the whole run')
    sig = run.signals
    data = IdentData(sig['koll_current'], sig['theta_out'], sig['load_cell'], damping_schedule(bench.damping, run.damping_events))
    return data, notes


#: CSV input: column -> accepted names (the first is ``rrsa analyze``'s signals.csv header).
CSV_COLUMNS: dict[str, tuple[str, ...]] = {
    'current': ('koll_current', 'current'),
    'theta_out': ('theta_out',),
    'load_cell': ('load_cell',),
}


def read_signal_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Column name -> values (float, one per data line) of a CSV with a header line, read through the one
    bounded reader (:func:`rrsa_msgs_py.textfiles.csv_rows`, at most :data:`~rrsa_msgs_py.textfiles.MAX_SIGNAL_CSV_BYTES`);
    :class:`IdentifyError` naming the file and the line of a row that is short or not numeric. An empty
    field is NaN (refused by :func:`check_excitation` when it is a fitted signal)."""
    header: list[str] | None = None
    columns: list[list[float]] = []
    try:
        for lineno, row in csv_rows(path, 'CSV', MAX_SIGNAL_CSV_BYTES):
            if not row or not any(c.strip() for c in row):
                continue
            if header is None:
                header = [c.strip() for c in row]
                columns = [[] for _ in header]
                continue
            if len(row) != len(header):
                msg = f'CSV {path}: line {lineno} has {len(row)} fields, the header {len(header)}'
                raise IdentifyError(msg)
            try:
                for col, cell in zip(columns, row):
                    col.append(float(cell) if cell.strip() else math.nan)
            except ValueError:
                msg = f'CSV {path}: line {lineno} is not numeric: {shown(",".join(row))}'
                raise IdentifyError(msg) from None
    except InputFileError as exc:
        raise IdentifyError(str(exc)) from None
    if header is None:
        msg = f'CSV {path}: empty, expected a header line naming the columns'
        raise IdentifyError(msg)
    return {name: np.asarray(col, dtype=float) for name, col in zip(header, columns)}


def data_of_csv(path: str | Path, bench: BenchParams) -> tuple[IdentData, list[str]]:
    """The fit's inputs from a CSV file with a header row (``rrsa analyze --out``'s signals.csv, or an export
    of the real bench): ``koll_current`` (or ``current``, A), ``theta_out`` (rad), ``load_cell`` (N), one
    row a step at the loop rate; optional ``t_s`` (s, checked against the loop rate) and ``damping`` (Ns/m
    per step; else ``bench.damping`` throughout)."""
    table = read_signal_csv(path)
    cols = tuple(table)
    got: dict[str, np.ndarray] = {}
    for key, aliases in CSV_COLUMNS.items():
        name = next((a for a in aliases if a in cols), None)
        if name is None:
            msg = f'CSV {path}: no column {" or ".join(aliases)} (columns: {", ".join(cols)})'
            raise IdentifyError(msg)
        got[key] = np.atleast_1d(table[name]).astype(float)
    notes = []
    if 't_s' in cols:
        t = np.atleast_1d(table['t_s']).astype(float)
        if len(t) > 1 and not np.allclose(np.diff(t), 1.0 / C.STEP_HZ, rtol=1e-3, atol=1e-7):
            msg = f'CSV {path}: t_s is not on the {C.STEP_HZ} Hz loop grid (resample the export to it)'
            raise IdentifyError(msg)
    if 'damping' in cols:
        schedule = schedule_of(np.atleast_1d(table['damping']).astype(float))
    else:
        schedule = ((0, float(bench.damping)),)
        notes.append(f'no damping column: damping {bench.damping:g} Ns/m for the whole run')
    return IdentData(got['current'], got['theta_out'], got['load_cell'], schedule), notes


def identify_bag(
    path: str | Path,
    fit: Sequence[str] = DEFAULT_FIT,
    overrides: Mapping[str, Any] | None = None,
    start: str = 'nominal',
) -> IdentifyResult:
    """Identify the bench of a recorded run: its bag, or a ``.csv`` (:func:`data_of_csv`); the run's params
    file (:func:`rrsa_hil.bag.reader.params_file`: in the bag, else params.yaml beside it) gives the fixed parameters.

    ``overrides``: bench_plant parameters known better than the params file says; ``start``:
    ``nominal`` (SPEC's values, the defaults) or ``run`` (the run's own values) for the fitted ones.
    """
    if start not in ('nominal', 'run'):
        msg = f'start must be nominal or run, got {start!r}'
        raise IdentifyError(msg)
    is_csv = Path(path).suffix.lower() == '.csv'
    run: BagRun | None = None
    if is_csv:
        try:
            params = params_of(path)
        except Exception as exc:  # noqa: BLE001 - a malformed params.yaml beside the CSV: one clear line
            msg = f'parameter file {params_file(path)}: cannot be read: {" ".join(str(exc).split())}'
            raise IdentifyError(msg) from None
    else:
        run, params = read_bag(Path(path))
    notes = [] if params else [f'no parameter file with the bag {path}: SPEC nominal bench for the parameters not fitted']
    bench = bench_of_params(params, overrides)
    names = [_field(n) for n in fit]
    recorded = {nm: float(getattr(bench, nm)) for nm in names} if params.get(C.NODE_BENCH_PLANT) else None
    starts = recorded if start == 'run' and recorded else None
    data, more = data_of_csv(path, bench) if run is None else data_of_run(run, path, bench)
    check_excitation(data, f'{"CSV" if run is None else "bag"} {path}')
    res = identify(data, bench, fit, starts, recorded)
    res.source = str(path)
    res.notes[:0] = notes + more
    return res


def write_param_file(res: IdentifyResult, path: Path) -> Path:
    """The fitted values as a YAML parameter file (:meth:`IdentifyResult.param_file`)."""
    head = f'# rrsa identify of {res.source or "a run"}: fitted bench_plant parameters (rrsa simulate --params FILE)\n'
    path.write_text(head + yaml.safe_dump(res.param_file(), sort_keys=False))
    return path


# --- outputs: plots, report, parameter file ---------------------------------------------------------

#: Files :func:`write_outputs` writes into the output folder.
FILES = ('identify.json', 'identify.md', 'bench_params.yaml', 'overlay.png', 'residuals.png')


def plot_overlay(res: IdentifyResult, path: Path) -> Path:
    """Measured and simulated (fitted bench) outputs over time, one panel per output."""
    fig, axes = figure(len(res.outputs), 1, (9.0, 2.8 * len(res.outputs)), grid=0.3, sharex=True)
    t = res.t
    for ax, o in zip(axes[:, 0], res.outputs):
        ax.plot(t, res.measured[o.name], lw=0.5, color='0.6', label='measured')
        ax.plot(t, res.simulated[o.name], lw=0.9, color='C0', label='fitted bench model')
        ax.set_ylabel(f'{o.name} ({o.unit})')
        ax.set_title(
            f'{o.name}: fit {fmt(o.fit, 3, plain=True)} %, noise-free part {fmt(o.fit_denoised, 3, plain=True)} %', fontsize=9
        )
        ax.legend(loc='upper right', fontsize=8)
    axes[-1, 0].set_xlabel('t (s)')
    return save(fig, path)


def plot_residuals(res: IdentifyResult, path: Path) -> Path:
    """Residual (measured - simulated) of each output over time, with its histogram."""
    fig, axes = figure(len(res.outputs), 2, (10.0, 2.8 * len(res.outputs)), grid=0.3, width_ratios=[4, 1])
    t = res.t
    for row, o in enumerate(res.outputs):
        e = res.measured[o.name] - res.simulated[o.name]
        axes[row, 0].plot(t, e, lw=0.4, color='C3', label='residual')
        # White sensor noise averages out over 20 ms; what stays is the model's error.
        win = max(int(0.02 * res.fs), 1)
        if len(e) > win:
            axes[row, 0].plot(t, np.convolve(e, np.ones(win) / win, mode='same'), lw=0.9, color='k', label='20 ms mean')
        axes[row, 0].legend(loc='upper right', fontsize=8)
        axes[row, 0].axhline(0.0, color='k', lw=0.5)
        axes[row, 0].set_ylabel(f'{o.name} residual ({o.unit})')
        axes[row, 0].set_title(
            f'RMS {fmt(o.residual_rms, 3, plain=True)} {o.unit}, '
            f'estimated sensor noise {fmt(o.noise_rms, 3, plain=True)} {o.unit}',
            fontsize=9,
        )
        axes[row, 1].hist(e, bins=60, color='C3', alpha=0.7, orientation='horizontal')
        axes[row, 1].set_xlabel('count')
    axes[-1, 0].set_xlabel('t (s)')
    return save(fig, path)


def report_markdown(res: IdentifyResult) -> str:
    """The report: fitted parameters with their 95 % intervals, fit per output, notes."""
    lines = [
        f'# Bench identification: {res.source or "run"}',
        '',
        f'{res.steps} steps ({(res.steps - 1) / res.fs:.3f} s), output-error least squares, '
        f'{res.nfev} model evaluations, {"converged" if res.success else "NOT converged"} ({res.message}).',
        '',
        '| parameter | unit | start | fitted | 95 % interval | rel. sd % | run declared | fitted / declared |',
        '|---|---|---|---|---|---|---|---|',
    ]
    for p in res.params:
        ratio = p.value / p.recorded if p.recorded else None
        lines.append(
            f'| `{p.name}` | {p.unit} | {fmt(p.start, 4, plain=True)} | {fmt(p.value, 4, plain=True)} | '
            f'[{fmt(p.low, 4, plain=True)}, {fmt(p.high, 4, plain=True)}] | {fmt(100.0 * p.rel_sd, 2, plain=True)} | '
            f'{fmt(p.recorded, 4, plain=True)} | {fmt(ratio, 4, plain=True)} |'
        )
    lines += [
        '',
        '| output | unit | fit % (vs measured) | NRMSE % | sensor noise RMS | fit % (noise-free part) | residual RMS |',
        '|---|---|---|---|---|---|---|',
    ]
    for o in res.outputs:
        lines.append(
            f'| {o.name} | {o.unit} | {fmt(o.fit, 4, plain=True)} | {fmt(o.nrmse, 3, plain=True)} | '
            f'{fmt(o.noise_rms, 3, plain=True)} | {fmt(o.fit_denoised, 4, plain=True)} | {fmt(o.residual_rms, 3, plain=True)} |'
        )
    if len(res.params) > 1:
        names = [p.name.partition('.')[2] for p in res.params]
        lines += ['', 'Correlation of the fitted parameters (log scale):', '', '| | ' + ' | '.join(names) + ' |']
        lines.append('|---' * (len(names) + 1) + '|')
        for j, nm in enumerate(names):
            lines.append(f'| {nm} | ' + ' | '.join(fmt(float(v), 3, plain=True) for v in res.correlation[j]) + ' |')
    params = 'Parameter file: bench_params.yaml.' if res.success else 'No parameter file: the fit did not succeed.'
    lines += ['', f'Figures: overlay.png (measured vs fitted model), residuals.png. {params}']
    if res.notes:
        lines += ['', *[f'- {n}' for n in res.notes]]
    return '\n'.join(lines) + '\n'


def write_outputs(res: IdentifyResult, out: str | Path) -> list[Path]:
    """Write :data:`FILES` into ``out`` (created; a folder that cannot be: a
    :class:`~rrsa_hil.output.UsageError` naming it), bench_params.yaml only for a fit that succeeded
    (``res.success``); returns the paths."""
    out = check_output_dir(out, '--out')
    emit(res.as_json(), str(out / 'identify.json'))
    (out / 'identify.md').write_text(report_markdown(res))
    files = [out / 'identify.json', out / 'identify.md']
    if res.success:  # a fit that did not succeed gives no parameters to run a twin with
        files.append(write_param_file(res, out / 'bench_params.yaml'))
    files.append(plot_overlay(res, out / 'overlay.png'))
    files.append(plot_residuals(res, out / 'residuals.png'))
    return files
