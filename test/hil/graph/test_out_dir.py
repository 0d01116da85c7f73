"""Runs never overwrite runs (issue 11): ``--out`` must be new or empty, and is locked for the whole run.

No ROS here: every refusal happens before a node or a DDS participant is started. A concurrent
run on the same ``--out`` is played by this test process holding the folder's lock, exactly what a
running run holds (:func:`rrsa_hil.graph.runner.claim_out`); ``test_orphans.py`` refuses a second
launcher next to a real running one.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from rrsa_hil.graph.runner import OUT_LOCK, OutDirError, claim_out, unique_out

ROOT = Path(__file__).resolve().parents[3]
PYTHON = str(ROOT / '.venv' / 'bin' / 'python')


def launcher(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    """The run script (what scripts/run_graph.sh execs), on a domain nobody uses: it must stop before ROS anyway."""
    env = dict(os.environ, ROS_DOMAIN_ID='232', ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    return subprocess.run(
        [PYTHON, '-P', '-m', 'rrsa_hil.graph.runner', 'iso_b_70', '--duration', '0.2', '--no-plots', *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def assert_one_line_usage(res: subprocess.CompletedProcess[str], *words: str) -> str:
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2, res.stderr
    assert len(lines) == 1 and lines[0].startswith('run_graph: error: '), res.stderr
    assert 'Traceback' not in res.stderr and res.stdout == '', res.stderr + res.stdout
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


@pytest.fixture
def previous_run(tmp_path: Path) -> Iterator[Path]:
    """A folder that holds a previous run's output (a bag, its params, its logs)."""
    out = tmp_path / 'run'
    (out / 'bag').mkdir(parents=True)
    (out / 'bag' / 'bag_0.mcap').write_bytes(b'precious')
    (out / 'params.yaml').write_text('recorder: {}\n')
    (out / 'logs').mkdir()
    yield out


def test_a_non_empty_out_is_refused_with_one_line_and_left_untouched(previous_run: Path) -> None:
    before = sorted(str(p.relative_to(previous_run)) for p in previous_run.rglob('*'))
    res = launcher('--out', str(previous_run))
    assert_one_line_usage(res, str(previous_run), 'not empty', '--force')
    assert sorted(str(p.relative_to(previous_run)) for p in previous_run.rglob('*')) == before
    assert (previous_run / 'bag' / 'bag_0.mcap').read_bytes() == b'precious'


def test_a_concurrent_run_on_the_same_out_is_refused_even_with_force(tmp_path: Path) -> None:
    out = tmp_path / 'run'
    held = claim_out(out)  # what the first run holds for its whole run
    try:
        (out / 'params.yaml').write_text('recorder: {}\n')
        for extra in ((), ('--force',)):
            res = launcher('--out', str(out), *extra)
            assert_one_line_usage(res, str(out), 'in use by another run', f'pid {os.getpid()}')
        assert (out / 'params.yaml').read_text() == 'recorder: {}\n'
    finally:
        held.close()
    # Released with the first run: the folder can be claimed again (with --force: it holds a run).
    with pytest.raises(OutDirError, match='not empty'):
        claim_out(out)
    claim_out(out, force=True).close()
    assert [p.name for p in out.iterdir()] == [OUT_LOCK]


def test_force_replaces_a_previous_run_but_never_a_folder_that_is_not_a_run(previous_run: Path, tmp_path: Path) -> None:
    fh = claim_out(previous_run, force=True)
    try:
        assert [p.name for p in previous_run.iterdir()] == [OUT_LOCK]
        assert (previous_run / OUT_LOCK).read_text().strip() == str(os.getpid())
    finally:
        fh.close()
    mine = tmp_path / 'mine'
    mine.mkdir()
    (mine / 'thesis.tex').write_text('x')
    with pytest.raises(OutDirError, match='not a run folder'):
        claim_out(mine, force=True)
    assert sorted(p.name for p in mine.iterdir()) == ['thesis.tex']  # not even a lock file left behind


@pytest.mark.parametrize('case', ['a file', 'through a file', 'read-only'])
def test_an_invalid_or_read_only_out_gives_one_line_and_exit_2(tmp_path: Path, case: str) -> None:
    (tmp_path / 'f').write_text('x')
    if case == 'a file':
        out, words = tmp_path / 'f', ('is a file',)
    elif case == 'through a file':
        out, words = tmp_path / 'f' / 'run', ('cannot be created',)
    else:
        if os.geteuid() == 0:
            # root writes through permission bits: /proc takes no new folder (a read-only tree for everyone)
            out, words = Path('/proc/rrsa-run-test'), ('cannot be created',)
        else:
            ro = tmp_path / 'ro'
            ro.mkdir()
            ro.chmod(0o500)
            out, words = ro / 'run', ('cannot be created',)
    with pytest.raises(OutDirError, match='|'.join(words)):
        claim_out(out).close()
    res = launcher('--out', str(out))
    # The disk-space check may refuse first on a pseudo file system: one line, exit 2 all the same.
    assert_one_line_usage(res, str(out.parent) if case == 'read-only' else str(out))


def test_the_default_out_gets_a_suffix_when_it_exists(tmp_path: Path) -> None:
    base = tmp_path / 'runs' / 'iso_b_70-20260101-120000'
    got = [unique_out(base) for _ in range(3)]
    assert [p.name for p in got] == [base.name, f'{base.name}-2', f'{base.name}-3']
    assert all(p.is_dir() and not any(p.iterdir()) for p in got)


def test_force_without_out_is_refused() -> None:
    assert_one_line_usage(launcher('--force'), '--force needs --out')
