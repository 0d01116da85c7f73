"""What ``rrsa analyze --out`` and the run script leave of a recorded run: plots, signals CSV, Markdown report.

:func:`write_outputs` writes the plots of :mod:`rrsa_hil.analysis.plots`, ``signals.csv``
(:func:`rrsa_hil.analysis.run.write_csv`) and ``report.md`` (:func:`report_markdown`);
:func:`summary_plots` is what the run script calls to leave the plots beside the bag.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from rrsa_bench_sim.iso2631 import CREST_FACTOR_LIMIT, MTVV_RATIO_LIMIT, VDV_RATIO_LIMIT
from rrsa_hil.analysis.plots import make_plots
from rrsa_hil.analysis.run import CSV_NAME, REPORT_NAME, SIGNAL_UNITS, Analysis, load, signal_names, write_csv
from rrsa_hil.bag.layout import BagRun
from rrsa_hil.errors import HilError
from rrsa_hil.output import check_output_dir, fmt
from rrsa_hil.sim.metrics import METRIC_KEYS, METRIC_UNITS, MIN_RATED_DURATION, trip_text
from rrsa_msgs_py import contract as C


def fmt6(v: Any) -> str:
    """A value of the report: 6 significant digits, ``-`` when missing."""
    return fmt(v, 6, plain=True)


def metrics_table(metrics: Mapping[str, Any]) -> str:
    """Markdown table of the metrics (key, value, unit), in METRIC_KEYS order."""
    lines = ['| metric | value | unit |', '| --- | ---: | --- |']
    cells = {k: trip_text(v) if isinstance(v, Mapping) else fmt6(v) for k, v in ((k, metrics.get(k)) for k in METRIC_KEYS)}
    lines += [f'| {k} | {cells[k]} | {METRIC_UNITS[k]} |' for k in METRIC_KEYS]
    return '\n'.join(lines)


def comfort_lines(metrics: Mapping[str, Any]) -> list[str]:
    """What the report says of comfort: the weighting used and whether the RMS is enough by the
    standard's rule (crest factor > 9, MTVV/a_w > 1.5, VDV/(a_w T^1/4) > 1.75 ask for MTVV and VDV)."""
    m = metrics
    weighting = m.get('comfort_weighting')
    name = {'thesis': "the study's third-order filter (thesis)", 'iso2631': "ISO 2631-1's Wk (iso2631)"}.get(
        str(weighting), str(weighting)
    )
    lines = [
        f'Weighting: {name}. a_w = {fmt6(m.get("comfort_rms"))} m/s^2 ({m.get("comfort_class") or "-"}), '
        f'crest factor {fmt6(m.get("comfort_crest_factor"))}, MTVV {fmt6(m.get("comfort_mtvv"))} m/s^2, '
        f'VDV {fmt6(m.get("comfort_vdv"))} m/s^1.75.',
        '',
    ]
    sufficient = m.get('comfort_rms_sufficient')
    if sufficient is None:
        lines.append(
            "The standard's measures could not be computed or rated (diverged, or a run shorter than "
            f'{MIN_RATED_DURATION:g} s: measured, not rated, so no comfort class).'
        )
        return lines
    crest, r_mtvv, r_vdv = (m.get(k) for k in ('comfort_crest_factor', 'comfort_mtvv_ratio', 'comfort_vdv_ratio'))
    reasons = []
    if crest is not None and crest > CREST_FACTOR_LIMIT:
        reasons.append(f'the crest factor {fmt6(crest)} is above {CREST_FACTOR_LIMIT:g}')
    if r_mtvv is not None and r_mtvv > MTVV_RATIO_LIMIT:
        reasons.append(f'MTVV/a_w = {fmt6(r_mtvv)} is above {MTVV_RATIO_LIMIT:g}')
    if r_vdv is not None and r_vdv > VDV_RATIO_LIMIT:
        reasons.append(f'VDV/(a_w T^1/4) = {fmt6(r_vdv)} is above {VDV_RATIO_LIMIT:g}')
    if sufficient:
        lines.append(
            f'The RMS alone is enough by ISO 2631-1: crest factor {fmt6(crest)} <= {CREST_FACTOR_LIMIT:g}, '
            f'MTVV/a_w {fmt6(r_mtvv)} <= {MTVV_RATIO_LIMIT:g}, VDV/(a_w T^1/4) {fmt6(r_vdv)} <= {VDV_RATIO_LIMIT:g}.'
        )
    else:
        lines.append(
            '**The RMS alone is not enough by ISO 2631-1** (it underestimates shocks): '
            + '; '.join(reasons)
            + f'. Judge comfort by MTVV {fmt6(m.get("comfort_mtvv"))} m/s^2'
            + f' and VDV {fmt6(m.get("comfort_vdv"))} m/s^1.75 as well.'
        )
    return lines


def damping_rows(run: BagRun) -> list[tuple[int, float, float]]:
    """The report's damping rows ``(effective step, damping, previous)``: the first event (the initial
    value) and every change. An event with the same value before and after (a bag of an older run,
    where a change of another bench parameter went out as one) is no damping change."""
    return [e for i, e in enumerate(run.damping_events) if i == 0 or e[1] != e[2]]


