"""A bag whose MCAP is cut short or has a flipped byte, metadata.yaml or not: ``rrsa bag repair`` checks
the file itself and keeps every whole chunk before the damage; ``rrsa analyze`` names the damage and the
repair, then reads the repaired bag as an incomplete run. A bag of 0 steps analyses to steps 0.

The bag is a real 1 s HIL run of the in-process engine written the way the recorder writes it
(BagWriter, its fast MCAP path, zstd chunks of 256 KiB, the contract's CDR layouts).
"""

from __future__ import annotations

import contextlib
import json
import shutil
import zlib
from io import BytesIO
from pathlib import Path
from typing import Any

import pytest
import yaml
import zstandard
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader

from rrsa_hil.bag.io import BagWriter
from rrsa_hil.bag.layout import FIELDS
from rrsa_hil.bag.mcap_check import check_mcap, mcap_files
from rrsa_hil.bag.reader import BagDamagedError, read_run
from rrsa_hil.cli.main import main as rrsa_main
from rrsa_hil.config.scenario import load
from rrsa_hil.graph.progress import bag_metrics
from rrsa_hil.sim.engine import run as engine_run
from rrsa_msgs_py import contract as C

DURATION = 1.0
PER_STEP = [t.name for t in C.topics_for_mode('hil', per_step=True) if t.name in FIELDS]


def _params(bag: Path, duration: float = DURATION) -> None:
    (bag / 'rrsa_params.yaml').write_text(
        yaml.safe_dump({'recorder': {'ros__parameters': {'duration': duration, 'mode': 'hil'}}})
    )


def _write_run(bag: Path) -> Path:
    """The engine's 1 s HIL run into ``bag`` as the recorder writes it."""
    res = engine_run(load('iso_b_70', {'duration': DURATION}))
    sig = res.signals
    n = len(sig['acc_s'])
    w = BagWriter(bag, 'mcap', chunk_size=256 * 1024, flush_interval=None, compression='zstd')
    for spec in C.topics_for_mode('hil'):
        w.add_topic(spec.name, spec.type_name)
    cols = {t: [sig[s] if s is not None and s in sig else None for s in FIELDS[t]] for t in PER_STEP}
    for k in range(n):
        for t in PER_STEP:
            w.write_raw(t, k * C.STEP_NS, C.CODECS[t].encode_values(k, *(0.0 if c is None else float(c[k]) for c in cols[t])))
    w.close()
    _params(bag)
    return bag


@pytest.fixture(scope='module')
def run_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _write_run(tmp_path_factory.mktemp('repair') / 'bag')


def _chunks(file: Path) -> list[tuple[int, int, int]]:
    """(start, end, steps of every per-step topic within chunks 0..i) of each chunk, by the mcap library."""
    data = file.read_bytes()
    summary = make_reader(BytesIO(data)).get_summary()
    assert summary is not None
    topics = {c.id: c.topic for c in summary.channels.values()}
    counts = dict.fromkeys(PER_STEP, 0)
    out = []
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        start, end = ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length
        with contextlib.suppress(EndOfFile):  # one chunk alone: the stream ends after it
            for rec in StreamReader(BytesIO(data[start:end]), skip_magic=True).records:
                if isinstance(rec, Message) and topics[rec.channel_id] in counts:
                    counts[topics[rec.channel_id]] += 1
        out.append((start, end, min(counts.values())))
    return out


def _copy(src: Path, dst: Path) -> tuple[Path, Path]:
    shutil.copytree(src, dst)
    (mcap,) = mcap_files(dst)
    return dst, mcap


def _analyze(bag: Path, capsys: pytest.CaptureFixture[str], tmp: Path) -> tuple[int, str, dict[str, Any] | None]:
    js = tmp / 'metrics.json'
    code = rrsa_main(['analyze', str(bag), '--json', str(js)])
    err = capsys.readouterr().err
    return code, err, json.loads(js.read_text()) if code == 0 else None


