"""A bag's metadata.yaml and its files, as a careless or hostile user leaves them: garbage metadata, a bag
split into several files (read in the order metadata.yaml lists them), a storage file it does not list,
a symlink loop; and ``rrsa bag repair`` run again and again, never overwriting an original it kept.

The bags are real: the engine's 1 s HIL run written the way the recorder writes it (the module fixture
of ``test_bag_repair.py``), and split bags written file by file with the project's writer.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import yaml
from test_bag_repair import DURATION, _write_run

from rrsa_hil.bag.io import BagWriter
from rrsa_hil.bag.layout import FIELDS
from rrsa_hil.bag.mcap_check import mcap_files
from rrsa_hil.bag.metadata import MetadataError, check_bag_files, storage_files
from rrsa_hil.bag.reader import read_run
from rrsa_hil.bag.repair import KEY_REPAIRED, repair_info
from rrsa_hil.cli.main import main as rrsa_main
from rrsa_msgs_py import contract as C
from rrsa_msgs_py.timebase import ns_of_step

ROOT = Path(__file__).resolve().parents[3]
RRSA = str(ROOT / '.venv' / 'bin' / 'rrsa')
STEPS = round(DURATION * C.STEP_HZ) + 1
PER_STEP = [t.name for t in C.topics_for_mode('hil', per_step=True) if t.name in FIELDS]


@pytest.fixture(scope='module')
def run_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _write_run(tmp_path_factory.mktemp('metadata') / 'bag')


def _rrsa(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([RRSA, *argv], capture_output=True, text=True, timeout=180, check=False)


def _one_line(proc: subprocess.CompletedProcess[str]) -> str:
    """The one error line of a refused command (exit 2, nothing on stdout, no traceback)."""
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert 'Traceback' not in proc.stderr and proc.stdout == '', proc.stderr + proc.stdout
    return lines[0]


# --- garbage metadata.yaml -------------------------------------------------------------------------


def _garbage(real: str) -> dict[str, bytes]:
    """Garbage metadata.yaml contents by case, from the real one (``real``)."""
    info = yaml.safe_load(real)

    def changed(key: str, value: object) -> bytes:
        bad = json.loads(json.dumps(info))
        bad['rosbag2_bagfile_information'][key] = value
        return yaml.safe_dump(bad).encode()

    return {
        'a string': b'just some text\n',
        'a list': b'- 1\n- 2\n',
        'empty': b'',
        'version a word': changed('version', 'nine'),
        'paths a number': changed('relative_file_paths', 5),
        'topics not topics': changed('topics_with_message_count', [{'topic_metadata': 'x', 'message_count': 1}]),
        'duration a string': changed('duration', 'long'),
        'truncated': real.encode()[: len(real) // 3],
        'binary': bytes(range(256)) * 4,
    }


@pytest.fixture(scope='module')
def garbage_bags(run_bag: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    real = (run_bag / 'metadata.yaml').read_text()
    root = tmp_path_factory.mktemp('garbage')
    bags = {}
    for i, (case, data) in enumerate(_garbage(real).items()):
        bag = root / f'case{i}' / 'bag'
        shutil.copytree(run_bag, bag)
        (bag / 'metadata.yaml').write_bytes(data)
        bags[case] = bag
    return bags


def test_analyze_of_a_bag_with_garbage_metadata_names_the_file_and_the_repair_in_one_line(
    garbage_bags: dict[str, Path],
) -> None:
    with ThreadPoolExecutor(max_workers=3) as pool:
        runs = dict(zip(garbage_bags, pool.map(lambda b: _rrsa('analyze', str(b), '--json', '-'), garbage_bags.values())))
    for case, proc in runs.items():
        bag = garbage_bags[case]
        line = _one_line(proc)
        assert line.startswith(f'rrsa: error: {bag}/metadata.yaml: '), (case, line)
        assert line.endswith(f'run `rrsa bag repair {bag}` to rebuild it from the storage files'), (case, line)
        assert len(line) < 400, (case, line)
        with pytest.raises(MetadataError, match='not the metadata of a bag'):
            read_run(bag)


@pytest.mark.parametrize('case', ['a string', 'version a word', 'truncated', 'binary'])
def test_repair_rebuilds_garbage_metadata_from_the_mcap_and_the_bag_reads_whole(
    garbage_bags: dict[str, Path], case: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    bag = tmp_path / 'bag'
    shutil.copytree(garbage_bags[case], bag)
    assert rrsa_main(['bag', 'repair', str(bag)]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and out[0].startswith(f'repaired {bag}: ') and 'nothing to repair' not in out[0], out
    assert f'{STEPS} steps kept' in out[0] and "metadata.yaml not a bag's" in out[0], out
    assert f'original kept in {tmp_path / "bag.partial"}' in out[0], out
    assert (tmp_path / 'bag.partial' / 'metadata.yaml').read_bytes() == (garbage_bags[case] / 'metadata.yaml').read_bytes()
    check_bag_files(bag)  # a bag's metadata again, listing its one file
    assert read_run(bag).steps == STEPS
    assert "metadata.yaml not a bag's" in repair_info(bag)[KEY_REPAIRED]
    assert rrsa_main(['analyze', str(bag), '--json', str(tmp_path / 'm.json')]) == 0
    assert json.loads((tmp_path / 'm.json').read_text())['steps'] == STEPS


# --- repairs never overwrite a kept original ---------------------------------------------------------


def _cut(bag: Path, fraction: float) -> bytes:
    (mcap,) = mcap_files(bag)
    with mcap.open('r+b') as fh:
        fh.truncate(int(mcap.stat().st_size * fraction))
    return mcap.read_bytes()


def test_each_repair_keeps_the_bag_it_replaced_under_its_own_name_and_says_where(
    run_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = tmp_path / 'bag'
    shutil.copytree(run_bag, bag)
    first_cut = _cut(bag, 0.75)
    assert rrsa_main(['bag', 'repair', str(bag)]) == 0
    first = capsys.readouterr().out
    assert f'original kept in {tmp_path / "bag.partial"})' in first, first
    steps_first = read_run(bag).steps

    second_cut = _cut(bag, 0.5)  # the repaired bag is cut again (a second crash, a copy cut short)
    assert rrsa_main(['bag', 'repair', str(bag)]) == 0
    second = capsys.readouterr().out
    assert f'original kept in {tmp_path / "bag.partial.2"})' in second, second
    # A name taken by something else (a user's file) is skipped, never replaced.
    (tmp_path / 'bag.partial.3').write_text('a note of mine')
    _cut(bag, 0.5)
    assert rrsa_main(['bag', 'repair', str(bag)]) == 0
    third = capsys.readouterr().out
    assert f'original kept in {tmp_path / "bag.partial.4"})' in third, third

    (kept1,) = mcap_files(tmp_path / 'bag.partial')
    (kept2,) = mcap_files(tmp_path / 'bag.partial.2')
    assert kept1.read_bytes() == first_cut and kept2.read_bytes() == second_cut
    assert (tmp_path / 'bag.partial.3').read_text() == 'a note of mine'
    assert 0 < read_run(bag).steps < steps_first < STEPS


# --- bags split into several files ---------------------------------------------------------------------


def _part(path: Path, steps: range, marker: float) -> Path:
    """One storage file of a split bag, by the project's writer: the HIL per-step topics at ``steps``, the
    road's height ``zr`` = ``marker`` (which file a step was read from)."""
    with BagWriter(path, 'mcap', C.bag_topics('hil'), compression='zstd') as w:
        for k in steps:
            for t in C.topics_for_mode('hil', per_step=True):
                if t.name in C.CODECS:
                    fields = {'zr': marker} if t.name == C.TOPIC_ROAD else {}
                    w.write_raw(t.name, ns_of_step(k), C.CODECS[t.name].encode(k, **fields))
    (mcap,) = mcap_files(path)
    return mcap


