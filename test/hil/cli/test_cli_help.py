"""A command line that explains itself: every option of ``rrsa`` (every command, every verb) and of the run
script has help text, with its default where it takes a value and its unit where the value is a number;
``rrsa --version`` prints the packages' version; ``rrsa simulate SCENARIO`` takes the scenario as the run
script does (``--scenario`` is the same).

The parsers are the real ones (``rrsa_hil.cli.main.build_parser`` per command, ``rrsa param``'s own,
``rrsa_hil.graph.cli._parser``), walked through every sub-parser.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from rrsa_hil.cli import param
from rrsa_hil.cli.main import COMMANDS, build_parser
from rrsa_hil.graph import cli as graph_cli
from rrsa_msgs_py import contract as C

ROOT = Path(__file__).resolve().parents[3]
RRSA = str(ROOT / '.venv' / 'bin' / 'rrsa')
PACKAGES = sorted(p.parent for p in (ROOT / 'src').glob('*/package.xml'))
#: Words that name the unit (or the kind) of a number an option takes.
UNIT = re.compile(r'(\b(s|ms|Hz|MB|N|A|W|Ns/m)\b|factor|integer|count|port)')
#: Actions that are no option of the program's own (argparse's, or the raw command's pass-through).
SKIP = (argparse._HelpAction, argparse._VersionAction, argparse._SubParsersAction)


def _walk(p: argparse.ArgumentParser) -> Iterator[argparse.ArgumentParser]:
    yield p
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sub in a.choices.values():
                yield from _walk(sub)


def parsers() -> dict[str, argparse.ArgumentParser]:
    """Every parser of rrsa (each command's with its arguments added), of rrsa param, and of the run script."""
    found: dict[str, argparse.ArgumentParser] = {}
    for name, cmd in COMMANDS.items():
        if cmd.raw:
            continue
        for p in _walk(build_parser(name)):
            if p.prog.startswith(f'rrsa {name}'):
                found[p.prog] = p
    found['rrsa'] = build_parser()
    for p in _walk(param.build_parser()):
        found[p.prog] = p
    found['run_graph.sh'] = graph_cli._parser()
    return found


def problems(p: argparse.ArgumentParser) -> list[str]:
    """What one parser's options lack: help; a default (options that take a value); a unit (numbers)."""
    out = []
    for a in p._actions:
        if isinstance(a, SKIP) or a.nargs == argparse.REMAINDER:
            continue
        name = '/'.join(a.option_strings) or a.metavar or a.dest
        text = a.help or ''
        if not text or text == argparse.SUPPRESS:
            out.append(f'{p.prog} {name}: no help')
            continue
        if a.option_strings and a.nargs != 0 and not a.required and 'default' not in text.lower():
            out.append(f'{p.prog} {name}: takes a value but its help gives no default: {text!r}')
        if a.type in (int, float) and not UNIT.search(text):
            out.append(f'{p.prog} {name}: a number without its unit: {text!r}')
    return out


def test_the_walk_finds_every_command_verb_and_the_run_script() -> None:
    progs = set(parsers())
    assert {f'rrsa {n}' for n, c in COMMANDS.items() if not c.raw} <= progs
    assert {'rrsa bag repair', 'rrsa param get', 'rrsa param set', 'run_graph.sh'} <= progs
    options = {o for a in parsers()['run_graph.sh']._actions for o in a.option_strings}
    assert {'--rt', '--rate', '--duration', '--seed', '--mode', '--set', '--storage', '--no-plots'} <= options


def test_every_option_of_rrsa_and_the_run_script_has_help_with_its_default_and_unit() -> None:
    missing = [line for p in parsers().values() for line in problems(p)]
    assert missing == []


def test_the_check_fails_on_an_option_without_help_default_or_unit() -> None:
    p = argparse.ArgumentParser(prog='demo')
    p.add_argument('--bare', type=float)
    p.add_argument('--no-default', metavar='X', help='something')
    p.add_argument('--no-unit', type=float, default=1.0, help='how long (default 1)')
    p.add_argument('--flag', action='store_true', help='a switch')
    assert problems(p) == [
        'demo --bare: no help',
        "demo --no-default: takes a value but its help gives no default: 'something'",
        "demo --no-unit: a number without its unit: 'how long (default 1)'",
    ]


def test_the_run_script_help_lists_rt_and_the_run_options_with_their_defaults() -> None:
    res = subprocess.run(
        ['bash', str(ROOT / 'scripts' / 'run_graph.sh'), '--help'], capture_output=True, text=True, timeout=120, check=False
    )
    assert res.returncode == 0, res.stderr
    text = ' '.join(res.stdout.split())
    for words in (
        '--rt with --rate',
        'SCHED_FIFO',
        '(default: off)',
        '--duration S simulated time to run, s',
        '--storage {mcap,sqlite3}',
    ):
        assert words in text, words


def _tag(xml: Path, tag: str) -> str:
    """The text of the one ``<tag>`` of a package.xml (our own files: a pattern, no XML parser needed)."""
    (v,) = re.findall(rf'<{tag}>\s*([^<]*?)\s*</{tag}>', xml.read_text())
    return v


def _version(xml: Path) -> str:
    return _tag(xml, 'version')


def test_rrsa_version_prints_the_version_of_package_xml_and_setup_py() -> None:
    res = subprocess.run([RRSA, '--version'], capture_output=True, text=True, timeout=60, check=False)
    assert res.returncode == 0 and res.stderr == '', res.stderr
    want = _version(ROOT / 'src' / 'rrsa_hil' / 'package.xml')
    assert res.stdout == f'rrsa {want}\n'
    # One version for the workspace: every package.xml and setup.py say the same.
    assert len(PACKAGES) == 5
    for pkg in PACKAGES:
        assert _version(pkg / 'package.xml') == want, pkg.name
        assert re.search(rf"version='{re.escape(want)}'", (pkg / 'setup.py').read_text()), pkg.name
    assert f'## [{want}]' in (ROOT / 'CHANGELOG.md').read_text()
    assert 'Apache License' in (ROOT / 'LICENSE').read_text() and 'Version 2.0' in (ROOT / 'LICENSE').read_text()
    assert all(_tag(pkg / 'package.xml', 'license') == 'Apache-2.0' for pkg in PACKAGES)


def _simulate(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([RRSA, 'simulate', *argv, '--quiet'], capture_output=True, text=True, timeout=300, check=False)


def test_rrsa_simulate_takes_the_scenario_first_as_the_run_script_does() -> None:
    first = _simulate('iso_c_35', '--duration', '1')
    assert first.returncode == 0, first.stderr
    got = json.loads(first.stdout.strip().splitlines()[-1])
    assert got['complete'] is True and got['steps'] == round(1.0 * C.STEP_HZ) + 1
    assert 'iso_c_35' in first.stderr
    alias = _simulate('--scenario', 'iso_c_35', '--duration', '1')
    assert alias.returncode == 0, alias.stderr
    assert json.loads(alias.stdout.strip().splitlines()[-1]) == got  # the engine is deterministic: the same run


@pytest.mark.parametrize(
    ('argv', 'words'),
    [
        (('iso_c_35', '--scenario', 'iso_b_70'), 'two scenarios given: iso_c_35 and --scenario iso_b_70; give one'),
        ((), 'a scenario is needed: SCENARIO or --scenario SCENARIO (rrsa scenarios lists the installed ones)'),
    ],
)
def test_two_scenarios_or_none_are_refused_in_one_line(argv: tuple[str, ...], words: str) -> None:
    res = _simulate(*argv, '--duration', '0.01')
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and res.stdout == '' and lines == [f'rrsa: error: {words}']
