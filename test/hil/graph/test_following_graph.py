"""The damping staircase in the node graph (changed mid-run through
the parameter service): ``python -m rrsa_hil.tools.following_graph``, run short (2 variants, 3 levels)."""

from __future__ import annotations

import io
import math
from pathlib import Path

import pytest

from rrsa_hil.studies import following as fol
from rrsa_hil.studies.common import Log, read_csv
from rrsa_hil.tools import following_graph as fg

pytestmark = [pytest.mark.ros, pytest.mark.slow]

LEVELS = (0.0, 2500.0, 5000.0)
SEGMENT = 1.0


def test_the_staircase_through_the_parameter_service_equals_the_engine(ros_env: dict[str, str], tmp_path: Path) -> None:
    variants = [fol.variant('scheduled(inverse)'), fol.variant('adaptive(inverse)')]
    res = fg.graph_sweep(tmp_path, variants, LEVELS, SEGMENT, env=ros_env, log=Log('following_graph', io.StringIO()))
    files = fg.render(res, tmp_path)
    assert len(res.runs) == 2
    for run in res.runs:
        assert run.code == 0, run.message
        assert all(s.returncode == 0 for s in run.sets), [s.output for s in run.sets]
        # The initial value at step 0, then each level at the step bench_plant applied it.
        assert run.values == list(LEVELS), run.events
        steps = [k for k, _, _ in run.events]
        assert steps[0] == 0 and all(0 < a < b < run.n_steps for a, b in zip(steps[1:], steps[2:])), steps
        assert 0 < steps[1] < run.n_steps - 1
        assert [p for _, _, p in run.events[1:]] == list(LEVELS[:-1])
        assert run.max_rel_diff <= 1e-9, run.max_rel_diff
        assert run.trip is None
        assert len(run.rows) == len(LEVELS)
        for r in run.rows:
            assert r['tracking_error_nrms'] is not None and math.isfinite(r['tracking_error_nrms']), r
    assert res.ok
    assert [p.name for p in files] == ['following_graph.csv', 'following_graph.png', 'following_graph.md']
    header, rows = read_csv(tmp_path / 'following_graph.csv')
    assert header == [*fol.PARAMS, *fg.KEYS]
    assert len(rows) == 2 * len(LEVELS)
    assert (tmp_path / 'following_graph.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert '|---|' in (tmp_path / 'following_graph.md').read_text()
