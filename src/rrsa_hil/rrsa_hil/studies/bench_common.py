"""What the bench and HIL studies (:mod:`.bode`, :mod:`.robustness`, :mod:`.noise`,
:mod:`.discrete`, and :mod:`.calibration`, :mod:`.margins`, :mod:`.following`) share: the HIL
scenario they start from, the compensator design point, and the case-comparison table and traces
of the time-run studies (noise, discrete).

The HIL runs start from scenario ``iso_b_70`` (ISO-B 70 km/h, inverse compensation f_cut 250 Hz
designed at 0 Ns/m, bench damping 1000 Ns/m, road seed 1). The compensator is always designed
on the nominal bench model (the engine's behaviour), so perturbing the simulated bench tests
the design's robustness.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rrsa_hil.analysis.figures import figure, save
from rrsa_hil.config import scenario
from rrsa_hil.config.run import RunConfig
from rrsa_hil.output import fmt, pct
from rrsa_hil.studies.common import md_table, rel

HIL_SCENARIO = 'iso_b_70'
DESIGN = {'compensator.design_damping': 0.0}


def hil_config(overrides: dict[str, Any]) -> RunConfig:
    """The run configuration of :data:`HIL_SCENARIO` with :data:`DESIGN` and ``overrides``
    (``node.parameter`` names)."""
    return scenario.load(HIL_SCENARIO, {**DESIGN, **overrides})


# --- case comparisons of time runs (noise, discrete) ----------------------------------------------

TRACE_SIGNALS = ('theta_ref', 'theta_out', 'load_cell', 'koll_current')
COMPARE_KEYS = (
    'comfort_rms',
    'road_holding',
    'mean_power_mech',
    'rrsa_current_rms',
    'kollmorgen_current_rms',
    'kollmorgen_saturation_fraction',
    'load_cell_peak',
    'tracking_error_rms',
    'tracking_delay_ms',
    'tracking_error_nrms',
    'tracking_error_peak',
)


def run_status(r: Mapping[str, Any]) -> str:
    """How a run ended: its interlock trip, its divergence or its full duration."""
    if r.get('trip'):
        return f'interlock trip at {r["trip"]["time"]:.3f} s ({r["trip"]["cause"]})'
    if r['diverged']:
        return f'diverged at {r["duration"]:.3f} s'
    return f'ran {r["duration"]:g} s'


def cases_table(names: Sequence[str], runs: Sequence[Mapping[str, Any]]) -> str:
    """Metrics of each case and, for the others, the relative difference from the first."""
    ms = [r['metrics'] for r in runs]
    hdr = ['metric', *names, *[f'{n} vs {names[0]}' for n in names[1:]]]
    rows = [[q, *[fmt(m[q], 4) for m in ms], *[pct(rel(m[q], ms[0][q]), 2) for m in ms[1:]]] for q in COMPARE_KEYS]
    rows.append(['run', *[run_status(r) for r in runs], *['' for _ in runs[1:]]])
    return md_table(hdr, rows)


def plot_traces(
    path: Path, runs: Sequence[Mapping[str, Any]], names: Sequence[str], title: str, limit: float | None = None
) -> Path:
    """RRSA rotation, load-cell force and Kollmorgen current (A; ``limit`` drawn) of each case over time."""
    fig, axes = figure(3, 1, (10.0, 9.0), sharex=True)
    s0 = runs[0]['signals']
    axes[0, 0].plot(s0['t'], np.degrees(s0['theta_ref']), 'k-', lw=1.6, label='theta_ref', zorder=4)
    for i, (r, n, st) in enumerate(zip(runs, names, ('-', '--', ':', '-.'))):
        s = r['signals']
        lab = n + ('' if not r.get('trip') else f' (trip at {r["trip"]["time"]:.2f} s)')
        # The reference case (first) on top, the others underneath and lighter.
        kw = {'lw': 1.3, 'zorder': 3} if i == 0 else {'lw': 0.9, 'alpha': 0.75, 'zorder': 2}
        axes[0, 0].plot(s['t'], np.degrees(s['theta_out']), st, label=f'theta_out, {lab}', **kw)
        axes[1, 0].plot(s['t'], s['load_cell'], st, label=lab, **kw)
        axes[2, 0].plot(s['t'], s['koll_current'], st, label=lab, **kw)
    ref = np.degrees(s0['theta_ref'])
    span = max(float(np.ptp(ref)), 1e-3)
    axes[0, 0].set_ylim(float(np.min(ref)) - span, float(np.max(ref)) + span)
    axes[0, 0].set_ylabel('RRSA rotation, deg')
    axes[1, 0].set_ylabel('load-cell force, N')
    lc = max(float(np.max(np.abs(s0['load_cell']))), 1.0)
    axes[1, 0].set_ylim(-3.0 * lc, 3.0 * lc)
    axes[2, 0].set_ylabel('Kollmorgen current, A')
    if limit is not None:
        for sgn in (-1.0, 1.0):
            axes[2, 0].axhline(sgn * limit, color='red', lw=0.8, ls=':')
        axes[2, 0].set_ylim(-1.1 * limit, 1.1 * limit)
    axes[2, 0].set_xlabel('time, s')
    for ax in axes[:, 0]:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc='upper right')
    fig.suptitle(title)
    return save(fig, path)


@dataclass(frozen=True)
class CasesResult:
    """HIL time runs of a few cases, the first the reference: ``names``; ``runs``: what
    :func:`rrsa_hil.studies.common.run_task` returned for each (metrics, trip, divergence and the
    :data:`TRACE_SIGNALS` in ``window`` (t0, t1), s); ``current_limit``: the Kollmorgen limit, A."""

    duration: float
    window: tuple[float, float]
    names: tuple[str, ...]
    runs: Sequence[Mapping[str, Any]]
    current_limit: float

    @property
    def metrics(self) -> dict[str, Mapping[str, Any]]:
        """The metrics JSON of each case, by name."""
        return {n: r['metrics'] for n, r in zip(self.names, self.runs)}
