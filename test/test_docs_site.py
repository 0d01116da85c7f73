"""The manual builds as a site: warnings are errors, the API reference lists the cores with their
parameters, and the pages render in a headless browser."""

from __future__ import annotations

import html
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from rrsa_bench_sim.bench import BenchParams
from rrsa_compensator.controller import ControllerParams
from rrsa_qcm.quarter_car import QuarterCarParams
from rrsa_qcm.road import RoadParams

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow

#: API page -> objects whose entry it must hold (the cores the engine and the nodes share).
CORES = {
    'road-and-quarter-car': [
        'rrsa_qcm.road.RoadProfile',
        'rrsa_qcm.road.RoadParams',
        'rrsa_qcm.quarter_car.QuarterCar',
        'rrsa_qcm.quarter_car.QuarterCarParams',
        'rrsa_qcm.quarter_car.natural_frequencies',
    ],
    'bench': [
        'rrsa_bench_sim.bench.BenchPlant',
        'rrsa_bench_sim.bench.BenchParams',
        'rrsa_bench_sim.interlock.Interlock',
        'rrsa_bench_sim.rrsa_electric.RrsaMachine',
        'rrsa_bench_sim.rrsa_electric.RrsaParams',
    ],
    'controllers': [
        'rrsa_compensator.controller.KollmorgenController',
        'rrsa_compensator.controller.ControllerParams',
        'rrsa_compensator.ats.AtsCompensator',
        'rrsa_compensator.strategies.StrategyParams',
    ],
    'engine-and-metrics': [
        'rrsa_hil.sim.engine.run_hil',
        'rrsa_hil.sim.engine.run_vehicle',
        'rrsa_hil.sim.engine.RunResult',
        'rrsa_hil.sim.metrics.compute_metrics',
    ],
}


@pytest.fixture(scope='module')
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp('site')
    run = subprocess.run(['bash', 'scripts/build_docs.sh', str(out)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, f'the manual did not build with warnings as errors:\n{run.stderr[-3000:]}'
    return out


def _text(page: Path) -> str:
    return html.unescape(re.sub(r'<[^>]+>', ' ', page.read_text()))


def test_the_site_has_a_page_for_the_readme_and_every_docs_page(site: Path) -> None:
    assert (site / 'README.html').is_file()
    missing = [p.name for p in (ROOT / 'docs').glob('*.md') if not (site / 'docs' / f'{p.stem}.html').is_file()]
    assert not missing


@pytest.mark.parametrize('page', sorted(CORES))
def test_the_api_reference_lists_the_cores_classes_and_functions(site: Path, page: str) -> None:
    text = (site / 'docs' / 'api' / f'{page}.html').read_text()
    ids = set(re.findall(r'<dt class="sig sig-object py" id="([^"]+)"', text))
    assert set(CORES[page]) <= ids, set(CORES[page]) - ids


@pytest.mark.parametrize(
    ('page', 'cls'),
    [
        ('road-and-quarter-car', RoadParams),
        ('road-and-quarter-car', QuarterCarParams),
        ('bench', BenchParams),
        ('controllers', ControllerParams),
    ],
)
def test_every_parameter_of_a_core_is_in_its_table_with_its_default_and_unit(site: Path, page: str, cls: type) -> None:
    text = _text(site / 'docs' / 'api' / f'{page}.html')
    squeezed = re.sub(r'\s+', ' ', text)
    for name, (default, spec) in cls.specs().items():  # type: ignore[attr-defined]
        row = f'{name} {default!r} {spec.units}'.strip()
        assert re.sub(r'\s+', ' ', row) in squeezed, f'{cls.__name__}.{name}: no row "{row}"'


def _chromium() -> str | None:
    return shutil.which('chromium') or shutil.which('chromium-browser')


@pytest.mark.parametrize('page', ['docs/index.html', 'docs/api/bench.html', 'README.html'])
def test_the_pages_render_in_a_headless_browser(site: Path, page: str, tmp_path: Path) -> None:
    browser = _chromium()
    if browser is None:
        if os.environ.get('CI'):
            pytest.fail('chromium is not installed (scripts/test.sh installs it)')
        pytest.skip('chromium is not installed (scripts/test.sh installs it as root)')
    flags = [
        '--headless',
        '--no-sandbox',
        '--disable-gpu',
        '--disable-quic',
        '--no-first-run',
        '--disable-background-networking',
        '--disable-component-update',
        '--disable-sync',
        f'--user-data-dir={tmp_path / "profile"}',
    ]
    url = (site / page).as_uri()
    dom = subprocess.run([browser, *flags, '--dump-dom', url], capture_output=True, text=True, timeout=120)
    assert dom.returncode == 0, dom.stderr[-2000:]
    title = re.search(r'<title>([^<]*)</title>', dom.stdout)
    assert title is not None and 'RRSA HIL bench' in html.unescape(title.group(1))
    if page.endswith('bench.html'):
        shown = re.sub(r'\s+', ' ', html.unescape(re.sub(r'<[^>]+>', '', dom.stdout)))
        assert 'class rrsa_bench_sim.bench.BenchPlant(' in shown
        assert 'Parameters (ROS parameters of bench_plant)' in shown
    shot = tmp_path / 'page.png'
    subprocess.run(
        [browser, *flags, f'--screenshot={shot}', '--window-size=1200,900', url], capture_output=True, timeout=120, check=True
    )
    assert shot.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert shot.stat().st_size > 20_000  # a blank page is a few kB