def test_a_whole_bag_checks_whole_and_repair_leaves_it(run_bag: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (mcap,) = mcap_files(run_bag)
    c = check_mcap(mcap)
    assert c.ok and c.chunks == len(_chunks(mcap)) >= 8
    assert rrsa_main(['bag', 'repair', str(run_bag)]) == 0
    assert 'nothing to repair' in capsys.readouterr().out
    assert read_run(run_bag).steps == round(DURATION * C.STEP_HZ) + 1


@pytest.mark.parametrize('fraction', [0.25, 0.5, 0.75])
def test_a_cut_mcap_with_its_metadata_is_named_by_analyze_and_repaired_to_its_last_whole_chunk(
    run_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], fraction: float
) -> None:
    bag, mcap = _copy(run_bag, tmp_path / 'bag')
    chunks = _chunks(mcap)
    cut = int(mcap.stat().st_size * fraction)
    with mcap.open('r+b') as fh:
        fh.truncate(cut)
    whole = [c for c in chunks if c[1] <= cut]
    want_steps = whole[-1][2]
    assert (bag / 'metadata.yaml').is_file()

    code, err, _ = _analyze(bag, capsys, tmp_path)
    assert code == 2
    last = whole[-1][1]
    assert err.splitlines() == [
        f'rrsa: error: {bag}: the MCAP is cut at byte {cut} (last whole chunk ends at {last}): run `rrsa bag repair {bag}`'
    ]
    with pytest.raises(BagDamagedError, match=f'cut at byte {cut}'):
        read_run(bag)

    assert rrsa_main(['bag', 'repair', str(bag)]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and f'{want_steps} steps kept' in out[0] and f'cut at byte {cut}' in out[0], out
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['custom_data']['rrsa_complete'] == 'false'
    assert int(meta['custom_data']['rrsa_steps']) == want_steps
    assert check_mcap(mcap_files(bag)[0]).ok
    assert (bag / 'rrsa_params.yaml').is_file() and (tmp_path / 'bag.partial').is_dir()

    code, err, got = _analyze(bag, capsys, tmp_path)
    assert code == 0, err
    assert got is not None and got['steps'] == want_steps and got['complete'] is False
    assert rrsa_main(['bag', 'repair', str(bag)]) == 0
    assert 'nothing to repair' in capsys.readouterr().out


def test_the_steps_kept_grow_with_the_cut_fraction(run_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    kept = []
    for fraction in (0.25, 0.5, 0.75):
        bag, mcap = _copy(run_bag, tmp_path / f'bag{fraction}')
        with mcap.open('r+b') as fh:
            fh.truncate(int(mcap.stat().st_size * fraction))
        assert rrsa_main(['bag', 'repair', str(bag)]) == 0
        kept.append(read_run(bag).steps)
    capsys.readouterr()
    assert 0 < kept[0] < kept[1] < kept[2] < round(DURATION * C.STEP_HZ) + 1, kept


def _silent_flip(data: bytes, start: int, end: int) -> int:
    """An offset inside the zstd data of the chunk record [start, end) whose flipped byte still
    decompresses to the declared size: only the CRC can tell."""
    head = start + 9 + 28
    clen = int.from_bytes(data[head : head + 4], 'little')
    p = head + 4 + clen + 8
    usize = int.from_bytes(data[start + 9 + 16 : start + 9 + 24], 'little')
    for off in range((p + end) // 2, end - 16):
        bad = bytearray(data[p:end])
        bad[off - p] ^= 0x01
        try:
            raw = zstandard.ZstdDecompressor().decompress(bytes(bad), max_output_size=usize)
        except zstandard.ZstdError:
            continue
        if len(raw) == usize:
            return off
    pytest.fail('no flip that decompresses')


def test_a_flipped_byte_inside_a_chunk_fails_its_crc_and_is_repaired_to_the_chunk_before(
    run_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag, mcap = _copy(run_bag, tmp_path / 'bag')
    chunks = _chunks(mcap)
    i = len(chunks) // 2
    data = bytearray(mcap.read_bytes())
    off = _silent_flip(bytes(data), chunks[i][0], chunks[i][1])
    data[off] ^= 0x01
    mcap.write_bytes(bytes(data))

    c = check_mcap(mcap)
    assert c.kind == 'damaged' and 'CRC mismatch' in (c.problem or '') and c.at == chunks[i][0]
    assert c.good_end == chunks[i - 1][1] and c.chunks == i
    assert not check_mcap(mcap, chunks=False).problem  # the structure alone is whole: only the CRC tells
    code, err, _ = _analyze(bag, capsys, tmp_path)
    assert code == 2 and len(err.splitlines()) == 1 and 'CRC mismatch' in err and 'rrsa bag repair' in err, err

    assert rrsa_main(['bag', 'repair', str(bag)]) == 0
    capsys.readouterr()
    assert read_run(bag).steps == chunks[i - 1][2]
    code, err, got = _analyze(bag, capsys, tmp_path)
    assert code == 0 and got is not None and got['steps'] == chunks[i - 1][2] and got['complete'] is False, err


def test_every_chunk_the_writer_closes_carries_the_crc_of_its_records(run_bag: Path) -> None:
    (mcap,) = mcap_files(run_bag)
    data = mcap.read_bytes()
    for start, end, _ in _chunks(mcap)[:3]:
        stored = int.from_bytes(data[start + 9 + 24 : start + 9 + 28], 'little')
        # compression name 'zstd' (4 + 4 bytes) and the data's length (8) follow the 28 bytes of times, size, CRC
        raw = zstandard.ZstdDecompressor().decompress(data[start + 9 + 28 + 4 + 4 + 8 : end], max_output_size=1 << 24)
        assert stored == zlib.crc32(raw) != 0


def test_a_bag_of_0_steps_analyses_to_steps_0_and_incomplete(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / 'bag'
    with BagWriter(bag, 'mcap', compression='zstd') as w:
        for spec in C.topics_for_mode('hil'):
            w.add_topic(spec.name, spec.type_name)
    _params(bag)
    code, err, got = _analyze(bag, capsys, tmp_path)
    assert code == 0, err
    assert got is not None and got['steps'] == 0 and got['complete'] is False and got['comfort_rms'] is None
    assert 'run incomplete: reached t = 0 s of 1 s' in err.splitlines()
    cfg = load('iso_b_70', {'duration': DURATION})
    m = bag_metrics(bag, cfg)  # the launcher's call ("could not analyse the bag: 'acc_s'" before)
    assert m['steps'] == 0 and m['complete'] is False and m['duration_reached'] == 0.0
