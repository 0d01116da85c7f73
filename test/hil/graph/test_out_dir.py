"""Runs never overwrite runs: ``--out`` must be new or empty, and is locked for the whole run; ``--force``
replaces only a folder a run marked (``run.json``) that holds nothing a run does not write.

No ROS here but in one test (a real run's folder replaced): every refusal happens before a node or a
DDS participant is started. A concurrent
run on the same ``--out`` is played by this test process holding the folder's lock, exactly what a
running run holds (:func:`rrsa_hil.graph.outdir.claim_out`); ``test_orphans.py`` refuses a second
launcher next to a real running one.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

from rrsa_hil.bag.io import BagWriter
from rrsa_hil.bag.mcap_check import mcap_files
from rrsa_hil.bag.runfiles import STATS_FILE
from rrsa_hil.cli.main import main as rrsa_main
from rrsa_hil.graph.outdir import OUT_LOCK, RUN_MARKER, OutDirError, claim_out, foreign_entries, unique_out
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.timebase import ns_of_step

ROOT = Path(__file__).resolve().parents[3]
PYTHON = str(ROOT / '.venv' / 'bin' / 'python')


def launcher(*args: str, timeout: float = 120.0, domain: str = '232', plots: bool = False) -> subprocess.CompletedProcess[str]:
    """The run script (what scripts/run_graph.sh execs), on a domain nobody uses: it must stop before ROS anyway."""
    env = dict(os.environ, ROS_DOMAIN_ID=domain, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    return subprocess.run(
        [PYTHON, '-P', '-m', 'rrsa_hil.graph.cli', 'iso_b_70', '--duration', '0.2', *([] if plots else ['--no-plots']), *args],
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


def tree(folder: Path) -> list[str]:
    """Every path under ``folder``, relative, sorted."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob('*'))


def contents(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (relative path -> its bytes)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob('*')) if p.is_file()}


def write_bag(bag: Path, steps: int = 20) -> None:
    """A real bag as a run's recorder leaves it: the project's writer (MCAP, zstd chunks), a loop topic,
    the run's parameters inside."""
    with BagWriter(bag, 'mcap', C.bag_topics('hil'), compression='zstd') as w:
        for k in range(steps):
            for t in C.topics_for_mode('hil', per_step=True):
                if t.name in C.CODECS:
                    w.write_raw(t.name, ns_of_step(k), C.CODECS[t.name].encode(k))
    (bag / 'rrsa_params.yaml').write_text('recorder: {ros__parameters: {duration: 0.005}}\n')


@pytest.fixture
def previous_run(tmp_path: Path) -> Path:
    """A folder that holds a previous run's output: its marker, a real bag, its params, its logs, a plot."""
    out = tmp_path / 'run'
    claim_out(out, command=['run_graph.sh', '--out', str(out)]).close()
    write_bag(out / 'bag')
    (out / 'params.yaml').write_text('recorder: {}\n')
    (out / 'logs').mkdir()
    for name in ('recorder.log', 'bench_plant.log', STATS_FILE.name, 'fastdds.xml', 'step_times.npy'):
        (out / 'logs' / name).write_text('x')
    (out / 'tracking.png').write_bytes(b'png')
    return out


def test_a_non_empty_out_is_refused_with_one_line_and_left_untouched(previous_run: Path) -> None:
    before = contents(previous_run)
    res = launcher('--out', str(previous_run))
    assert_one_line_usage(res, str(previous_run), 'not empty', '--force')
    assert contents(previous_run) == before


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
    assert sorted(p.name for p in out.iterdir()) == sorted([OUT_LOCK, RUN_MARKER])


def test_a_claimed_folder_holds_the_run_marker_with_version_command_start_and_pid(tmp_path: Path) -> None:
    out = tmp_path / 'run'
    claim_out(out, command=['run_graph.sh', '--duration', '1']).close()
    marker = json.loads((out / RUN_MARKER).read_text())
    assert marker['rrsa_hil'] == '0.1.0' and marker['command'] == ['run_graph.sh', '--duration', '1']
    assert marker['pid'] == os.getpid() and marker['started_utc'].endswith('+00:00')


