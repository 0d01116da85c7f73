"""The README's generated tables and commands match the code (scripts/gen_tables.py, .ci/run)."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path
from types import ModuleType

from rrsa_msgs_py import contract as C

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / 'README.md').read_text()


def _gen_tables() -> ModuleType:
    spec = importlib.util.spec_from_file_location('gen_tables', ROOT / 'scripts' / 'gen_tables.py')
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_readme_topic_table_is_the_one_the_contract_generates() -> None:
    table = C.topic_table_markdown()
    assert table.count('\n') > 10
    assert table in README, 'README topic table is stale: paste the output of scripts/gen_tables.py'


def test_the_readme_parameter_table_is_the_one_the_parameter_classes_generate() -> None:
    table = _gen_tables().parameter_table()
    assert table.count('\n') > 50
    assert table in README, 'README parameter table is stale: paste the output of scripts/gen_tables.py'


def test_ci_runs_the_test_command_the_readme_gives() -> None:
    quick_start = README[README.index('## Quick start') :]
    commands = re.findall(r'```bash\n(.*?)\n```', quick_start, flags=re.S)
    assert commands[1].strip() == 'scripts/test.sh'
    assert 'scripts/test.sh' in (ROOT / '.ci' / 'run').read_text()
