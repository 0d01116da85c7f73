"""Start-up: the ``rrsa`` command and every node executable import nothing heavy that they do not need yet.

Each entry point's module is imported in a fresh interpreter under ``python -X importtime`` and the
list of modules it loaded is checked (import lists only, no timing: timings belong to
scripts/bench.sh). scipy and matplotlib take seconds to import on the lab's machine; a node needs
scipy only once it builds its model (a lazy import in the function that needs it), and the CLI's
registry must not pull rclpy either. The entry points are read from the packages' setup.py, so a
new node executable is checked without editing this file.
"""

from __future__ import annotations

import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: ``name = package.module:main`` lines of the console_scripts in every package's setup.py.
_ENTRY = re.compile(r"""['"]\s*([\w-]+)\s*=\s*([\w.]+):\w+\s*['"]""")
_IMPORT_LINE = re.compile(r'^import time:\s+\d+ \|\s+\d+ \| +(\S+)$')


def entry_points() -> dict[str, str]:
    """Console script name -> module, of every package under src/."""
    found: dict[str, str] = {}
    for setup in sorted(ROOT.glob('src/*/setup.py')):
        for name, module in _ENTRY.findall(setup.read_text()):
            found[name] = module
    return found


ENTRIES = entry_points()
#: The CLI's modules: the registry, and the listing command (the one that imports no numerics).
CLI = {'rrsa': 'rrsa_hil.cli.main', 'rrsa scenarios': 'rrsa_hil.cli.scenarios'}
NODES = {name: module for name, module in ENTRIES.items() if not module.startswith('rrsa_hil.cli.')}


def imported(module: str) -> set[str]:
    """Top-level packages (and dotted modules) that ``import module`` loads in a fresh interpreter."""
    proc = subprocess.run(
        [sys.executable, '-X', 'importtime', '-c', f'import {module}'],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    names = {m.group(1) for line in proc.stderr.splitlines() if (m := _IMPORT_LINE.match(line))}
    assert module in names, f'no import time line for {module}: {proc.stderr[-500:]}'
    return names


#: scipy's own package start-up, which numba's import runs to check scipy's version (``import scipy``,
#: tens of ms): none of scipy's numerics (signal, linalg, sparse, ...) is loaded by it.
_SCIPY_INIT = {'__config__', '_cyutility', '_distributor_init', '_distributor_init_local', '_lib', 'version'}


def heavy(names: set[str], packages: tuple[str, ...]) -> list[str]:
    return sorted(n for n in names if n.split('.')[0] in packages)


def scipy_numerics(names: set[str]) -> list[str]:
    """The scipy modules loaded beyond scipy's package start-up."""
    return sorted(n for n in heavy(names, ('scipy',)) if n != 'scipy' and n.split('.')[1] not in _SCIPY_INIT)


@pytest.fixture(scope='module')
def import_lists() -> dict[str, set[str]]:
    """Every checked module's import list (the interpreters wait on disk and imports: a few at once)."""
    modules = sorted({*CLI.values(), *NODES.values()})
    with ThreadPoolExecutor(max_workers=4) as pool:
        return dict(zip(modules, pool.map(imported, modules), strict=True))


def test_the_entry_points_are_found_in_the_packages_setup_files() -> None:
    assert ENTRIES['rrsa'] == 'rrsa_hil.cli.main'
    for node in ('road_profile', 'quarter_car', 'bench_plant', 'compensator', 'power_monitor', 'recorder', 'bag_player'):
        assert node in NODES, node


@pytest.mark.parametrize('command', sorted(CLI))
def test_the_cli_imports_neither_scipy_matplotlib_nor_rclpy(import_lists: dict[str, set[str]], command: str) -> None:
    assert heavy(import_lists[CLI[command]], ('scipy', 'matplotlib', 'rclpy')) == []


@pytest.mark.parametrize('command', sorted(CLI))
def test_the_cli_listing_and_help_import_no_numerics(import_lists: dict[str, set[str]], command: str) -> None:
    assert heavy(import_lists[CLI[command]], ('numpy', 'scipy', 'matplotlib', 'rclpy', 'rosbags', 'numba')) == []


@pytest.mark.parametrize('node', sorted(NODES))
def test_a_node_executable_imports_neither_scipys_numerics_nor_matplotlib(import_lists: dict[str, set[str]], node: str) -> None:
    assert heavy(import_lists[NODES[node]], ('matplotlib',)) == []
    assert scipy_numerics(import_lists[NODES[node]]) == []