def test_force_replaces_a_previous_run_but_never_a_folder_that_is_not_a_run(previous_run: Path, tmp_path: Path) -> None:
    assert foreign_entries(previous_run) == []
    fh = claim_out(previous_run, force=True)
    try:
        assert sorted(p.name for p in previous_run.iterdir()) == sorted([OUT_LOCK, RUN_MARKER])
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


def test_force_onto_a_run_folder_holding_one_file_a_run_did_not_write_exits_2_and_keeps_it(previous_run: Path) -> None:
    (previous_run / 'logs' / 'old.log').write_text('mine')
    before = contents(previous_run)
    res = launcher('--out', str(previous_run), '--force')
    assert_one_line_usage(res, str(previous_run), 'logs/old.log', 'nothing was deleted')
    assert contents(previous_run) == before


def test_force_onto_a_folder_of_notes_logs_and_a_thesis_is_refused_and_left_untouched(tmp_path: Path) -> None:
    out = tmp_path / 'work'
    (out / 'logs').mkdir(parents=True)
    (out / 'logs' / 'old.log').write_text('a')
    (out / 'notes.txt').write_text('b')
    (out / 'thesis').mkdir()
    (out / 'thesis' / 'chapter1.tex').write_text('c')
    before = tree(out)
    assert_one_line_usage(launcher('--out', str(out), '--force'), str(out), 'not a run folder', RUN_MARKER)
    assert tree(out) == before
    # Even with a marker copied in, the foreign files keep it from being replaced.
    (out / RUN_MARKER).write_text(json.dumps({'rrsa_hil': '0.1.0', 'pid': 1}))
    with pytest.raises(OutDirError, match='which a run does not write'):
        claim_out(out, force=True)
    assert foreign_entries(out) == ['logs/old.log', 'notes.txt', 'thesis/']
    assert tree(out) == sorted([*before, RUN_MARKER])


