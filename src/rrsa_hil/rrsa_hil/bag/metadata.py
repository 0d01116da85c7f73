"""A bag folder's ``metadata.yaml`` and storage files, checked before anything reads them.

rosbag2 (and rosbags, which this project reads and writes bags with) trusts ``metadata.yaml``: a
file that is not YAML, not a mapping, of the wrong types or cut short made rosbags fail with an
internal error (``AttributeError: 'str' object has no attribute 'get'``). :func:`read_metadata`
checks every field the readers use (types, the storage kind, the topics) and raises
:class:`MetadataError`, one line naming the file and the field, that says to run
``rrsa bag repair BAG`` (which rebuilds the metadata from the storage files themselves).

The storage files: rosbag2 splits a bag into several files (``bag_0.mcap``, ``bag_1.mcap``, ...),
each listed in ``relative_file_paths``; they are read in that order (:func:`storage_files`). A
storage file in the folder that the metadata does not list, or a listed one that is missing, is
refused (:func:`check_bag_files`, one line naming it): reading the listed ones alone would analyse
part of a run without a word. ``rrsa bag repair`` then rebuilds the bag from every storage file of
the folder (listed ones first, in their order, then the others by name, ``bag_2`` before
``bag_10``).

A bag path that is a symlink loop, or a symlink to nothing, is named as one
(:func:`bag_path_problem`), not as "not found".
"""

from __future__ import annotations

import errno
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from rrsa_hil.bag.runfiles import METADATA
from rrsa_hil.errors import HilError

#: Storage files of a bag folder, by suffix -> rosbag2's storage identifier.
STORAGE_SUFFIXES = {'.mcap': 'mcap', '.db3': 'sqlite3'}
#: Newest rosbag2 metadata version rosbags reads (Jazzy writes 9).
MAX_VERSION = 9
#: A metadata.yaml larger than this is no bag's (a 10 h run's is a few kB): refused before it is parsed.
MAX_METADATA_BYTES = 4_000_000


class MetadataError(HilError):
    """A bag's metadata.yaml or its storage files do not fit: the message names the file and the repair;
    ``why`` is what is wrong alone, in a few words (a repaired bag's ``rrsa_repaired``)."""

    def __init__(self, message: str, why: str) -> None:
        super().__init__(message)
        self.why = why


@dataclass(frozen=True)
class BagMetadata:
    """The fields of a bag's metadata.yaml the readers use: storage kind (``'mcap'``, ``'sqlite3'``),
    storage file names in their listed order, the compression mode (``''``: none), ``custom_data``."""

    storage: str
    files: tuple[str, ...]
    compression_mode: str
    custom_data: dict[str, str]


def _natural(name: str) -> tuple[Any, ...]:
    """Sort key of a file name with its numbers as numbers (``bag_2`` before ``bag_10``)."""
    return tuple(int(t) if t.isdigit() else t for t in re.split(r'(\d+)', name))


def present_storage(bag: Path) -> list[Path]:
    """The storage files (.mcap, .db3) in the folder ``bag``, in natural name order."""
    if not bag.is_dir():
        return []
    return sorted((p for p in bag.iterdir() if p.suffix in STORAGE_SUFFIXES and p.is_file()), key=lambda p: _natural(p.name))


def _repair(bag: Path) -> str:
    return f'run `rrsa bag repair {bag}`'


def _kind(value: object) -> str:
    return 'nothing' if value is None else f'a {type(value).__name__}'


