"""Every command the README and docs/ show parses with the program's own parsers, and the cheap ones run.

A command is a line of a fenced ``bash``/``sh``/``console``/unlabelled block, or an inline code span,
that starts with ``rrsa``, ``.venv/bin/rrsa``, ``scripts/run_graph.sh``, ``scripts/bench.sh``,
``scripts/test.sh`` or ``scripts/build_docs.sh``. Inline spans that are synopses rather than commands
(with ``|``, ``[``, ``...`` or an upper-case placeholder such as ``DIR``), and spans that only name a
command (```rrsa identify```), are left to the fenced blocks.
"""

from __future__ import annotations

import contextlib
import io
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / 'README.md', *sorted((ROOT / 'docs').rglob('*.md'))]
PROGRAMS = ('rrsa', '.venv/bin/rrsa', 'scripts/run_graph.sh', 'scripts/bench.sh', 'scripts/test.sh', 'scripts/build_docs.sh')
SHELLS = ('', 'bash', 'sh', 'console', 'shell')
#: ``rrsa`` commands that finish in a second or two and write nothing: these are run, not only parsed.
CHEAP = {'scenarios', 'stability', 'spectral', '--help', '--version'}
PLACEHOLDER = re.compile(r'(?<![\w/.-])[A-Z][A-Z_]{1,}(?![\w])')


@dataclass(frozen=True)
class DocCommand:
    page: str
    line: int
    argv: tuple[str, ...]

    def __str__(self) -> str:
        return f'{self.page}:{self.line}: {shlex.join(self.argv)}'


def _split(text: str) -> list[list[str]]:
    """The simple commands of a shell line (``&&``, ``;``, ``|`` split; env assignments dropped)."""
    try:
        lex = shlex.shlex(text, posix=True, punctuation_chars=';&|')
        lex.whitespace_split = True
        lex.commenters = '#'
        tokens = list(lex)
    except ValueError:
        return []
    out: list[list[str]] = [[]]
    for tok in tokens:
        if tok in (';', '&&', '||', '|', '&'):
            out.append([])
        else:
            out[-1].append(tok)
    cmds = []
    for cmd in out:
        while cmd and re.fullmatch(r'[A-Z_][A-Z0-9_]*=.*', cmd[0]):
            cmd = cmd[1:]
        if cmd and cmd[0] in PROGRAMS:
            cmds.append(cmd)
    return cmds


def doc_commands() -> list[DocCommand]:
    found: list[DocCommand] = []
    for page in PAGES:
        rel = page.relative_to(ROOT).as_posix()
        fence: str | None = None
        pending, start = '', 0
        for n, line in enumerate(page.read_text().splitlines(), 1):
            m = re.match(r'^\s*(```|~~~)\s*([\w-]*)', line)
            if m:
                fence = m.group(2) if fence is None else None
                continue
            if fence is not None:
                if fence not in SHELLS:
                    continue
                text = re.sub(r'^\s*[$#]\s+', '', line) if fence == 'console' else line
                if not pending:
                    start = n
                if text.rstrip().endswith('\\'):
                    pending += text.rstrip()[:-1] + ' '
                    continue
                for argv in _split(pending + text):
                    found.append(DocCommand(rel, start, tuple(argv)))
                pending = ''
                continue
            for span in re.findall(r'`([^`]+)`', line):
                if not span.startswith(PROGRAMS) or re.search(r'\||\[|\.\.\.|<', span) or PLACEHOLDER.search(span):
                    continue
                for argv in _split(span):
                    words = argv[1:-1] if argv[-1].startswith('--') else argv[1:]
                    if all(re.fullmatch(r'[a-z][a-z-]*', a) for a in words):
                        continue  # a command or an option named in prose (`rrsa analyze --out`), not a command line
                    found.append(DocCommand(rel, n, tuple(argv)))
    return found


COMMANDS = doc_commands()


def _parse(cmd: DocCommand) -> str | None:
    """None when ``cmd`` parses with the real parser, else what the parser said."""
    prog, args = cmd.argv[0], list(cmd.argv[1:])
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            if prog.endswith('rrsa'):
                from rrsa_hil.cli import main as cli  # lazy: each command's module loads on demand

                if args and args[0] == 'param':
                    from rrsa_hil.cli.param import build_parser  # lazy: as above

                    build_parser().parse_args(args[1:])
                else:
                    cli.build_parser(args[0] if args and args[0] in cli.COMMANDS else None).parse_args(args)
            elif prog == 'scripts/run_graph.sh':
                from rrsa_hil.graph import cli as graph_cli  # lazy: rclpy-free, but heavy

                graph_cli._parser().parse_args(args)
            elif prog in ('scripts/test.sh', 'scripts/build_docs.sh'):
                return None  # shell scripts whose arguments go to pytest / an output folder
            elif prog == 'scripts/bench.sh':
                return _parse_bench(args)
    except SystemExit as exc:
        if exc.code not in (0, None):
            return err.getvalue().strip() or f'exit {exc.code}'
    return None


def _parse_bench(args: list[str]) -> str | None:
    import importlib.util  # lazy: scripts/ is not a package

    spec = importlib.util.spec_from_file_location('bench_script', ROOT / 'scripts' / 'bench.py')
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    parse = getattr(mod, 'parse_args', None)
    if parse is None:
        return None  # before bench.py took argparse: any flag list is read by hand
    parse(args)
    return None


def test_the_docs_show_commands_of_every_program() -> None:
    progs = {c.argv[0].removeprefix('.venv/bin/') for c in COMMANDS}
    assert {'rrsa', 'scripts/run_graph.sh', 'scripts/test.sh'} <= progs
    assert len(COMMANDS) >= 40


def test_every_command_in_the_readme_and_docs_parses_with_the_real_parsers() -> None:
    failures = [f'{c}  ->  {why}' for c in COMMANDS if (why := _parse(c)) is not None]
    assert not failures, f'{len(failures)} of {len(COMMANDS)} commands do not parse:\n' + '\n'.join(failures)


CHEAP_COMMANDS = [c for c in COMMANDS if c.argv[0].endswith('rrsa') and len(c.argv) > 1 and c.argv[1] in CHEAP]


@pytest.mark.parametrize('cmd', CHEAP_COMMANDS, ids=str)
def test_the_cheap_commands_of_the_docs_run(cmd: DocCommand, tmp_path: Path) -> None:
    run = subprocess.run(
        [sys.executable, '-m', 'rrsa_hil.cli.main', *cmd.argv[1:]], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert run.returncode == 0, f'{cmd}: exit {run.returncode}: {run.stderr[-1500:]}'
    assert 'Traceback' not in run.stderr
