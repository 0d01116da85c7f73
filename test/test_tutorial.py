"""docs/tutorial.md, run as a lab engineer would: every command in its order, each checked against
the abbreviated output the page shows (``...`` stands for anything).

The page marks each command block with an HTML comment: ``<!-- tutorial: run -->`` (run it, exit 0),
``<!-- tutorial: start in the background -->`` (a run that goes on while the next blocks run),
``<!-- tutorial: once the run is past step N -->`` (wait for the background run's recorder to reach
step N, then run it) and ``<!-- tutorial: wait for the background run -->`` (its end, exit 0, checked
against the text block that follows). Commands run in a fresh folder that holds the project's
``scripts``, ``.venv``, ``install`` and ``src`` (links), so ``runs/tutorial/...`` lands there.
"""

from __future__ import annotations

import os
import re
import shlex
import signal
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import graphkit as gk
import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / 'docs' / 'tutorial.md'
pytestmark = [pytest.mark.ros, pytest.mark.slow]


@dataclass
class Step:
    action: str
    commands: list[str] = field(default_factory=list)
    expected: list[str] = field(default_factory=list)
    line: int = 0


def parse(page: Path = PAGE) -> list[Step]:
    """The marked blocks of the page, in order, with the text block that follows each."""
    lines = page.read_text().splitlines()
    steps: list[Step] = []
    i = 0
    while i < len(lines):
        m = re.match(r'<!-- tutorial: (.*?) -->', lines[i].strip())
        if not m:
            i += 1
            continue
        step = Step(m.group(1), line=i + 1)
        i += 1
        while i < len(lines) and not lines[i].startswith('```'):
            i += 1
        fence = lines[i][3:].strip()
        i += 1
        block = []
        while not lines[i].startswith('```'):
            block.append(lines[i])
            i += 1
        i += 1
        if fence == 'bash':
            step.commands = [c for c in block if c.strip() and not c.lstrip().startswith('#')]
            j = i
            while j < len(lines) and not lines[j].strip():
                j += 1
            if j < len(lines) and lines[j].strip() == '```text':
                j += 1
                while not lines[j].startswith('```'):
                    step.expected.append(lines[j])
                    j += 1
                i = j + 1
        else:
            step.expected = block
        steps.append(step)
    return steps


def _pattern(line: str) -> re.Pattern[str]:
    parts = [re.escape(p) for p in line.strip().split('...')]
    return re.compile(r'\s*' + '.*?'.join(parts))


def check_output(step: Step, text: str) -> None:
    """Every shown line (``...`` alone: skipped) matches a line of ``text``, in the page's order."""
    out = text.splitlines()
    at = 0
    for want in step.expected:
        if want.strip() in ('', '...'):
            continue
        pat = _pattern(want)
        for k in range(at, len(out)):
            if pat.match(out[k]):
                at = k + 1
                break
        else:
            tail = '\n'.join(out[-40:])
            pytest.fail(f'tutorial.md:{step.line}: no line like {want!r} (in order) in the output of {step.commands}:\n{tail}')


def test_the_page_marks_every_command_block_of_its_sections() -> None:
    steps = parse()
    actions = [s.action for s in steps]
    assert actions.count('start in the background') == 1
    assert actions.count('wait for the background run') == 1
    unmarked = PAGE.read_text().count('```bash') - sum(1 for s in steps if s.commands)
    assert unmarked == 0, 'a bash block of the tutorial without its <!-- tutorial: ... --> mark'
    programs = {shlex.split(c)[0] for s in steps for c in s.commands}
    assert programs == {'scripts/run_graph.sh', '.venv/bin/rrsa'}


def test_the_tutorial_runs_in_order_and_shows_what_the_page_says(tmp_path: Path) -> None:
    for name in ('scripts', '.venv', 'install', 'src'):
        (tmp_path / name).symlink_to(ROOT / name)
    env = {k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'}
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', MPLBACKEND='Agg', PYTHONUNBUFFERED='1')
    background: subprocess.Popen[str] | None = None
    bg_out: Path | None = None
    bg_log = tmp_path / 'background.log'
    try:
        for step in parse():
            if step.action == 'start in the background':
                argv = shlex.split(step.commands[0])
                bg_out = tmp_path / argv[argv.index('--out') + 1]
                with open(bg_log, 'w') as log:
                    background = subprocess.Popen(
                        argv, cwd=tmp_path, env=env, stdout=log, stderr=subprocess.STDOUT, text=True, start_new_session=True
                    )
                continue
            if step.action == 'wait for the background run':
                assert background is not None
                assert background.wait(timeout=900) == 0, bg_log.read_text()[-3000:]
                check_output(step, bg_log.read_text())
                background = None
                continue
            past = re.fullmatch(r'once the run is past step (\d+)', step.action)
            if past:
                assert background is not None and bg_out is not None
                gk.wait_step(bg_out, int(past.group(1)), timeout=600, alive=gk.procs_alive([background]))
            else:
                assert step.action == 'run', step.action
            text = ''
            for command in step.commands:
                run = subprocess.run(['bash', '-c', command], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
                text += run.stderr + run.stdout
                assert run.returncode == 0, f'tutorial.md:{step.line}: {command}: exit {run.returncode}\n{text[-3000:]}'
                assert 'Traceback' not in run.stderr, text[-3000:]
            check_output(step, text)
    finally:
        if background is not None and background.poll() is None:
            os.killpg(background.pid, signal.SIGINT)
            background.wait(timeout=30)
