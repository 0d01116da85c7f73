"""The workspace's import layering (scripts/check_layers.py): no cycle, only downward imports."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[1]


def _checker() -> ModuleType:
    spec = importlib.util.spec_from_file_location('check_layers', ROOT / 'scripts' / 'check_layers.py')
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules['check_layers'] = mod
    spec.loader.exec_module(mod)
    return mod


def _tree(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = root / 'src' / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return root


def test_the_workspace_has_no_import_cycle_and_imports_only_downwards() -> None:
    assert _checker().violations() == []


def test_a_cycle_hidden_in_a_function_is_still_a_cycle(tmp_path: Path) -> None:
    pkg = 'rrsa_msgs_py/rrsa_msgs_py/'
    root = _tree(
        tmp_path,
        {
            pkg + '__init__.py': '',
            pkg + 'x.py': 'from rrsa_msgs_py import y\n',
            pkg + 'y.py': 'def f():\n    # lazy: pretend it is needed\n    from rrsa_msgs_py import x\n',
        },
    )
    assert _checker().violations(root) == ['import cycle: rrsa_msgs_py.x <-> rrsa_msgs_py.y']


def test_upward_imports_sibling_imports_and_unexplained_lazy_imports_are_named(tmp_path: Path) -> None:
    hil = 'rrsa_hil/rrsa_hil/'
    root = _tree(
        tmp_path,
        {
            hil + '__init__.py': '',
            hil + 'cli/__init__.py': '',
            hil + 'cli/main.py': '',
            hil + 'sim/__init__.py': '',
            hil + 'sim/engine.py': 'from rrsa_hil.cli import main\n',
            hil + 'graph/__init__.py': '',
            hil + 'graph/runner.py': 'from rrsa_hil.studies import common\n',
            hil + 'studies/__init__.py': '',
            hil + 'studies/common.py': 'def f():\n    from rrsa_hil.sim import engine\n',
            'rrsa_qcm/rrsa_qcm/__init__.py': '',
            'rrsa_qcm/rrsa_qcm/road.py': 'from rrsa_hil.sim import engine\n',
        },
    )
    found = _checker().violations(root)
    assert (
        "src/rrsa_hil/rrsa_hil/sim/engine.py:1: rrsa_hil.sim.engine (layer ('sim',)) imports upwards rrsa_hil.cli.main" in found
    )
    assert any('graph/runner.py:1' in v and 'independent sibling rrsa_hil.studies.common' in v for v in found)
    assert any('studies/common.py:2' in v and 'without a "lazy" reason' in v for v in found)
    assert any('rrsa_qcm must not import rrsa_hil' in v for v in found)
    assert len(found) == 4, found


def test_imports_for_type_annotations_only_are_not_edges(tmp_path: Path) -> None:
    pkg = 'rrsa_msgs_py/rrsa_msgs_py/'
    root = _tree(
        tmp_path,
        {
            pkg + '__init__.py': '',
            pkg + 'x.py': 'from rrsa_msgs_py import y\n',
            pkg + 'y.py': 'from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from rrsa_msgs_py import x\n',
        },
    )
    assert _checker().violations(root) == []


def test_a_lockstep_module_that_imports_its_own_package_or_a_module_above_it_is_named(tmp_path: Path) -> None:
    ls = 'rrsa_msgs_py/rrsa_msgs_py/lockstep/'
    root = _tree(
        tmp_path,
        {
            'rrsa_msgs_py/rrsa_msgs_py/__init__.py': '',
            ls + '__init__.py': 'from .lifetime import run_node\n',
            ls + 'lifetime.py': 'from .spin import spin_nodes\n',
            ls + 'spin.py': 'from .node import LockstepNode\n',
            ls + 'node.py': 'from . import spin\nfrom rrsa_msgs_py.lockstep import run_node\n',
            ls + 'parameters.py': '',
        },
    )
    found = _checker().violations(root)
    assert any('node.py:1' in v and 'not below it' in v for v in found), found
    assert any('node.py:2' in v and 'imports its own package rrsa_msgs_py.lockstep' in v for v in found), found
    assert 'import cycle: rrsa_msgs_py.lockstep.node <-> rrsa_msgs_py.lockstep.spin' in found
    assert len(found) == 3, found