def _need(cond: bool, file: Path, what: str, bag: Path) -> None:
    if not cond:
        msg = f'{file}: {what}: not the metadata of a bag; {_repair(bag)} to rebuild it from the storage files'
        raise MetadataError(msg, f"{METADATA} not a bag's ({what})")


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def read_metadata(bag: Path) -> BagMetadata:
    """The checked metadata of the bag folder ``bag``; :class:`MetadataError` (one line: the file, the
    field, the repair) when it is missing, unreadable, not YAML, or any field the readers use is absent
    or of the wrong type."""
    bag = Path(bag)
    file = bag / METADATA
    if not file.is_file():
        if not present_storage(bag):
            msg = f'{bag} is not a rosbag2 bag (no {METADATA}); pass the bag directory, e.g. RUN_DIR/bag'
            raise MetadataError(msg, f'no {METADATA}')
        msg = f'{bag}: the bag was not closed by its writer (no {METADATA}): {_repair(bag)}'
        raise MetadataError(msg, f'not closed by its writer (no {METADATA})')
    try:
        size = file.stat().st_size
        _need(size <= MAX_METADATA_BYTES, file, f'{size / 1e6:.1f} MB, more than any bag metadata', bag)
        text = file.read_bytes().decode('utf-8')
        data = yaml.safe_load(text)
    except UnicodeDecodeError:
        _need(False, file, 'not UTF-8 text (binary)', bag)
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' at line {mark.line + 1}' if mark is not None else ''
        _need(False, file, f'not valid YAML{where} (cut short or damaged)', bag)
    except OSError as exc:
        msg = f'{file}: cannot be read: {exc.strerror or exc}'
        raise MetadataError(msg, f'{METADATA} unreadable') from None
    _need(isinstance(data, Mapping), file, f'{_kind(data)}, not a mapping', bag)
    info = data.get('rosbag2_bagfile_information')
    _need(isinstance(info, Mapping), file, f'rosbag2_bagfile_information is {_kind(info)}, not a mapping', bag)
    _need('version' in info, file, 'no version (cut short?)', bag)
    version = info['version']
    _need(_is_int(version) and 1 <= version <= MAX_VERSION, file, f'version {version!r} is not 1..{MAX_VERSION}', bag)
    storage = info.get('storage_identifier')
    _need(storage in STORAGE_SUFFIXES.values(), file, f'storage_identifier {storage!r} is not mcap or sqlite3', bag)
    paths = info.get('relative_file_paths')
    _need(
        isinstance(paths, list) and bool(paths) and all(isinstance(p, str) and p for p in paths),
        file,
        'relative_file_paths is not a list of file names',
        bag,
    )
    for key, sub in (('duration', 'nanoseconds'), ('starting_time', 'nanoseconds_since_epoch')):
        v = info.get(key)
        _need(isinstance(v, Mapping) and _is_int(v.get(sub)), file, f'{key}.{sub} is not an integer', bag)
    _need(_is_int(info.get('message_count')), file, 'message_count is not an integer', bag)
    topics = info.get('topics_with_message_count')
    _need(isinstance(topics, list), file, 'topics_with_message_count is not a list', bag)
    for i, t in enumerate(topics):
        meta = t.get('topic_metadata') if isinstance(t, Mapping) else None
        ok = (
            isinstance(meta, Mapping)
            and _is_int(t.get('message_count'))
            and all(isinstance(meta.get(k), str) for k in ('name', 'type', 'serialization_format'))
            and isinstance(meta.get('offered_qos_profiles', ''), str | list)
        )
        _need(ok, file, f'topics_with_message_count[{i}] is not a topic (name, type, serialization_format, message_count)', bag)
    for key in ('compression_format', 'compression_mode'):
        _need(isinstance(info.get(key, ''), str | None), file, f'{key} is not a string', bag)
    custom = info.get('custom_data') or {}
    _need(isinstance(custom, Mapping), file, 'custom_data is not a mapping', bag)
    _need(isinstance(info.get('files', []), list | None), file, 'files is not a list', bag)
    return BagMetadata(
        storage,
        tuple(Path(p).name for p in paths),
        str(info.get('compression_mode') or '').lower().replace('none', ''),
        {str(k): str(v) for k, v in custom.items()},
    )


def check_bag_files(bag: Path) -> BagMetadata:
    """:func:`read_metadata`, and its storage files against the folder's: every listed file present, of
    the listed kind, and no storage file the metadata does not list (:class:`MetadataError`, one line
    naming the first and how many more)."""
    bag = Path(bag)
    meta = read_metadata(bag)
    present = present_storage(bag)
    missing = [n for n in meta.files if not (bag / n).is_file()]
    if missing:
        more = f' (and {len(missing) - 1} more)' if len(missing) > 1 else ''
        fix = f'{_repair(bag)} to rebuild it from the files there' if present else 'no storage file to read or repair'
        msg = f'{bag}: {METADATA} lists {missing[0]}{more}, which is not in the bag: {fix}'
        raise MetadataError(msg, f'{METADATA} lists {missing[0]}{more}, not in the bag')
    unlisted = [p.name for p in present if p.name not in meta.files]
    if unlisted:
        more = f' (and {len(unlisted) - 1} more)' if len(unlisted) > 1 else ''
        msg = (
            f'{bag}: {unlisted[0]}{more} is in the bag but not listed in its {METADATA} (relative_file_paths), '
            f'so no reader reads it: move it out of the bag, or {_repair(bag)} to rebuild the bag from every file'
        )
        raise MetadataError(msg, f'{unlisted[0]}{more} not listed in {METADATA}')
    wrong = [n for n in meta.files if STORAGE_SUFFIXES.get(Path(n).suffix) != meta.storage]
    if wrong:
        msg = f'{bag}: {METADATA} says storage {meta.storage}, but lists {wrong[0]}: {_repair(bag)}'
        raise MetadataError(msg, f'{METADATA} lists {wrong[0]} as {meta.storage}')
    return meta


def metadata_problem(bag: Path) -> MetadataError | None:
    """Why the bag folder's metadata does not fit its storage files (:func:`check_bag_files`), None when it does."""
    try:
        check_bag_files(bag)
    except MetadataError as exc:
        return exc
    return None


def storage_files(bag: Path) -> list[Path]:
    """Every storage file of the bag folder, in reading order: those ``metadata.yaml`` lists, in its
    order (when it is a bag's metadata), then the others in natural name order. The kind of the first
    decides (a folder mixing .mcap and .db3 files keeps that kind only)."""
    bag = Path(bag)
    present = present_storage(bag)
    try:
        listed = [bag / n for n in read_metadata(bag).files if (bag / n).is_file()]
    except MetadataError:
        listed = []
    order = [*listed, *(p for p in present if p not in listed)]
    return [p for p in order if p.suffix == order[0].suffix] if order else []


def bag_path_problem(path: Path) -> str | None:
    """Why ``path`` cannot be a bag folder, in words, for the paths a plain "not found" would misname:
    a symlink loop, a symlink to nothing; None otherwise (also for a plain missing path: the caller says)."""
    try:
        os.stat(path)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return f'{path} is a symlink loop (it resolves to itself)'
        if os.path.islink(path):
            return f'{path} is a symlink to {os.readlink(path)}, which does not exist'
        if exc.errno != errno.ENOENT:
            return f'{path}: {exc.strerror or exc}'
    return None
