"""Damping-sweep study (docs/studies.md): compensation that follows the bench's damping.

The HIL scenario of the other bench studies (ISO-B 70 km/h, the jeep), every compensator designed
at 0 Ns/m (``compensator.design_damping``), the bench's damping (``bench_plant.damping``) swept
over 0..5000 Ns/m, for the :data:`VARIANTS`: the fixed designs ``inverse`` and ``model_following``,
``scheduled`` (its ``base_design`` redesigned for the bench's damping) and ``adaptive`` (adaptive
time series in front of the base design at the design damping), each on both base designs.

- ``start``: the damping set at the start of a ``duration`` s run, one run per (variant, damping):
  J2 (``tracking_error_nrms``, %), the interlock trip (cause, time), max |Kollmorgen current| (A),
  the saturated fraction, and the gain / phase / delay margins of the linearised loop
  (:func:`rrsa_hil.studies.margins.margin_point`; adaptive: the ATS at its initial coefficients).
  Also the fixed designs matched to the bench (``design_damping`` = bench damping): what
  ``scheduled`` should be when the damping is set at the start.
- ``midrun``: ONE run per variant in which the bench's damping climbs a staircase
  0 -> 500 -> ... -> 5000 Ns/m, a :class:`~rrsa_hil.sim.engine.ParamChange` every ``segment`` s;
  J2 per segment, its first ``skip`` s left out (the transient of the change; also at the run's
  start), and the trip. ``reference_j2``: J2 over the same window of the variant's fixed design
  at its own design point (bench at 0 Ns/m all along): the claim's yardstick, on the same road.

The same staircase through the graph's parameter service is :mod:`rrsa_hil.tools.following_graph`.

Files: ``following.csv`` (every point: :data:`PARAMS`, then :data:`KEYS`), ``following.png`` and
``following.md``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rrsa_bench_sim import indicators as ind
from rrsa_hil.analysis.figures import figure, save
from rrsa_hil.config import scenario
from rrsa_hil.config.run import RunConfig
from rrsa_hil.sim import engine
from rrsa_hil.sim.engine import ParamChange
from rrsa_hil.studies.bench_common import HIL_SCENARIO
from rrsa_hil.studies.common import DEFAULT_DURATION, Log, md_table, pmap, write_csv, write_md
from rrsa_hil.studies.margins import margin_point

#: Kinds that follow the bench's damping (they take a ``compensator.base_design``).
FOLLOWING = ('scheduled', 'adaptive')
FIXED = ('inverse', 'model_following')
DESIGN_DAMPING = 0.0
BENCH_DAMPINGS = tuple(float(c) for c in np.arange(0.0, 5001.0, 500.0))
#: Default simulated time per level of the mid-run staircase, s, and the start of each segment left out of its J2, s.
SEGMENT = 2.0
SKIP = 0.25
DAMPING = 'bench_plant.damping'
PARAMS = (
    'sweep',
    'variant',
    'compensator.kind',
    'compensator.base_design',
    'compensator.design_damping',
    DAMPING,
    'segment',
    'segment_start_s',
    'segment_end_s',
)
KEYS = (
    'tracking_error_nrms',
    'reference_j2',
    'tripped',
    'trip',
    'max_abs_current',
    'kollmorgen_saturation_fraction',
    'kollmorgen_current_rms',
    'stable',
    'delay_margin_ms',
    'gain_margin_db',
    'phase_margin_deg',
    'margin_note',
    'complete',
    'steps',
    'duration_reached',
)


@dataclass(frozen=True)
class Variant:
    """A compensator of the sweep: ``kind`` and, for the following kinds, its ``base`` design; ``matched``:
    a fixed design redesigned for the bench (design damping = bench damping), the sweep's yardstick."""

    name: str
    kind: str
    base: str
    matched: bool = False

    @property
    def reference(self) -> str:
        """The fixed design whose J2 at its own design point the variant is held to."""
        return self.base

    def overrides(self, bench: float) -> dict[str, Any]:
        """``node.parameter`` overrides of the variant with the bench at ``bench`` Ns/m."""
        ov: dict[str, Any] = {
            'compensator.kind': self.kind,
            'compensator.design_damping': bench if self.matched else DESIGN_DAMPING,
            DAMPING: bench,
        }
        if self.kind in FOLLOWING:
            ov['compensator.base_design'] = self.base
        return ov


