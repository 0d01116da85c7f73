"""The one bounded reader of YAML and CSV input (rrsa_msgs_py.textfiles) and the shortened values of error lines."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest
import yaml

from rrsa_hil.config.run import build_config
from rrsa_hil.config.scenario import ScenarioError, load_params_file
from rrsa_msgs_py.oneline import MAX_LINE_CHARS, SHOWN_CHARS, one_line, shown
from rrsa_msgs_py.params import ParameterError
from rrsa_msgs_py.textfiles import (
    MAX_CSV_LINE_CHARS,
    MAX_DEPTH,
    MAX_ITEMS,
    MAX_NODES,
    MAX_SCALAR_CHARS,
    MAX_YAML_BYTES,
    InputFileError,
    csv_rows,
    load_yaml,
    parse_yaml,
)
from rrsa_qcm.road import RoadParams

#: The issue's alias bomb: 9 levels of 9 aliases nested inside a parameter's value (9**9 strings composed).
BOMB = 'bench_plant:\n  damping:\n    l0: &l0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n' + ''.join(
    f'    l{i}: &l{i} [{",".join([f"*l{i - 1}"] * 9)}]\n' for i in range(1, 9)
)


def _refusal(text: str) -> str:
    with pytest.raises(InputFileError) as info:
        parse_yaml(text, 'parameter file p.yaml')
    msg = str(info.value)
    assert '\n' not in msg and len(msg) <= MAX_LINE_CHARS, msg
    assert msg.startswith('parameter file p.yaml: '), msg
    return msg


def test_the_alias_bomb_inside_a_value_is_refused_at_its_first_anchor_in_one_short_line(tmp_path: Path) -> None:
    path = tmp_path / 'bomb.yaml'
    path.write_text(BOMB)
    assert len(BOMB) < 600
    with pytest.raises(ScenarioError) as info:
        load_params_file(path)
    msg = str(info.value)
    assert msg == f'parameter file {path}: refused at line 3: YAML anchors and aliases (&l0 / *l0) are not accepted'


@pytest.mark.parametrize(
    'text',
    ['a: &x 1\n', 'a: *x\n', 'a: &x [1]\nb: *x\n', '- &x {a: 1}\n', 'a: !!str &x b\n'],
    ids=['anchor-alone', 'alias-alone', 'anchor-and-alias', 'anchored-mapping', 'tagged-anchor'],
)
def test_any_anchor_or_alias_is_refused(text: str) -> None:
    assert 'anchors and aliases' in _refusal(text)


def test_a_merge_key_without_an_anchor_is_still_yaml() -> None:
    assert parse_yaml('a:\n  <<: {b: 1}\n  c: 2\n', 'f') == {'a': {'b': 1, 'c': 2}}


def test_a_document_at_every_limit_is_accepted() -> None:
    deep = '[' * MAX_DEPTH + ']' * MAX_DEPTH
    assert parse_yaml(deep, 'f') is not None
    wide = '[' + ', '.join(['1'] * MAX_ITEMS) + ']'
    assert len(parse_yaml(wide, 'f')) == MAX_ITEMS
    long = 'a: ' + 'x' * MAX_SCALAR_CHARS
    assert len(parse_yaml(long, 'f')['a']) == MAX_SCALAR_CHARS


@pytest.mark.parametrize(
    ('text', 'why'),
    [
        ('[' * (MAX_DEPTH + 1) + ']' * (MAX_DEPTH + 1), f'nested deeper than {MAX_DEPTH} levels'),
        ('[' + ', '.join(['1'] * (MAX_ITEMS + 1)) + ']', f'more than {MAX_ITEMS} entries in one list or mapping'),
        (''.join(f'k{i}: {i}\n' for i in range(MAX_ITEMS + 1)), f'more than {MAX_ITEMS} entries'),
        (''.join(f'k{i}: [1, 2, 3, 4]\n' for i in range(MAX_NODES // 5 + 1)), f'more than {MAX_NODES} values in one file'),
        ('a: ' + 'x' * (MAX_SCALAR_CHARS + 1), f'a value of {MAX_SCALAR_CHARS + 1} characters (at most {MAX_SCALAR_CHARS})'),
    ],
    ids=['too-deep', 'list-too-long', 'mapping-too-large', 'too-many-values', 'scalar-too-long'],
)
def test_a_document_beyond_a_limit_is_refused_naming_the_limit(text: str, why: str) -> None:
    assert why in _refusal(text)


@pytest.mark.parametrize(
    ('text', 'why'),
    [
        ('a: [1,\n', 'not valid YAML'),
        ('a: ' + '9' * 4400, 'a value of 4400 characters'),
        ('a: !!python/object/apply:os.system ["true"]\n', 'not valid YAML'),
        ('[[1]]: 2\n', 'not valid YAML'),
        ('a: 2026-13-45\n', 'not valid YAML'),
        ('a: 1\n---\nb: 2\n', 'not valid YAML'),
        ('\t', 'not valid YAML'),
    ],
    ids=['unclosed', 'huge-integer', 'python-tag', 'unhashable-key', 'bad-date', 'two-documents', 'tab'],
)
def test_malformed_yaml_is_one_line(text: str, why: str) -> None:
    assert why in _refusal(text)


def test_a_file_larger_than_the_limit_is_refused_by_its_size_without_being_parsed(tmp_path: Path) -> None:
    path = tmp_path / 'big.yaml'
    path.write_text('[' * (MAX_YAML_BYTES + 1))
    with pytest.raises(InputFileError, match=rf'parameter file {path} is too large: 64 KiB, at most 64 KiB'):
        load_yaml(path, 'parameter file')


def test_a_fifo_is_refused_without_blocking_and_a_folder_and_a_missing_file_are_named(tmp_path: Path) -> None:
    fifo = tmp_path / 'fifo.yaml'
    os.mkfifo(fifo)
    with pytest.raises(InputFileError, match='is not a regular file'):
        load_yaml(fifo, 'scenario')  # a read would wait for a writer forever
    with pytest.raises(InputFileError, match=f'scenario {tmp_path} is a directory, not a file'):
        load_yaml(tmp_path, 'scenario')
    with pytest.raises(InputFileError, match='scenario .*none.yaml not found'):
        load_yaml(tmp_path / 'none.yaml', 'scenario')
    with pytest.raises(InputFileError, match='cannot be read'):
        load_yaml('a\x00b', 'scenario')


def test_text_that_is_not_utf8_is_named_with_its_byte(tmp_path: Path) -> None:
    path = tmp_path / 'bin.yaml'
    path.write_bytes(b'a: 1\n\xff\xfe')
    with pytest.raises(InputFileError, match=r'not UTF-8 text \(byte 0xff at offset 5\)'):
        load_yaml(path, 'scenario')


def test_the_largest_real_parameter_file_is_far_inside_the_limits() -> None:
    # Every parameter of every node (what a run's params.yaml holds): the limits leave a wide margin.
    text = yaml.safe_dump(build_config({}).node_parameters(), sort_keys=False)
    values = sum(len(v) for v in build_config({}).node_parameters().values())
    assert len(text.encode()) < MAX_YAML_BYTES / 4
    assert values < MAX_ITEMS / 4 and values < MAX_NODES / 10
    assert parse_yaml(text, 'f') == yaml.safe_load(text)


def test_csv_rows_number_the_lines_and_refuse_an_endless_line(tmp_path: Path) -> None:
    path = tmp_path / 'r.csv'
    path.write_text('time_s,z_m\r\n\r\n0,1\n')
    assert list(csv_rows(path, 'road file')) == [(1, ['time_s', 'z_m']), (2, []), (3, ['0', '1'])]
    path.write_text('time_s,z_m\n' + '1,' * MAX_CSV_LINE_CHARS)
    with pytest.raises(InputFileError, match=f'road file {path}: line 2 is longer than {MAX_CSV_LINE_CHARS} characters'):
        list(csv_rows(path, 'road file'))
    path.write_text('a\n' * 5)
    with pytest.raises(InputFileError, match='more than 3 lines'):
        list(csv_rows(path, 'road file', max_rows=3))


def test_a_value_is_shown_shortened_whatever_its_size() -> None:
    assert shown('abc') == "'abc'"
    assert shown('x' * 1000) == "'" + 'x' * (SHOWN_CHARS - 1) + '...'
    nested: list[object] = ['lol'] * 9
    for _ in range(8):
        nested = [nested] * 9  # 9**9 leaves: a repr would never end
    t0 = time.process_time()
    text = shown(nested)
    assert time.process_time() - t0 < 1.0  # reprlib's limits: a few dozen items, whatever the size
    assert len(text) <= SHOWN_CHARS + 3 and text.startswith('[[[')
    assert one_line('a\n  b\tc') == 'a b c'
    assert one_line('y' * 5000) == 'y' * MAX_LINE_CHARS + '...'


def test_a_parameter_error_shows_a_huge_value_shortened() -> None:
    with pytest.raises(ParameterError) as info:
        RoadParams(kind='x' * 100_000)
    assert len(str(info.value)) < 200
    assert str(info.value).startswith("invalid parameter road_profile.kind: must be one of iso, bump, sine, file, got 'xxx")