def _cut_and_repair(bag: Path) -> str:
    """Cut the bag's MCAP to half (a crash) and repair it with ``rrsa bag repair``: its one line."""
    (mcap,) = mcap_files(bag)
    with mcap.open('r+b') as fh:
        fh.truncate(mcap.stat().st_size // 2)
    assert rrsa_main(['bag', 'repair', str(bag)]) == 0
    return bag.name


def test_a_run_folder_whose_bag_was_repaired_twice_is_a_run_folder(previous_run: Path) -> None:
    """The originals two repairs kept (bag.partial, bag.partial.2) are a run's files: --force may replace them."""
    _cut_and_repair(previous_run / 'bag')
    _cut_and_repair(previous_run / 'bag')
    assert (previous_run / 'bag.partial').is_dir() and (previous_run / 'bag.partial.2').is_dir()
    assert foreign_entries(previous_run) == []
    claim_out(previous_run, force=True).close()
    assert sorted(p.name for p in previous_run.iterdir()) == sorted([OUT_LOCK, RUN_MARKER])


#: Files a user may leave in a previous run's folder, at every depth a run writes to, and folders where a
#: run writes none: each must stop --force. (path, what the refusal names: a folder a run never writes is
#: named as a whole, not looked into.)
FOREIGN = [
    ('bag/mydata.bin', 'bag/mydata.bin'),
    ('bag/notes/2026.txt', 'bag/notes/'),
    ('bag/bag.mcap.orig', 'bag/bag.mcap.orig'),
    ('bag.partial/thesis.tex', 'bag.partial/thesis.tex'),
    ('bag.partial.2/mydata.mcap', 'bag.partial.2/mydata.mcap'),
    ('logs/sub/deep/x.log', 'logs/sub/'),
    ('logs/recorder.log.bak', 'logs/recorder.log.bak'),
    ('bag.partial.1/x', 'bag.partial.1/'),
    ('results/table.csv', 'results/'),
]


@pytest.mark.parametrize(('where', 'named'), FOREIGN, ids=[w for w, _ in FOREIGN])
def test_force_refuses_a_foreign_file_at_any_depth_naming_it_and_deletes_nothing(
    previous_run: Path, where: str, named: str
) -> None:
    (previous_run / 'bag.partial').mkdir()
    (previous_run / 'bag.partial.2').mkdir()
    target = previous_run / where
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text('mine')
    before = contents(previous_run)
    assert foreign_entries(previous_run) == [named]
    with pytest.raises(OutDirError, match='nothing was deleted') as err:
        claim_out(previous_run, force=True)
    assert f'holds {named}, which a run does not write' in str(err.value)
    assert contents(previous_run) == before
    assert (previous_run / 'bag.partial').is_dir() and (previous_run / 'bag.partial.2').is_dir()


def test_force_from_the_run_script_names_the_first_foreign_file_and_how_many_more(previous_run: Path) -> None:
    """The case as a user meets it: a valid previous run with a user's file inside its bag, and two more elsewhere."""
    (previous_run / 'bag' / 'mydata.bin').write_bytes(b'\x00precious')
    (previous_run / 'logs' / 'sub').mkdir()
    (previous_run / 'logs' / 'sub' / 'x.txt').write_text('x')
    (previous_run / 'results.txt').write_text('y')
    before = contents(previous_run)
    res = launcher('--out', str(previous_run), '--force')
    line = assert_one_line_usage(
        res, str(previous_run), 'bag/mydata.bin and 2 more', 'which a run does not write', 'nothing was deleted'
    )
    assert 'logs/sub' not in line and 'results.txt' not in line  # the first one named, the others counted
    assert contents(previous_run) == before
    # A symlink where a run writes a file is foreign too (never followed, never deleted through).
    for extra in ('bag/mydata.bin', 'logs/sub/x.txt', 'results.txt'):
        (previous_run / extra).unlink()
    (previous_run / 'logs' / 'sub').rmdir()
    outside = previous_run.parent / 'outside.txt'
    outside.write_text('z')
    (previous_run / 'bag' / 'bag.db3').symlink_to(outside)
    with pytest.raises(OutDirError, match='bag/bag.db3, which a run does not write'):
        claim_out(previous_run, force=True)
    assert outside.read_text() == 'z'


@pytest.mark.ros
@pytest.mark.slow  # two real graph runs
def test_a_real_previous_run_folder_is_replaced_with_force(tmp_path: Path, ros_domain: int) -> None:
    """The one ROS test here: two short runs of the launcher (plots on) into one --out."""
    out = tmp_path / 'run'
    first = launcher('--out', str(out), domain=str(ros_domain), plots=True)
    assert first.returncode == 0, first.stderr
    assert foreign_entries(out) == [], first.stderr  # everything it wrote is a name a run writes
    assert any(out.glob('*.png')) and (out / 'bag').is_dir() and (out / 'logs' / 'recorder.log').is_file()
    was = json.loads((out / RUN_MARKER).read_text())
    # A user's file inside the real run's bag stops --force, which deletes nothing.
    (out / 'bag' / 'mydata.bin').write_bytes(b'mine')
    before = contents(out)
    assert_one_line_usage(launcher('--out', str(out), '--force', domain=str(ros_domain)), 'bag/mydata.bin', 'nothing was deleted')
    assert contents(out) == before
    (out / 'bag' / 'mydata.bin').unlink()
    # Its bag cut and repaired twice (two originals kept): still a run's folder.
    _cut_and_repair(out / 'bag')
    _cut_and_repair(out / 'bag')
    assert (out / 'bag.partial').is_dir() and (out / 'bag.partial.2').is_dir()
    assert foreign_entries(out) == []
    again = launcher('--out', str(out), '--force', domain=str(ros_domain))
    assert again.returncode == 0, again.stderr
    now = json.loads((out / RUN_MARKER).read_text())
    assert now['pid'] != was['pid'] and '--force' in now['command']
    assert not (out / 'bag.partial').exists() and not (out / 'bag.partial.2').exists()
    metrics = [json.loads(r.stdout.strip().splitlines()[-1]) for r in (first, again)]
    assert set(metrics[0]) == set(metrics[1]) and len(metrics[0]) > 0


def test_an_empty_folder_needs_no_force(tmp_path: Path) -> None:
    out = tmp_path / 'empty'
    out.mkdir()
    claim_out(out).close()
    assert sorted(p.name for p in out.iterdir()) == sorted([OUT_LOCK, RUN_MARKER])