def _split_bag(folder: Path, listed: list[str]) -> Path:
    """A bag of 40 steps in two files, ``bag_0.mcap`` (steps 0..20, zr 1) and ``bag_1.mcap`` (steps
    20..39, zr 2: step 20 is in both), its metadata.yaml listing ``listed`` in that order (rosbag2's
    layout of a split bag: relative_file_paths, files, the topics' counts summed)."""
    bag = folder / 'bag'
    bag.mkdir(parents=True)
    parts = {'bag_0.mcap': (range(21), 1.0), 'bag_1.mcap': (range(20, 40), 2.0)}
    infos = {}
    for name, (steps, marker) in parts.items():
        part = folder / f'part-{name}'
        _part(part, steps, marker).rename(bag / name)
        infos[name] = yaml.safe_load((part / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    meta = json.loads(json.dumps(infos['bag_0.mcap']))
    meta['relative_file_paths'] = listed
    meta['files'] = [{**infos[n]['files'][0], 'path': n} for n in listed if n in infos]
    meta['message_count'] = sum(i['message_count'] for i in infos.values())
    for t in meta['topics_with_message_count']:
        t['message_count'] = sum(
            u['message_count']
            for i in infos.values()
            for u in i['topics_with_message_count']
            if u['topic_metadata']['name'] == t['topic_metadata']['name']
        )
    (bag / 'metadata.yaml').write_text(yaml.safe_dump({'rosbag2_bagfile_information': meta}))
    return bag


@pytest.mark.parametrize(('listed', 'last_marker'), [(['bag_0.mcap', 'bag_1.mcap'], 2.0), (['bag_1.mcap', 'bag_0.mcap'], 1.0)])
def test_a_split_bag_is_read_in_the_order_its_metadata_lists_its_files(
    tmp_path: Path, listed: list[str], last_marker: float
) -> None:
    bag = _split_bag(tmp_path, listed)
    run = read_run(bag)
    assert run.steps == 40 and run.duplicates == len(PER_STEP)  # step 20 of each per-step topic
    # Step 20 is in both files: the file listed last is read last, and its message wins.
    assert run.signals['zr'][20] == last_marker
    assert list(run.signals['zr'][:20]) == [1.0] * 20 and list(run.signals['zr'][21:]) == [2.0] * 19
    assert [p.name for p in storage_files(bag)] == listed


def test_a_storage_file_the_metadata_does_not_list_is_named_and_the_repair_reads_every_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = _split_bag(tmp_path, ['bag_0.mcap'])
    with pytest.raises(MetadataError, match=r'bag_1\.mcap is in the bag but not listed in its metadata\.yaml'):
        read_run(bag)
    line = _one_line(_rrsa('analyze', str(bag)))
    assert f'{bag}: bag_1.mcap is in the bag but not listed' in line and f'rrsa bag repair {bag}' in line, line

    assert rrsa_main(['bag', 'repair', str(bag)]) == 0
    out = capsys.readouterr().out
    assert 'bag_1.mcap not listed in metadata.yaml' in out and '40 steps kept' in out, out
    run = read_run(bag)
    assert run.steps == 40 and run.signals['zr'][39] == 2.0
    assert sorted(p.name for p in (tmp_path / 'bag.partial').iterdir()) == ['bag_0.mcap', 'bag_1.mcap', 'metadata.yaml']


def test_a_listed_file_that_is_missing_is_named(tmp_path: Path) -> None:
    bag = _split_bag(tmp_path, ['bag_0.mcap', 'bag_1.mcap', 'bag_2.mcap'])
    with pytest.raises(MetadataError, match=r'metadata\.yaml lists bag_2\.mcap, which is not in the bag: run `rrsa bag repair'):
        read_run(bag)


# --- symlink loops ---------------------------------------------------------------------------------------


@pytest.mark.parametrize('command', [['analyze'], ['bag', 'repair']])
def test_a_bag_path_that_is_a_symlink_loop_is_named_as_one(
    tmp_path: Path, command: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    a, b, dangling = tmp_path / 'a', tmp_path / 'b', tmp_path / 'gone'
    os.symlink(b, a)
    os.symlink(a, b)
    os.symlink(tmp_path / 'nothing', dangling)
    assert rrsa_main([*command, str(a)]) == 2
    assert capsys.readouterr().err == f'rrsa: error: bag {a} is a symlink loop (it resolves to itself)\n'
    assert rrsa_main([*command, str(dangling)]) == 2
    err = capsys.readouterr().err
    assert err == f'rrsa: error: bag {dangling} is a symlink to {tmp_path / "nothing"}, which does not exist\n'