VARIANTS = (
    Variant('inverse', 'inverse', 'inverse'),
    Variant('model_following', 'model_following', 'model_following'),
    Variant('scheduled(inverse)', 'scheduled', 'inverse'),
    Variant('scheduled(model_following)', 'scheduled', 'model_following'),
    Variant('adaptive(inverse)', 'adaptive', 'inverse'),
    Variant('adaptive(model_following)', 'adaptive', 'model_following'),
)
MATCHED = (
    Variant('inverse matched', 'inverse', 'inverse', matched=True),
    Variant('model_following matched', 'model_following', 'model_following', matched=True),
)
#: Variant name -> variant (of both tuples).
BY_NAME = {v.name: v for v in (*VARIANTS, *MATCHED)}


def variant(name: str) -> Variant:
    """The variant called ``name`` (a KeyError names the known ones)."""
    try:
        return BY_NAME[name]
    except KeyError:
        msg = f'unknown variant {name!r}; known: {", ".join(BY_NAME)}'
        raise KeyError(msg) from None


# --- one run with the damping set at the start ----------------------------------------------------


@dataclass(frozen=True)
class StartPoint:
    variant: Variant
    bench: float
    duration: float


def _label(p: Any) -> str:
    if isinstance(p, StartPoint):
        return f'start: {p.variant.name}, bench {p.bench:g} Ns/m'
    return f'mid-run: {p.variant.name}, staircase {"/".join(f"{c:g}" for c in p.levels)} Ns/m'


def _trip(res: engine.RunResult) -> dict[str, Any] | None:
    return None if res.trip is None else {'cause': res.trip.cause, 'step': res.trip.step, 'time': res.trip.time}