def report_markdown(a: Analysis, plots: Sequence[Path] = (), csv: Path | None = None) -> str:
    """The short Markdown report of a run."""
    if a.complete is None:
        status = 'unknown (no duration parameter)'
    elif a.complete:
        status = 'complete'
    else:
        status = f'**INCOMPLETE**: reached t = {a.t_reached:.6g} s of {a.duration:.6g} s'
    vehicle = a.param(C.NODE_QUARTER_CAR, 'vehicle', '-')
    rows = [
        ('bag', f'`{a.bag}`'),
        ('mode', a.mode),
        ('vehicle', vehicle),
        ('parameters', f'`{a.params_source}`' if a.params else a.params_source),
        ('steps recorded', f'{a.steps_recorded} of {a.expected_steps if a.expected_steps else "?"} ({C.STEP_HZ} Hz)'),
        ('simulated time reached', f'{a.t_reached:.6g} s' + (f' of {a.duration:.6g} s' if a.duration else '')),
        ('run', status),
        *([('interlock trip', trip_text(a.metrics['trip']))] if a.metrics.get('trip') else []),
        ('static wheel load (ms + mu) g', f'{a.static_load:.6g} N'),
    ]
    if a.mode == 'hil':
        rows += [
            ('Kollmorgen current limit', f'{fmt6(a.current_limit)} A'),
            ('load-cell full scale', f'{a.load_cell_full_scale:g} N'),
            ('bench damping (start)', f'{fmt6(a.param(C.NODE_BENCH_PLANT, "damping"))} Ns/m'),
            ('compensator', f'{a.param(C.NODE_COMPENSATOR, "kind", "-")}, f_cut {fmt6(a.param(C.NODE_COMPENSATOR, "f_cut"))} Hz'),
        ]
    else:
        ctl = a.params.get(C.NODE_RRSA_CONTROLLER, {})
        if ctl:
            rows.append(
                ('strategy', f'{ctl.get("strategy", "-")} (c {fmt6(ctl.get("c"))} Ns/m, c_s {fmt6(ctl.get("c_s"))} Ns/m)')
            )
    road = a.params.get(C.NODE_ROAD_PROFILE, {})
    if road:
        rows.append(
            (
                'road',
                f'{road.get("kind", "-")} class {road.get("iso_class", "-")}, '
                f'{fmt6(road.get("speed_kmh"))} km/h, seed {road.get("seed", "-")}',
            )
        )
    out = [f'# RRSA run report: {a.bag.name}', '', '## Run', '', '| item | value |', '| --- | --- |']
    out += [f'| {k} | {v} |' for k, v in rows]
    short = {t: n for t, n in a.per_step_counts.items() if a.expected_steps and n < a.expected_steps}
    if short:
        out += ['', 'Per-step topics short of the run length:', '']
        out += [f'- `{t}`: {n} messages' for t, n in short.items()]
    if a.run.duplicates:
        out += ['', f'Duplicate step messages in the bag: {a.run.duplicates} (the last one kept).']
    out += ['', '## Damping changes', '']
    events = damping_rows(a.run)
    if a.mode != 'hil':
        out.append('None (vehicle mode: no bench).')
    elif not events:
        out.append('No /bench/damping message in the bag.')
    else:
        out += ['| effective step | t (s) | damping (Ns/m) | previous (Ns/m) |', '| ---: | ---: | ---: | ---: |']
        out += [f'| {k} | {k / a.fs:.6g} | {v:g} | {p:g} |' for k, v, p in events]
        changes = sum(1 for k, v, p in events if v != p)
        out += [
            '',
            f'{changes} change(s) after the initial value.' if changes else 'No change during the run (initial value only).',
        ]
    out += ['', '## Comfort by ISO 2631-1', '', *comfort_lines(a.metrics)]
    out += ['', '## Metrics', '', metrics_table(a.metrics)]
    if a.notes:
        out += ['', '## Notes', ''] + [f'- {n}' for n in a.notes]
    if plots or csv:
        out += ['', '## Files', '']
        if csv is not None:
            out.append(
                f'- [`{csv.name}`]({csv.name}): every recorded signal, one row per step '
                f'(column `t_s`, then the signal names; SI units: '
                + ', '.join(f'{n} {SIGNAL_UNITS[n]}' for n in signal_names(a) if n in SIGNAL_UNITS)
                + ')'
            )
        for p in plots:
            out += ['', f'![{p.stem}]({p.name})']
    return '\n'.join(out) + '\n'


def write_outputs(a: Analysis, out_dir: str | Path) -> list[Path]:
    """Plots, CSV and report of ``a`` into ``out_dir`` (created; a folder that cannot be: a
    :class:`~rrsa_hil.output.UsageError` naming it); the files written."""
    out = check_output_dir(out_dir, '--out')
    pngs = make_plots(a, out)
    csv = write_csv(a, out / CSV_NAME)
    report = out / REPORT_NAME
    report.write_text(report_markdown(a, pngs, csv))
    return [*pngs, csv, report]


def summary_plots(bag_path: str | Path, out_dir: str | Path) -> list[Path]:
    """The summary PNGs of the bag's run into ``out_dir`` (what the run script leaves beside the bag).

    A bag that cannot be analysed (no step recorded, unreadable) gives no plots and one line
    on stderr, never an exception: the run script has already reported the run's outcome.
    """
    try:
        a = load(bag_path)
    except HilError as exc:
        sys.stderr.write(f'[plots] no summary plots: {exc}\n')
        return []
    return make_plots(a, Path(out_dir))
