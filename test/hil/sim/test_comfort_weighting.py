"""The comfort weighting parameter (thesis | iso2631) and the ISO 2631-1 measures in the metrics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rrsa_bench_sim import indicators as ind
from rrsa_bench_sim import iso2631
from rrsa_hil.analysis.report import comfort_lines
from rrsa_hil.config import scenario
from rrsa_hil.config.run import build_config
from rrsa_hil.errors import HilParameterError
from rrsa_hil.graph.plan import node_parameters
from rrsa_hil.sim import spectral
from rrsa_hil.sim.engine import RunResult, run
from rrsa_hil.sim.metrics import METRIC_KEYS, METRIC_UNITS

NEW_KEYS = (
    'comfort_weighting',
    'comfort_crest_factor',
    'comfort_mtvv',
    'comfort_vdv',
    'comfort_mtvv_ratio',
    'comfort_vdv_ratio',
    'comfort_rms_sufficient',
)


@pytest.fixture(scope='module')
def bump() -> dict[str, RunResult]:
    return {w: run(scenario.load('bump_30mm_50', {'comfort_weighting': w})) for w in ind.WEIGHTINGS}


@pytest.fixture(scope='module')
def iso_b() -> dict[str, RunResult]:
    return {w: run(scenario.load('iso_b_70', {'comfort_weighting': w, 'duration': 30.0})) for w in ind.WEIGHTINGS}


def test_the_default_weighting_is_the_thesis_filter_with_the_comfort_rms_of_before(iso_b: dict[str, RunResult]) -> None:
    r = iso_b['thesis']
    assert build_config({}).comfort_weighting == 'thesis'
    assert r.metrics['comfort_weighting'] == 'thesis'
    # Bit for bit the study's filter over the whole record, as before the weighting existed.
    weighted = ind.iso2631_filter(r.signals['acc_s'], r.config.fs)
    assert r.metrics['comfort_rms'] == float(np.sqrt(np.mean(np.square(weighted))))


def test_every_new_metric_has_a_unit_and_a_place_in_the_json(iso_b: dict[str, RunResult]) -> None:
    for key in NEW_KEYS:
        assert key in METRIC_KEYS and key in METRIC_UNITS
        assert key in iso_b['iso2631'].metrics
    assert METRIC_UNITS['comfort_vdv'] == 'm/s^1.75'


def test_the_standards_wk_and_the_thesis_filter_give_close_comfort_on_iso_b(iso_b: dict[str, RunResult]) -> None:
    thesis, wk = (iso_b[w].metrics['comfort_rms'] for w in ('thesis', 'iso2631'))
    # The sprung acceleration sits mostly near the 1.1 Hz body mode and 4-8 Hz, where the two
    # weightings are within 5 % of each other (they differ most at 0.5, 2 and 80 Hz).
    assert wk == pytest.approx(thesis, rel=0.05)
    assert wk != thesis


def test_on_iso_b_the_rms_alone_is_enough_by_the_standards_rule(iso_b: dict[str, RunResult]) -> None:
    for w in ind.WEIGHTINGS:
        m = iso_b[w].metrics
        assert m['comfort_rms_sufficient'] is True
        assert m['comfort_crest_factor'] < iso2631.CREST_FACTOR_LIMIT
        assert m['comfort_mtvv_ratio'] < iso2631.MTVV_RATIO_LIMIT
        assert m['comfort_vdv_ratio'] < iso2631.VDV_RATIO_LIMIT
    text = '\n'.join(comfort_lines(iso_b['iso2631'].metrics))
    assert 'The RMS alone is enough by ISO 2631-1' in text


def test_on_the_bump_scenario_the_vdv_rule_asks_for_mtvv_and_vdv(bump: dict[str, RunResult]) -> None:
    m = bump['iso2631'].metrics
    assert m['comfort_rms_sufficient'] is False
    assert m['comfort_vdv_ratio'] > iso2631.VDV_RATIO_LIMIT
    # Measured, not wished for: three bumps in 6 s keep the body ringing, so the crest factor
    # stays below the standard's 9 (about 6.5); the dose rule is the one that trips.
    assert 5.0 < m['comfort_crest_factor'] < iso2631.CREST_FACTOR_LIMIT
    assert m['comfort_mtvv'] > m['comfort_rms']
    text = '\n'.join(comfort_lines(m))
    assert '**The RMS alone is not enough by ISO 2631-1**' in text
    assert 'VDV/(a_w T^1/4)' in text and 'MTVV' in text and "ISO 2631-1's Wk" in text


def test_a_crest_factor_above_9_is_named_in_the_report() -> None:
    m = {
        'comfort_weighting': 'iso2631',
        'comfort_rms': 0.1,
        'comfort_class': 'not uncomfortable',
        'comfort_crest_factor': 12.0,
        'comfort_mtvv': 0.5,
        'comfort_vdv': 1.0,
        'comfort_mtvv_ratio': 5.0,
        'comfort_vdv_ratio': 3.0,
        'comfort_rms_sufficient': False,
    }
    text = '\n'.join(comfort_lines(m))
    assert 'the crest factor 12 is above 9' in text
    assert 'MTVV/a_w = 5 is above 1.5' in text


def test_spectral_comfort_follows_the_weighting_and_agrees_with_30_s_of_time_simulation(
    iso_b: dict[str, RunResult],
) -> None:
    for w in ind.WEIGHTINGS:
        p = spectral.predict(scenario.load('iso_b_70', {'comfort_weighting': w}))
        assert p['comfort_weighting'] == w
        assert p['comfort_crest_factor'] is None  # a property of a record, not of a PSD
        assert p['comfort_rms'] == pytest.approx(iso_b[w].metrics['comfort_rms'], rel=0.10)


def test_a_bad_weighting_is_refused_naming_the_parameter() -> None:
    with pytest.raises(HilParameterError, match='invalid parameter comfort_weighting: must be one of thesis, iso2631'):
        build_config({'comfort_weighting': 'wk'})


def test_the_run_script_hands_the_weighting_to_the_recorder_so_the_bag_carries_it(tmp_path: Path) -> None:
    cfg = build_config({'comfort_weighting': 'iso2631'})
    params = node_parameters(cfg, tmp_path / 'bag', 'mcap', 10.0)
    assert params['recorder']['ros__parameters']['comfort_weighting'] == 'iso2631'