def margins_of(overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Stability and margins of the linearised loop with ``overrides`` (the compensator and bench keys);
    all None with ``margin_note`` when the linear loop cannot be built for the variant."""
    try:
        m = margin_point(dict(overrides))
    except Exception as exc:  # noqa: BLE001 - a kind the linear loop does not model yet: no margin, said in the row
        return {'stable': None, 'delay_margin_ms': None, 'gain_margin_db': None, 'phase_margin_deg': None,
                'margin_note': f'no linear loop: {type(exc).__name__}: {exc}'}  # fmt: skip
    return {k: m[k] for k in ('stable', 'delay_margin_ms', 'gain_margin_db', 'phase_margin_deg')} | {'margin_note': None}


def start_point(p: StartPoint) -> dict[str, Any]:
    """One run with the bench at ``p.bench`` from the start (in a worker process): a row of :data:`KEYS`."""
    ov = p.variant.overrides(p.bench)
    cfg = scenario.load(HIL_SCENARIO, {**ov, 'duration': p.duration})
    res = engine.run(cfg)
    m = res.metrics
    assert isinstance(m, dict)  # noqa: S101 - a single run: narrows the type
    trip = _trip(res)
    return {
        'sweep': 'start',
        'variant': p.variant.name,
        **ov,
        'tracking_error_nrms': m['tracking_error_nrms'],
        'tripped': trip is not None,
        'trip': trip,
        'max_abs_current': float(np.max(np.abs(res.signals['koll_current']))),
        'kollmorgen_saturation_fraction': m['kollmorgen_saturation_fraction'],
        'kollmorgen_current_rms': m['kollmorgen_current_rms'],
        **margins_of(ov),
        'complete': m['complete'],
        'steps': m['steps'],
        'duration_reached': m['duration_reached'],
        'diverged': res.diverged,
    }


# --- segments of a run whose damping changes ----------------------------------------------------


def nrms(ref: np.ndarray, out: np.ndarray) -> float | None:
    """J2 = 100 std(out - ref) / std(ref), % (the metric ``tracking_error_nrms``); None for fewer than 3
    samples, a constant reference or a non-finite result."""
    if len(ref) < 3:
        return None
    j2 = ind.tracking_nrms(np.asarray(ref), np.asarray(out))
    return j2 if math.isfinite(j2) else None


def staircase(levels: Sequence[float], segment: float, fs: float) -> list[ParamChange]:
    """The changes of the staircase: ``levels[i]`` from step ``round(i segment fs)`` on (``levels[0]``
    is the bench's damping at the start, no change)."""
    return [ParamChange(round(i * segment * fs), DAMPING, float(v)) for i, v in enumerate(levels) if i > 0]


def segment_rows(
    signals: Mapping[str, np.ndarray],
    events: Sequence[tuple[int, float]],
    fs: float,
    skip: float,
    current_limit: float,
    trip: Mapping[str, Any] | None = None,
    reference: Mapping[str, np.ndarray] | None = None,
) -> list[dict[str, Any]]:
    """One row per segment of a run: ``events`` = (step the damping acts from, damping Ns/m), the first
    at step 0; a segment runs to the next event (or the run's last step) and its J2 leaves out its first
    ``skip`` s. ``reference``: signals of another run on the same road (its J2 over the same window is
    ``reference_j2``). Segments the run never reached (it stopped first) have no row."""
    n = len(signals['theta_ref'])
    k_skip = round(skip * fs)
    rows = []
    for i, (k0, damping) in enumerate(events):
        if k0 >= n:
            break
        k1 = events[i + 1][0] if i + 1 < len(events) else n
        k1 = min(k1, n)
        w = slice(min(k0 + k_skip, k1), k1)
        cur = np.asarray(signals['koll_current'][k0:k1])
        stats = ind.current_stats(cur, current_limit)
        ref_j2 = None
        if reference is not None and len(reference['theta_ref']) >= k1:
            ref_j2 = nrms(reference['theta_ref'][w], reference['theta_out'][w])
        tripped = trip is not None and k0 <= int(trip['step']) < k1
        rows.append(
            {
                'segment': i,
                DAMPING: float(damping),
                'segment_start_s': k0 / fs,
                'segment_end_s': (k1 - 1) / fs,
                'tracking_error_nrms': nrms(np.asarray(signals['theta_ref'][w]), np.asarray(signals['theta_out'][w])),
                'reference_j2': ref_j2,
                'tripped': tripped,
                'trip': dict(trip) if tripped and trip is not None else None,
                'max_abs_current': float(np.max(np.abs(cur))),
                'kollmorgen_saturation_fraction': stats.saturation_fraction,
                'kollmorgen_current_rms': stats.rms,
                'steps': k1 - k0,
            }
        )
    return rows


@dataclass(frozen=True)
class MidrunPoint:
    """One staircase run of ``variant``: ``levels`` Ns/m, ``segment`` s each."""

    variant: Variant
    levels: tuple[float, ...]
    segment: float
    skip: float


def midrun_config(v: Variant, levels: Sequence[float], segment: float) -> RunConfig:
    """The scenario of a staircase run: the bench at ``levels[0]`` at the start, ``len(levels) * segment`` s."""
    return scenario.load(HIL_SCENARIO, {**v.overrides(levels[0]), 'duration': len(levels) * segment})


def reference_run(v: Variant, duration: float) -> engine.RunResult:
    """The variant's fixed design at its own design point (bench at the design damping all along)."""
    ref = variant(v.reference)
    return engine.run(scenario.load(HIL_SCENARIO, {**ref.overrides(DESIGN_DAMPING), 'duration': duration}))


def midrun_point(p: MidrunPoint) -> dict[str, Any]:
    """The staircase run (in a worker process): its segment rows and its trip."""
    cfg = midrun_config(p.variant, p.levels, p.segment)
    changes = staircase(p.levels, p.segment, cfg.fs)
    res = engine.run(cfg, changes)
    ref = reference_run(p.variant, cfg.duration)
    trip = _trip(res)
    events = [(0, p.levels[0]), *((c.step, float(c.value)) for c in changes)]
    rows = segment_rows(res.signals, events, cfg.fs, p.skip, cfg.controller.current_limit, trip, ref.signals)
    base = {k: v for k, v in p.variant.overrides(p.levels[0]).items() if k != DAMPING}
    return {
        'variant': p.variant.name,
        'trip': trip,
        'steps': res.steps,
        'n_steps': cfg.n_steps,
        'rows': [{'sweep': 'midrun', 'variant': p.variant.name, **base, **r} for r in rows],
    }


# --- the study ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class FollowingResult:
    """Rows of the start-set sweep (:data:`VARIANTS` and :data:`MATCHED`) and of the mid-run segments."""

    start: Sequence[Mapping[str, Any]]
    midrun: Sequence[Mapping[str, Any]]
    midrun_trips: Mapping[str, Mapping[str, Any] | None]
    duration: float
    segment: float
    skip: float
    levels: tuple[float, ...] = field(default=BENCH_DAMPINGS)

    def point(self, name: str, bench: float) -> Mapping[str, Any]:
        return next(r for r in self.start if r['variant'] == name and r[DAMPING] == bench)

    def curve(self, name: str, key: str = 'tracking_error_nrms') -> list[Any]:
        return [self.point(name, c)[key] for c in self.levels]

    def design_point(self, name: str) -> float:
        """J2 of the fixed design ``name`` at its own design point (bench at the design damping), %."""
        return float(self.point(name, DESIGN_DAMPING)['tracking_error_nrms'])

    def segments(self, name: str) -> list[Mapping[str, Any]]:
        return [r for r in self.midrun if r['variant'] == name]

    @property
    def summary(self) -> list[str]:
        return summary_lines(self)


def fmt_num(v: Any, fmt: str = '.2f') -> str:
    """``v`` formatted, ``-`` for None or a non-finite number."""
    return '-' if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def claim(res: FollowingResult, name: str) -> tuple[int, int, float]:
    """(start-set points with J2 <= the reference design's J2 at its design point, points, largest J2 / that value)."""
    ref = res.design_point(variant(name).reference)
    tripped = {r['bench_plant.damping'] for r in res.start if r['variant'] == name and r['tripped']}
    pts = [(c, float(x)) for c, x in zip(res.levels, res.curve(name)) if x is not None]
    # A tripped run's J2 covers only the steps before the trip: it never meets the claim.
    return sum(1 for c, x in pts if x <= ref and c not in tripped), len(res.levels), max(x for _, x in pts) / ref


def midrun_claim(res: FollowingResult, name: str) -> tuple[int, int, float]:
    """(segments with J2 <= the reference design's J2 over the same window at its design point, segments, worst ratio)."""
    segs = [r for r in res.segments(name) if r['tracking_error_nrms'] is not None and r['reference_j2']]
    ratios = [float(r['tracking_error_nrms']) / float(r['reference_j2']) for r in segs]
    return sum(1 for x in ratios if x <= 1.0), len(res.segments(name)), max(ratios, default=math.nan)


def summary_lines(res: FollowingResult) -> list[str]:
    lines = []
    lo, hi = res.levels[0], res.levels[-1]
    for v in VARIANTS:
        j2 = res.curve(v.name)
        dm = res.curve(v.name, 'delay_margin_ms')
        trips = [r for r in res.start if r['variant'] == v.name and r['tripped']]
        ok, n, worst = claim(res, v.name)
        mok, mn, mworst = midrun_claim(res, v.name)
        mtrip = res.midrun_trips.get(v.name)
        lines.append(
            f'following: {v.name}: J2 {fmt_num(j2[0])} % at {lo:g} -> {fmt_num(j2[-1])} % at {hi:g} Ns/m '
            f'(max {fmt_num(max(x for x in j2 if x is not None))}), delay margin {fmt_num(dm[0])} -> {fmt_num(dm[-1])} ms, '
            f'max |i| {max(float(r["max_abs_current"]) for r in res.start if r["variant"] == v.name):.1f} A, '
            f'{len(trips)} trip(s); J2 <= {v.reference} at its design point ({res.design_point(v.reference):.2f} %) '
            f'at {ok}/{n} dampings (worst x{worst:.2f}); mid-run staircase: {mok}/{mn} segments within the same '
            f'window of the design point (worst x{fmt_num(mworst)}), '
            + ('no trip' if mtrip is None else f'TRIP {mtrip["cause"]} at t = {mtrip["time"]:.3f} s')
        )
    for m in MATCHED:
        lines.append(f'following: {m.name} (design = bench): J2 {" ".join(fmt_num(x) for x in res.curve(m.name))} %')
    return lines


def following(
    duration: float | None = None,
    jobs: int = 1,
    log: Log | None = None,
    levels: Sequence[float] = BENCH_DAMPINGS,
    segment: float = SEGMENT,
    skip: float = SKIP,
    variants: Sequence[Variant] = VARIANTS,
) -> FollowingResult:
    """Compute the sweeps: ``duration`` s per start-set run (default 30, the study's); the staircase run
    is ``len(levels) * segment`` s whatever ``duration``."""
    log = log or Log('following')
    duration = DEFAULT_DURATION if duration is None else duration
    levels = tuple(float(c) for c in levels)
    named = {v.name for v in variants}
    matched = [m for m in MATCHED if m.reference in {v.reference for v in variants}]
    tasks: list[Any] = [StartPoint(v, c, duration) for v in (*variants, *matched) for c in levels]
    tasks += [MidrunPoint(v, levels, segment, skip) for v in variants]
    done = pmap(_point, tasks, jobs, log, label=_label)
    start = [r for r in done if 'rows' not in r]
    mid = [r for r in done if 'rows' in r]
    for r in mid:
        if r['trip'] is not None:
            log(f'WARNING: mid-run {r["variant"]}: interlock trip {r["trip"]["cause"]} at t = {r["trip"]["time"]:.3f} s')
    return FollowingResult(
        start,
        [row for r in mid for row in r['rows']],
        {r['variant']: r['trip'] for r in mid if r['variant'] in named},
        duration,
        segment,
        skip,
        levels,
    )


def _point(p: StartPoint | MidrunPoint) -> dict[str, Any]:
    return start_point(p) if isinstance(p, StartPoint) else midrun_point(p)


# --- files --------------------------------------------------------------------------------------


def _present(res: FollowingResult, names: Sequence[str]) -> list[str]:
    have = {r['variant'] for r in res.start}
    return [n for n in names if n in have]


def j2_table(res: FollowingResult) -> tuple[list[str], list[list[str]]]:
    """Start-set J2 (%) per bench damping (rows) and variant (columns, then the matched fixed designs)."""
    names = _present(res, [*(v.name for v in VARIANTS), *(m.name for m in MATCHED)])
    rows = []
    for c in res.levels:
        cells = []
        for n in names:
            p = res.point(n, c)
            cells.append(fmt_num(p['tracking_error_nrms']) + (' TRIP' if p['tripped'] else ''))
        rows.append([f'{c:g}', *cells])
    return ['bench damping, Ns/m', *names], rows


def margin_table(res: FollowingResult) -> tuple[list[str], list[list[str]]]:
    names = _present(res, [v.name for v in VARIANTS])
    rows = [[f'{c:g}', *(fmt_num(res.point(n, c)['delay_margin_ms']) for n in names)] for c in res.levels]
    return ['bench damping, Ns/m', *names], rows


def current_table(res: FollowingResult) -> tuple[list[str], list[list[str]]]:
    """Per variant over the sweep: max |i|, largest saturated fraction, trips, smallest delay margin."""
    rows = []
    for n in _present(res, [v.name for v in VARIANTS]):
        pts = [res.point(n, c) for c in res.levels]
        dms = [p['delay_margin_ms'] for p in pts if p['delay_margin_ms'] is not None]
        notes = {p['margin_note'] for p in pts if p.get('margin_note')}
        rows.append(
            [
                n,
                f'{max(float(p["max_abs_current"]) for p in pts):.1f}',
                f'{max(float(p["kollmorgen_saturation_fraction"] or 0.0) for p in pts):.4f}',
                str(sum(1 for p in pts if p['tripped'])),
                f'{sum(1 for p in pts if p["stable"])}/{len(pts)}' if not notes else 'not modelled',
                fmt_num(min(dms)) if dms else '-',
            ]
        )
    headers = ['variant', 'max abs current, A', 'max saturated fraction', 'trips', 'linear loop stable', 'min delay margin, ms']
    return headers, rows


def midrun_table(res: FollowingResult) -> tuple[list[str], list[list[str]]]:
    """Mid-run J2 (%) per segment (rows) and variant (columns: J2, then the reference over the same window)."""
    names = [v.name for v in VARIANTS if res.segments(v.name)]
    refs = [r for r in FIXED if any(variant(n).reference == r for n in names)]
    n_seg = max(len(res.segments(n)) for n in names)
    rows = []
    for i in range(n_seg):
        segs = {n: next((r for r in res.segments(n) if r['segment'] == i), None) for n in names}
        any_seg = next(s for s in segs.values() if s is not None)
        cells = [
            fmt_num(s['tracking_error_nrms']) + (' TRIP' if s['tripped'] else '') if s else 'not reached' for s in segs.values()
        ]
        ref_cells = []
        for ref in refs:
            s = next((segs[n] for n in names if variant(n).reference == ref and segs[n] is not None), None)
            ref_cells.append(fmt_num(s['reference_j2']) if s else '-')
        rows.append(
            [f'{any_seg[DAMPING]:g}', f'{any_seg["segment_start_s"]:.2f}-{any_seg["segment_end_s"]:.2f}', *cells, *ref_cells]
        )
    return ['bench damping, Ns/m', 'segment, s', *names, *(f'{r} at design point (same window)' for r in refs)], rows


def findings(res: FollowingResult) -> list[str]:
    """What the numbers show, as sentences with the numbers."""
    out = []
    for name in _present(res, list(FIXED)):
        j2 = res.curve(name)
        dm = res.curve(name, 'delay_margin_ms')
        trips = sum(1 for r in res.start if r['variant'] == name and r['tripped'])
        unstable = sum(1 for r in res.start if r['variant'] == name and r['stable'] is False)
        out.append(
            f'- Fixed {name} (designed at {DESIGN_DAMPING:g} Ns/m): J2 {fmt_num(j2[0])} % at {res.levels[0]:g} -> '
            f'{fmt_num(j2[-1])} % at {res.levels[-1]:g} Ns/m; delay margin {fmt_num(dm[0])} -> {fmt_num(dm[-1])} ms. '
            f'The linear loop is {"unstable at " + str(unstable) + " points" if unstable else "stable at every point"}'
            f' and the runs trip at {trips} of {len(res.levels)} points'
            + (
                ''
                if trips or unstable
                else ': the loop degrades but does not go unstable over this range, so "trips where '
                'unstable" does not occur here.'
            )  # fmt: skip
        )
    for name in _present(res, [v.name for v in VARIANTS if v.kind in FOLLOWING]):
        v = variant(name)
        ok, n, worst = claim(res, name)
        j2 = [x for x in res.curve(name) if x is not None]
        ref = res.design_point(v.reference)
        line = (
            f'- {name}: J2 {fmt_num(min(j2, default=None))}-{fmt_num(max(j2, default=None))} % over the sweep, '
            f'at or below {v.reference} at its design point ({ref:.2f} %) at {ok}/{n} dampings (worst x{worst:.2f})'
        )
        if v.kind == 'scheduled' and f'{v.base} matched' in {r['variant'] for r in res.start}:
            pairs = [(a, b) for a, b in zip(res.curve(name), res.curve(f'{v.base} matched')) if a is not None and b is not None]
            diff = max((abs(float(a) - float(b)) for a, b in pairs), default=math.inf)
            if diff <= 1e-9:
                line += (
                    f'; it equals the fixed {v.base} designed for the bench at each damping (largest J2 difference '
                    f'{diff:.2g} %): where J2 rises, it is the matched design that rises (the reference spectrum against '
                    'the bench loop), not a mismatch'
                )
            else:
                line += f'; it differs from the fixed {v.base} designed for the bench by up to {diff:.3g} % J2'
        trips = sum(1 for r in res.start if r['variant'] == name and r['tripped'])
        mtrip = res.midrun_trips.get(name)
        mok, mn, mworst = midrun_claim(res, name)
        line += (
            f'; {trips} trip(s) set at the start, mid-run {"no trip" if mtrip is None else "TRIP " + str(mtrip["cause"])}, '
            f'{mok}/{mn} segments at or below the design point over the same window (worst x{fmt_num(mworst)}).'
        )
        out.append(line)
    return out


def render_following(res: FollowingResult, out: Path) -> list[Path]:
    """``following.csv``, ``following.png`` and ``following.md``."""
    files = [write_csv(out / 'following.csv', PARAMS, [*res.start, *res.midrun], KEYS), plot(out / 'following.png', res)]
    jh, jr = j2_table(res)
    mh, mr = margin_table(res)
    ch, cr = current_table(res)
    sh, sr = midrun_table(res)
    sections = [
        f'HIL scenario {HIL_SCENARIO} (ISO-B 70 km/h, the jeep), every design at {DESIGN_DAMPING:g} Ns/m; the bench damping '
        f'set at the start of a {res.duration:g} s run (one run per point), and changed mid-run in one run per variant '
        f'(a staircase {"/".join(f"{c:g}" for c in res.levels)} Ns/m, {res.segment:g} s per level, J2 per level without '
        f'its first {res.skip:g} s). J2 = tracking_error_nrms, 100 std(theta_out - theta_ref) / std(theta_ref), %. '
        'Delay margins: the linearised loop (adaptive: the ATS at its initial coefficients).',
        '## J2, %, bench damping set at the start\n\n' + md_table(jh, jr),
        '## Delay margin of the linearised loop, ms\n\n' + md_table(mh, mr),
        '## Current, saturation, trips over the sweep\n\n' + md_table(ch, cr),
        '## J2, %, bench damping changed mid-run (engine, one run per variant)\n\n' + md_table(sh, sr),
        '## Findings\n\n' + '\n'.join(findings(res)),
    ]
    files.append(write_md(out / 'following.md', 'Compensation that follows the damping: damping sweep', sections))
    return files


#: Colour per variant (matplotlib's tab10 by index), the same in the graph sweep's figure.
COLOURS = {v.name: f'C{i}' for i, v in enumerate(VARIANTS)}


def plot(path: Path, res: FollowingResult) -> Path:
    """J2 vs bench damping (start-set lines, mid-run markers, the fixed designs at their design point dashed),
    J2 relative to the design point over the same window, delay margin, max |current|."""
    fig, axes = figure(2, 2, (15.0, 10.0), grid=0.3)
    ax = axes[0][0]
    names = _present(res, [v.name for v in VARIANTS])
    for n in names:
        ax.plot(
            res.levels, [np.nan if x is None else x for x in res.curve(n)], 'o-', color=COLOURS[n], label=f'{n} (set at start)'
        )
        segs = res.segments(n)
        ax.plot(
            [s[DAMPING] for s in segs],
            [np.nan if s['tracking_error_nrms'] is None else s['tracking_error_nrms'] for s in segs],
            'x',
            ms=8,
            mew=2,
            color=COLOURS[n],
        )
    for ref in _present(res, list(FIXED)):
        ax.axhline(res.design_point(ref), ls='--', lw=1.2, color=COLOURS[ref], label=f'{ref} at its design point')
    ax.plot([], [], 'kx', ms=8, mew=2, label='x: changed mid-run (per segment)')
    ax.set_xlabel('bench damping, Ns/m')
    ax.set_ylabel('J2 (tracking error NRMS), %')
    ax.set_ylim(bottom=0.0)
    ax.set_title(f'J2, design damping {DESIGN_DAMPING:g} Ns/m')
    ax.legend(fontsize=7)
    ax = axes[0][1]
    for n in names:
        segs = [s for s in res.segments(n) if s['tracking_error_nrms'] is not None and s['reference_j2']]
        ax.plot(
            [s[DAMPING] for s in segs],
            [s['tracking_error_nrms'] / s['reference_j2'] for s in segs],
            'x-',
            color=COLOURS[n],
            label=n,
        )
    ax.axhline(1.0, color='black', lw=0.8)
    ax.set_yscale('log')
    ax.set_xlabel('bench damping of the segment, Ns/m')
    ax.set_ylabel('J2 / J2 of the base design at its design point (same window)')
    ax.set_title('mid-run staircase: J2 relative to the design point')
    ax.legend(fontsize=7)
    ax = axes[1][0]
    for n in names:
        ax.plot(
            res.levels, [np.nan if x is None else x for x in res.curve(n, 'delay_margin_ms')], 'o-', color=COLOURS[n], label=n
        )
    ax.set_xlabel('bench damping, Ns/m')
    ax.set_ylabel('delay margin, ms')
    ax.set_title('delay margin of the linearised loop (adaptive: initial coefficients)')
    ax.legend(fontsize=7)
    ax = axes[1][1]
    for n in names:
        ax.plot(res.levels, res.curve(n, 'max_abs_current'), 'o-', color=COLOURS[n], label=n)
    limit = scenario.load(HIL_SCENARIO).controller.current_limit
    ax.axhline(limit, ls=':', color='black', lw=1.0, label=f'current limit {limit:g} A')
    ax.set_xlabel('bench damping, Ns/m')
    ax.set_ylabel('max |Kollmorgen current|, A')
    ax.set_title('current (set at start)')
    ax.legend(fontsize=7)
    fig.suptitle(f'Compensation that follows the damping ({HIL_SCENARIO}, {res.duration:g} s per point)')
    return save(fig, path)
