"""The generated tables of docs/interface.md match the code (scripts/gen_tables.py), and CI runs the README's test command."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path
from types import ModuleType

from rrsa_msgs_py import contract as C

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / 'README.md').read_text()
INTERFACE = (ROOT / 'docs' / 'interface.md').read_text()
STALE = 'docs/interface.md is stale: run .venv/bin/python scripts/gen_tables.py --write'


def _gen_tables() -> ModuleType:
    spec = importlib.util.spec_from_file_location('gen_tables', ROOT / 'scripts' / 'gen_tables.py')
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_interface_topic_table_is_the_one_the_contract_generates() -> None:
    table = C.topic_table_markdown()
    assert table.count('\n') > 10
    assert table in INTERFACE, STALE


def test_the_interface_parameter_table_is_the_one_the_parameter_classes_generate() -> None:
    table = _gen_tables().parameter_table()
    assert table.count('\n') > 50
    assert table in INTERFACE, STALE


def test_the_interface_exit_code_table_lists_every_exit_code() -> None:
    from rrsa_msgs_py.exit_codes import ExitCode

    table = _gen_tables().exit_code_table()
    assert table in INTERFACE, STALE
    for code in ExitCode:
        assert re.search(rf'^\| {int(code)} \| `{code.name}` \| \S', table, flags=re.M), code


def test_the_interface_page_is_exactly_what_the_generator_writes() -> None:
    assert _gen_tables().rewrite(INTERFACE) == INTERFACE, STALE


def test_the_generator_rewrites_only_between_its_markers() -> None:
    gen = _gen_tables()
    page = INTERFACE.replace(C.topic_table_markdown(), '| stale |')
    assert page != INTERFACE
    assert gen.rewrite(page) == INTERFACE


def test_ci_runs_the_test_command_the_readme_gives() -> None:
    quick_start = README[README.index('## Quick start') :]
    commands = re.findall(r'```bash\n(.*?)\n```', quick_start, flags=re.S)
    assert commands[0].strip() == 'scripts/run_graph.sh'
    assert commands[1].strip() == 'scripts/test.sh'
    assert 'scripts/test.sh' in (ROOT / '.ci' / 'run').read_text()
