"""The studies compute apart from drawing: their compute functions return result objects whose
numbers the tests read with matplotlib unimportable; ``render_NAME`` alone draws and writes."""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

import pytest

#: Run in a child process where ``import matplotlib`` fails: the compute functions must not need it.
COMPUTE = """
import io, json, sys
sys.modules['matplotlib'] = None
from rrsa_hil.studies import bode, calibration, vehicle
from rrsa_hil.studies.common import Log

b = bode.bode(duration=0.25, jobs=2, log=Log('bode', io.StringIO()))
c = vehicle.comparison(duration=0.25, jobs=2, log=Log('comparison', io.StringIO()))
loaded = sorted(m for m in sys.modules if m.startswith('matplotlib.') or (m == 'matplotlib' and sys.modules[m] is not None))
print(json.dumps({
    'matplotlib': loaded,
    'stability': [
        {k: r[k] for k in ('compensator.kind', 'compensator.f_cut', 'bench_plant.damping', 'quarter_car.unsprung_mass',
                           'stable', 'dominant_frequency_hz', 'max_real_part')}
        for r in b.stability
    ],
    'deviation': {n: list(d.values()) for n, d in b.deviation.items()},
    'bench_bandwidth_hz': [bode.response_figures(b.f, h).bandwidth_hz for h in b.bench.values()],
    'fcut_current': list(b.fcut_current.values()),
    'fcut_predicted': list(b.fcut_predicted.values()),
    'bode_summary': b.summary,
    'bump': {n: m['comfort_rms'] for n, m in c.table['3 x 30 mm bumps 50 km/h'].items()},
    'comparison_rows': len(c.rows),
    'comparison_summary': c.summary,
}))
"""


pytestmark = pytest.mark.slow  # the bode and comparison studies, short (outside scripts/test.sh --quick)


@pytest.fixture(scope='module')
def computed() -> dict[str, Any]:
    proc = subprocess.run([sys.executable, '-c', COMPUTE], capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    return out


def test_the_compute_functions_run_with_matplotlib_unimportable(computed: dict[str, Any]) -> None:
    assert computed['matplotlib'] == []


def test_bode_result_holds_the_hil_stability_verdicts(computed: dict[str, Any]) -> None:
    rows = computed['stability']
    assert len(rows) == 4 * 7 * 2

    def verdict(kind: str, d: float, mu: float) -> list[bool]:
        return [
            r['stable']
            for r in rows
            if r['compensator.kind'] == kind and r['bench_plant.damping'] == d and r['quarter_car.unsprung_mass'] == mu
        ]

    # The same verdicts the study's stability.csv carries (test_studies).
    assert verdict('none', 1000.0, 40.0) == [False] and verdict('none', 2000.0, 40.0) == [False]
    assert verdict('none', 1000.0, 320.0) == [True] and verdict('none', 2000.0, 320.0) == [True]
    assert verdict('inverse', 1000.0, 40.0) == [True, True]  # f_cut 250 and 500
    assert all(r['stable'] for r in rows if r['compensator.kind'] == 'model_following')
    unstable = [r for r in rows if not r['stable']]
    assert all(12.0 < r['dominant_frequency_hz'] < 15.0 and r['max_real_part'] > 0.0 for r in unstable)


def test_bode_result_holds_the_responses_and_the_f_cut_current(computed: dict[str, Any]) -> None:
    # Every compensated bench stays within 0.1 of its desired response up to 50 Hz (measured 0.040-0.092).
    assert all(0.0 < v < 0.1 for dev in computed['deviation'].values() for v in dev)
    # docs/modelling.md: bench bandwidth about 7 Hz (at 0, 500, 1000 Ns/m).
    assert all(5.0 < bw < 10.0 for bw in computed['bench_bandwidth_hz'])
    i250, i500 = computed['fcut_current']
    p250, p500 = computed['fcut_predicted']
    assert 0.0 < i250 < i500 and 0.0 < p250 < p500  # a lower f_cut draws less current
    assert computed['bode_summary'][0].startswith('bode: 56 HIL configurations, 5 unstable: none@1000Ns/m,mu40')


def test_comparison_result_holds_the_bump_metrics(computed: dict[str, Any]) -> None:
    bump = computed['bump']
    assert computed['comparison_rows'] == 6
    # The bump sequence runs its scenario's own 6 s whatever --duration says: the figures of the study.
    assert bump['passive c=2500'] > bump['sky-hook c=1200, c_s=10000'] > bump['spring negation c=1000']
    assert any('3 x 30 mm bumps 50 km/h: passive c=2500: comfort 0.632' in line for line in computed['comparison_summary'])
