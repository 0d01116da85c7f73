"""``rrsa study following``: fixed, scheduled and adaptive compensation
over the bench's damping, set at the start and changed mid-run (engine).

A reduced sweep (3 dampings, 2 s runs, a 3-level staircase of 1 s); the full sweep is the study's own
(``rrsa study following``).
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import pytest

from rrsa_hil.studies import following as fol
from rrsa_hil.studies.common import Log, read_csv
from rrsa_hil.studies.registry import STUDIES, study

pytestmark = pytest.mark.slow  # a staircase study (outside scripts/test.sh --quick)

LEVELS = (0.0, 2500.0, 5000.0)
DURATION = 2.0
SEGMENT = 1.0


@pytest.fixture(scope='module')
def result(tmp_path_factory: pytest.TempPathFactory) -> tuple[fol.FollowingResult, Path, list[Path]]:
    log = Log('following', io.StringIO())
    res = fol.following(duration=DURATION, jobs=2, log=log, levels=LEVELS, segment=SEGMENT)
    out = tmp_path_factory.mktemp('following')
    return res, out, fol.render_following(res, out)


def test_following_is_a_registered_study() -> None:
    assert STUDIES['following'] == 'following'
    s = study('following')
    assert s.compute is fol.following and s.render is fol.render_following


def test_scheduled_set_at_the_start_is_the_fixed_design_matched_to_the_bench(
    result: tuple[fol.FollowingResult, Path, list[Path]],
) -> None:
    res, _, _ = result
    for base in fol.FIXED:
        for c in LEVELS:
            got = res.point(f'scheduled({base})', c)['tracking_error_nrms']
            matched = res.point(f'{base} matched', c)
            assert matched['compensator.design_damping'] == c
            assert math.isclose(got, matched['tracking_error_nrms'], rel_tol=1e-9, abs_tol=1e-9), (base, c)
            assert res.point(f'scheduled({base})', c)['delay_margin_ms'] is not None


def test_adaptive_inverse_beats_the_fixed_inverse_at_its_design_point(
    result: tuple[fol.FollowingResult, Path, list[Path]],
) -> None:
    res, _, _ = result
    ref = res.design_point('inverse')
    assert 4.0 < ref < 5.5  # the fixed inverse's J2 at 0 Ns/m on this road (4.76 %)
    for c in LEVELS:
        p = res.point('adaptive(inverse)', c)
        assert p['tracking_error_nrms'] < 0.5 * ref, c
        assert not p['tripped'], c


def test_fixed_inverse_degrades_with_the_bench_damping(result: tuple[fol.FollowingResult, Path, list[Path]]) -> None:
    res, _, _ = result
    j2 = res.curve('inverse')
    assert j2[0] < j2[1] < j2[2]
    assert j2[2] > 1.15 * j2[0]
    dm = res.curve('inverse', 'delay_margin_ms')
    assert dm[0] > dm[1] > dm[2] > 0.0  # the margin shrinks


def test_mid_run_staircase_has_a_segment_per_level_and_following_kinds_never_trip(
    result: tuple[fol.FollowingResult, Path, list[Path]],
) -> None:
    res, _, _ = result
    for v in fol.VARIANTS:
        segs = res.segments(v.name)
        assert [s[fol.DAMPING] for s in segs] == list(LEVELS), v.name
        assert [round(s['segment_start_s'], 9) for s in segs] == [0.0, 1.0, 2.0], v.name
        for s in segs:
            assert s['tracking_error_nrms'] is not None and math.isfinite(s['tracking_error_nrms']), (v.name, s)
            assert s['reference_j2'] is not None and math.isfinite(s['reference_j2']), (v.name, s)
        if v.kind in fol.FOLLOWING:
            assert res.midrun_trips[v.name] is None, v.name
    # Before the first change the scheduled design is its base at 0 Ns/m: the yardstick itself.
    for base in fol.FIXED:
        first = res.segments(f'scheduled({base})')[0]
        assert math.isclose(first['tracking_error_nrms'], first['reference_j2'], rel_tol=1e-9)
    for s in res.segments('adaptive(inverse)'):
        assert s['tracking_error_nrms'] < s['reference_j2'], s


def test_files_are_written_with_the_swept_parameters_then_the_keys(result: tuple[fol.FollowingResult, Path, list[Path]]) -> None:
    res, out, files = result
    assert [p.name for p in files] == ['following.csv', 'following.png', 'following.md']
    for p in files:
        assert p.is_file() and p.stat().st_size > 0, p
    assert (out / 'following.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    header, rows = read_csv(out / 'following.csv')
    assert header == [*fol.PARAMS, *fol.KEYS]
    n_start = (len(fol.VARIANTS) + len(fol.MATCHED)) * len(LEVELS)
    assert sum(1 for r in rows if r['sweep'] == 'start') == n_start
    assert sum(1 for r in rows if r['sweep'] == 'midrun') == len(fol.VARIANTS) * len(LEVELS)
    md = (out / 'following.md').read_text()
    assert '|---|' in md and '## Findings' in md
    assert any(line.startswith('following: adaptive(inverse): J2') for line in res.summary)
