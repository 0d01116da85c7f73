"""``rrsa compare``: two runs' metrics side by side, from metrics JSON files and from bags."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from rrsa_hil.bag.io import BagWriter
from rrsa_hil.bag.layout import FIELDS
from rrsa_hil.cli.main import main as rrsa_main
from rrsa_hil.config.scenario import load
from rrsa_hil.sim.engine import run as engine_run
from rrsa_msgs_py import contract as C

DURATION = 1.0


def _engine_json(tmp_path: Path, name: str, *sets: str) -> Path:
    out = tmp_path / f'{name}.json'
    assert (
        rrsa_main(
            [
                'simulate',
                '--scenario',
                'iso_b_70',
                '--duration',
                str(DURATION),
                *[x for s in sets for x in ('--set', s)],
                '--json',
                str(out),
            ]
        )
        == 0
    )
    return out


def test_two_engine_runs_compare_metric_by_metric_with_the_change_from_a_to_b(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a = _engine_json(tmp_path, 'a')
    b = _engine_json(tmp_path, 'b', 'bench_plant.damping=2000')
    capsys.readouterr()
    out = tmp_path / 'cmp.json'
    assert rrsa_main(['compare', str(a), str(b), '--json', str(out)]) == 0
    table = capsys.readouterr().out
    ma, mb = json.loads(a.read_text()), json.loads(b.read_text())
    rows = {r['metric']: r for r in json.loads(out.read_text())['metrics']}
    assert set(rows) == set(ma)
    for key in ('comfort_rms', 'kollmorgen_current_rms', 'load_cell_peak'):
        assert rows[key]['change'] == pytest.approx(mb[key] - ma[key], rel=1e-12)
        assert rows[key]['percent'] == pytest.approx(100 * (mb[key] - ma[key]) / abs(ma[key]), rel=1e-12)
        assert key in table
    # more damping: more load-cell force, as the damping law says (F_rrsa grows with c)
    assert rows['load_cell_peak']['change'] > 0
    assert rows['complete']['change'] is None and rows['steps']['change'] is None


def _bag(path: Path) -> Path:
    """The engine's 1 s HIL run written as the recorder writes it."""
    res = engine_run(load('iso_b_70', {'duration': DURATION}))
    sig = res.signals
    per_step = [t.name for t in C.topics_for_mode('hil', per_step=True) if t.name in FIELDS]
    with BagWriter(path, 'mcap', compression='zstd') as w:
        for spec in C.topics_for_mode('hil'):
            w.add_topic(spec.name, spec.type_name)
        cols = {t: [sig[s] if s is not None and s in sig else None for s in FIELDS[t]] for t in per_step}
        for k in range(len(sig['acc_s'])):
            for t in per_step:
                values = (0.0 if c is None else float(c[k]) for c in cols[t])
                w.write_raw(t, k * C.STEP_NS, C.CODECS[t].encode_values(k, *values))
    (path / 'rrsa_params.yaml').write_text(
        yaml.safe_dump({'recorder': {'ros__parameters': {'duration': DURATION, 'mode': 'hil'}}})
    )
    return path


def test_a_bag_compares_equal_to_the_engine_run_it_holds(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / 'run'
    _bag(run / 'bag')
    a = _engine_json(tmp_path, 'engine')
    capsys.readouterr()
    out = tmp_path / 'cmp.json'
    # a run folder (its bag/ is read) against the engine's JSON
    assert rrsa_main(['compare', str(run), str(a), '--json', str(out)]) == 0
    rows = {r['metric']: r for r in json.loads(out.read_text())['metrics']}
    for key in ('comfort_rms', 'road_holding', 'kollmorgen_current_rms', 'mean_power_mech'):
        assert rows[key]['a'] == pytest.approx(rows[key]['b'], rel=1e-9), key
        assert rows[key]['change'] == pytest.approx(0.0, abs=1e-9 * abs(rows[key]['b']))


@pytest.mark.parametrize('bad', ['no/such/run', 'empty.json'])
def test_a_run_that_is_not_there_or_holds_no_metrics_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], bad: str
) -> None:
    (tmp_path / 'empty.json').write_text('not json\n')
    a = _engine_json(tmp_path, 'a')
    capsys.readouterr()
    assert rrsa_main(['compare', str(a), str(tmp_path / bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and bad.split('/')[0] in err[0] and 'Traceback' not in err[0]
