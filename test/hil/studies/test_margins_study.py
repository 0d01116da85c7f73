"""``rrsa study margins``: stable region, delay and sensor margins per compensator kind.

The compute function runs on a reduced grid (module constants patched); the full grid is the
study's own (``rrsa study margins``, about a minute and a half on two cores).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

from rrsa_hil.config import scenario
from rrsa_hil.sim.linear import build_loop
from rrsa_hil.studies import margins as mg
from rrsa_hil.studies.common import Log, read_csv
from rrsa_hil.studies.registry import STUDIES, study

#: The reduced grid still takes the longest of the non-ROS tests (outside scripts/test.sh --quick).
pytestmark = pytest.mark.slow


@pytest.fixture(scope='module')
def result(tmp_path_factory: pytest.TempPathFactory) -> tuple[mg.MarginsResult, Path]:
    patch = pytest.MonkeyPatch()
    patch.setattr(mg, 'DESIGN_DAMPINGS', (0.0, 3000.0))
    patch.setattr(mg, 'BENCH_DAMPINGS', (0.0, 1000.0, 2000.0))
    patch.setattr(mg, 'DELAYS', (0, 30, 90))
    patch.setattr(mg, 'CUTOFFS', (60.0, 1500.0))
    try:
        # Two workers on two cores (the points are independent; forked workers see the patched grid).
        res = mg.margins(jobs=2, log=Log('margins', io.StringIO()))
        out = tmp_path_factory.mktemp('margins')
        files = mg.render_margins(res, out)
    finally:
        patch.undo()
    assert [p.name for p in files] == ['margins.csv', 'margins.png', 'margins.md']
    return res, out


def test_margins_is_a_registered_study() -> None:
    assert STUDIES['margins'] == 'margins'
    s = study('margins')
    assert s.compute is mg.margins and s.render is mg.render_margins


def test_every_kind_has_its_grid_and_none_and_scheduled_ignore_the_design_damping(result: tuple[mg.MarginsResult, Path]) -> None:
    res, _ = result
    assert mg.KINDS == ('none', 'inverse', 'model_following', 'scheduled', 'adaptive')
    for kind in mg.KINDS:
        pts = [r for r in res.damping if r['compensator.kind'] == kind]
        assert len(pts) == 2 * 3, kind
    for kind in mg.DESIGN_FREE:
        grid = {
            (r['compensator.design_damping'], r['bench_plant.damping']): r for r in res.damping if r['compensator.kind'] == kind
        }
        for c in (0.0, 1000.0, 2000.0):
            assert grid[(0.0, c)]['delay_margin_ms'] == grid[(3000.0, c)]['delay_margin_ms']


def test_the_scheduled_loop_is_the_inverse_designed_for_the_bench_damping(result: tuple[mg.MarginsResult, Path]) -> None:
    res, _ = result
    for c in (1000.0, 2000.0):
        sched = res.limit('scheduled', c)
        matched = mg.margin_point(mg._task('check', 'inverse', c, c))
        assert sched['delay_margin_ms'] == pytest.approx(matched['delay_margin_ms'], rel=1e-12)
    # Redesigned for 2000 Ns/m it keeps more delay margin than the design made at 0 (11.41 ms).
    assert res.limit('scheduled', 2000.0)['delay_margin_ms'] > res.limit('inverse', 2000.0)['delay_margin_ms']


def test_time_runs_are_stable_at_the_delay_limit_and_grow_beyond_it(result: tuple[mg.MarginsResult, Path]) -> None:
    res, _ = result
    for c in mg.TABLE_DAMPINGS:
        k = res.limit('inverse', c)['delay_limit_steps']
        inside, out = res.time_run('inverse', c, k), res.time_run('inverse', c, mg.beyond(k))
        assert inside is not None and out is not None
        # Measured: x0.96-0.98 inside; beyond (k + 3) the error grows into a limit cycle at the current limit.
        assert inside['stable'] and inside['growth'] < 1.2, inside
        assert not out['stable'] and out['saturated'], out
    # The adaptive limit comes from time runs (it adapts away from the poles' coefficients; measured: 65 and
    # 56 against the poles' 68 and 53): stable at it, not 5 % beyond.
    for c in mg.TABLE_DAMPINGS:
        lim = res.limit('adaptive', c)
        assert lim['delay_limit_source'] == 'time runs'
        k = lim['delay_limit_steps']
        assert abs(k - mg.delay_limit(mg._task('check', 'adaptive', 0.0, c))['delay_limit_steps']) <= mg.SEARCH_UP
        inside, out = res.time_run('adaptive', c, k), res.time_run('adaptive', c, mg.beyond(k))
        assert inside is not None and inside['stable'] and out is not None and not out['stable'], (inside, out)


def test_compensated_loops_are_stable_with_margins_that_shrink_with_the_bench_damping(
    result: tuple[mg.MarginsResult, Path],
) -> None:
    res, _ = result
    for kind in ('inverse', 'model_following'):
        dm = {
            r['bench_plant.damping']: r['delay_margin_ms']
            for r in res.damping
            if r['compensator.kind'] == kind and r['compensator.design_damping'] == 0.0
        }
        assert all(v is not None and v > 0.0 for v in dm.values()), kind
        assert dm[0.0] > dm[1000.0] > dm[2000.0], kind
    # The jeep's 40 kg wheel: without compensation the loop is unstable at 1000 and 2000 Ns/m (docs/modelling.md).
    assert not res.limit('none', 1000.0)['stable'] and res.limit('none', 1000.0)['delay_limit_steps'] is None


def test_delay_limit_is_the_last_stable_delay_steps(result: tuple[mg.MarginsResult, Path]) -> None:
    res, _ = result
    r = res.limit('model_following', 2000.0)
    k = r['delay_limit_steps']
    assert 20 < k < 200

    def rho(steps: int) -> float:
        cfg = scenario.load(
            mg.HIL_SCENARIO,
            {
                'compensator.kind': 'model_following',
                'compensator.design_damping': 0.0,
                'bench_plant.damping': 2000.0,
                'compensator.delay_steps': steps,
            },
        )
        return float(np.max(np.abs(build_loop(cfg, 'hil').poles())))

    assert rho(k) < 1.0 < rho(k + 1)
    # The delay sweep agrees: stable at 0 and 30 steps, unstable at 90.
    sweep = {
        p['compensator.delay_steps']: p['stable']
        for p in res.delay
        if p['compensator.kind'] == 'model_following' and p['bench_plant.damping'] == 2000.0
    }
    assert sweep == {0: True, 30: True, 90: False}


def test_a_slow_load_cell_costs_delay_margin(result: tuple[mg.MarginsResult, Path]) -> None:
    res, _ = result
    for kind in ('inverse', 'model_following'):
        lc = {
            r['bench_plant.load_cell_cutoff']: r['delay_margin_ms']
            for r in res.sensor
            if r['compensator.kind'] == kind and r.get('bench_plant.load_cell_cutoff')
        }
        base = res.limit(kind, 1000.0)['delay_margin_ms']
        assert lc[60.0] < lc[1500.0] <= base + 1e-9, kind


def test_files_csv_markdown_and_png(result: tuple[mg.MarginsResult, Path]) -> None:
    res, out = result
    header, rows = read_csv(out / 'margins.csv')
    assert header == [*mg.PARAMS, *mg.KEYS]
    assert len(rows) == len(res.damping) + len(res.delay) + len(res.limits) + len(res.sensor) + len(res.times)
    assert {r['sweep'] for r in rows} == {'damping', 'delay', 'delay_limit', 'sensor', 'delay_time'}
    md = (out / 'margins.md').read_text()
    assert '|---|' in md and '## Delay margins, design damping 0' in md
    for kind in mg.KINDS:
        assert f'| {kind} |' in md
    assert (out / 'margins.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert len(res.summary) == len(mg.KINDS)
