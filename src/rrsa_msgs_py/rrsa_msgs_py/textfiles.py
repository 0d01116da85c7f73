"""The one reader of the YAML and CSV files a user hands in: scenarios, parameter files, design-model
files, road files, identification CSVs.

Each file is read bounded, and refused in one line naming it (:class:`InputFileError`) when it is not a
regular file, is larger than it could sensibly be, is not UTF-8 text, or, for YAML, uses anchors or
aliases (``&a`` / ``*a``) or holds a document larger or deeper than a configuration is. Why so strict:
a 370-byte YAML "billion laughs" (aliases of aliases) composes into a value of millions of nodes that
every later step (validation, the error message that shows it) pays for; no configuration of this
project needs an alias, so :class:`BoundedSafeLoader` refuses the first anchor or alias *event*, before
any node is composed, and stops composing at the first limit passed. The limits (docs/safety.md,
"Config files"):

* a YAML file: :data:`MAX_YAML_BYTES` (a params.yaml of every parameter of every node is ~2 kB), nested at most
  :data:`MAX_DEPTH` deep (node -> ros__parameters -> value is 3), :data:`MAX_NODES` values (every
  parameter of every node is ~90), :data:`MAX_ITEMS` entries in one list or mapping, a scalar of
  :data:`MAX_SCALAR_CHARS` characters (a path: PATH_MAX);
* a CSV file: :data:`MAX_CSV_BYTES` (a road sampled at 4 kHz for the longest run, 3600 s, is ~400 MB),
  :data:`MAX_CSV_ROWS` lines, :data:`MAX_CSV_LINE_CHARS` characters a line; an identification CSV
  :data:`MAX_SIGNAL_CSV_BYTES`.

PyYAML is pinned (requirements.txt): the loader hooks its ``Composer.compose_node`` and parses with the
libyaml parser of its wheel (in C: a long scalar costs microseconds, not a Python step a character).
Pure standard library plus PyYAML. A Ctrl-C while a file is read or parsed is a
:class:`KeyboardInterrupt` as anywhere else (every loop here is Python code, so it is taken at once).
"""

from __future__ import annotations

import csv
import os
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import yaml
from yaml.composer import Composer
from yaml.constructor import SafeConstructor
from yaml.events import AliasEvent, CollectionStartEvent, NodeEvent, ScalarEvent
from yaml.resolver import Resolver

from rrsa_msgs_py.oneline import one_line, shown

#: Bytes of a YAML file at most (scenario, parameter file, design model).
MAX_YAML_BYTES = 64 * 1024
#: Nesting of a YAML document at most (collections inside collections).
MAX_DEPTH = 16
#: Nodes (scalars and collections) of one YAML document at most.
MAX_NODES = 5_000
#: Entries of one YAML list or mapping at most.
MAX_ITEMS = 1_000
#: Characters of one YAML scalar at most.
MAX_SCALAR_CHARS = 4096
#: Bytes of a CSV file at most (a road file; an identification CSV has :data:`MAX_SIGNAL_CSV_BYTES`).
MAX_CSV_BYTES = 512 * 1024 * 1024
#: Bytes of an identification CSV at most (``rrsa analyze``'s signals.csv of a one-hour run is ~1.5 GB).
MAX_SIGNAL_CSV_BYTES = 4 * 1024 * 1024 * 1024
#: Rows of a CSV file at most (3600 s at 4 kHz, and a header).
MAX_CSV_ROWS = 3600 * 4000 + 1
#: Characters of one CSV line at most.
MAX_CSV_LINE_CHARS = 16 * 1024


class InputFileError(ValueError):
    """A file handed in is refused; the message is one line naming the file (and the line)."""


def _size(n: int) -> str:
    return f'{n / 1024 / 1024:.1f} MiB' if n >= 1024 * 1024 else f'{n / 1024:.0f} KiB'


def check_file(path: str | os.PathLike[str], what: str, max_bytes: int) -> Path:
    """``path`` if it is a regular file of at most ``max_bytes``; else :class:`InputFileError` naming
    ``what`` and the path: missing, a folder, a device or FIFO (whose read might never end), too large."""
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        msg = f'{what} {p} not found'
        raise InputFileError(msg) from None
    except (OSError, ValueError) as exc:  # ValueError: a NUL in the path
        msg = f'{what} {shown(str(p))} cannot be read: {getattr(exc, "strerror", None) or exc}'
        raise InputFileError(msg) from None
    if stat.S_ISDIR(st.st_mode):
        msg = f'{what} {p} is a directory, not a file'
        raise InputFileError(msg)
    if not stat.S_ISREG(st.st_mode):
        msg = f'{what} {p} is not a regular file (a device, FIFO or socket)'
        raise InputFileError(msg)
    if st.st_size > max_bytes:
        msg = f'{what} {p} is too large: {_size(st.st_size)}, at most {_size(max_bytes)} accepted'
        raise InputFileError(msg)
    return p


def read_text(path: str | os.PathLike[str], what: str, max_bytes: int = MAX_YAML_BYTES) -> str:
    """The UTF-8 text of a file (:func:`check_file`), read at most ``max_bytes`` + 1 bytes (a file that
    grows meanwhile is refused too); :class:`InputFileError` when it cannot be read or is not UTF-8."""
    p = check_file(path, what, max_bytes)
    try:
        with p.open('rb') as fh:
            raw = fh.read(max_bytes + 1)
    except OSError as exc:
        msg = f'{what} {p} cannot be read: {exc.strerror or exc}'
        raise InputFileError(msg) from None
    if len(raw) > max_bytes:
        msg = f'{what} {p} is too large: more than {_size(max_bytes)}'
        raise InputFileError(msg)
    try:
        return raw.decode('utf-8')
    except UnicodeDecodeError as exc:
        msg = f'{what} {p}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start}): not a text file?'
        raise InputFileError(msg) from None


class LimitError(yaml.YAMLError):
    """A YAML document passes a limit of :class:`BoundedSafeLoader` (or uses an anchor or alias)."""

    def __init__(self, problem: str, line: int) -> None:
        super().__init__(problem)
        self.problem = problem
        self.line = line


try:  # libyaml's parser when the wheel has it: it scans a long scalar in C, not one character per step
    from yaml._yaml import CParser as _Parser
except ImportError:  # pragma: no cover - every PyYAML wheel of the pinned version ships libyaml
    _Parser = None


class BoundedSafeLoader(Composer, _Parser or yaml.SafeLoader, SafeConstructor, Resolver):  # type: ignore[misc]
    """PyYAML's safe loader (libyaml's parser, PyYAML's composer, SafeConstructor) that refuses, at the
    event, before the node is composed: an anchor or an alias, a document nested deeper than
    :data:`MAX_DEPTH`, with more than :data:`MAX_NODES` nodes or more than :data:`MAX_ITEMS` entries in
    one list or mapping, a scalar longer than :data:`MAX_SCALAR_CHARS`. The parser is lazy: a refusal
    stops reading where the limit was passed."""

    def __init__(self, stream: str) -> None:
        if _Parser is not None:
            _Parser.__init__(self, stream)
        else:  # pragma: no cover
            yaml.SafeLoader.__init__(self, stream)
        SafeConstructor.__init__(self)
        Resolver.__init__(self)
        Composer.__init__(self)
        self._depth = 0
        self._nodes = 0

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node | None:
        event = self.peek_event()
        line = event.start_mark.line + 1 if event.start_mark is not None else 0
        if isinstance(event, AliasEvent) or (isinstance(event, NodeEvent) and event.anchor is not None):
            name = shown(event.anchor, 20)
            raise LimitError(f'YAML anchors and aliases (&{name[1:-1]} / *{name[1:-1]}) are not accepted', line)
        self._nodes += 1
        if self._nodes > MAX_NODES:
            raise LimitError(f'more than {MAX_NODES} values in one file', line)
        if parent is not None and isinstance(parent.value, list) and len(parent.value) >= MAX_ITEMS:
            raise LimitError(f'more than {MAX_ITEMS} entries in one list or mapping', line)
        if isinstance(event, ScalarEvent) and len(event.value) > MAX_SCALAR_CHARS:
            raise LimitError(f'a value of {len(event.value)} characters (at most {MAX_SCALAR_CHARS})', line)
        if not isinstance(event, CollectionStartEvent):
            return super().compose_node(parent, index)
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise LimitError(f'nested deeper than {MAX_DEPTH} levels', line)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


#: Line numbers of a YAML document's mapping keys: ``('bench_plant', 'ros__parameters', 'damping') -> 4``.
KeyLines = dict[tuple[str, ...], int]


def parse_yaml_lines(text: str, where: str) -> tuple[Any, KeyLines]:
    """The one YAML document of ``text`` (:class:`BoundedSafeLoader`) and the line of each mapping key (the
    first four levels, keys as written); :class:`InputFileError`
    ``'{where}: not valid YAML (problem at line L, column C)'`` in one line otherwise."""
    loader = BoundedSafeLoader(text)
    try:
        node = loader.get_single_node()
        data = loader.construct_document(node) if node is not None else None
    except LimitError as exc:
        msg = f'{where}: refused at line {exc.line}: {exc.problem}'
        raise InputFileError(one_line(msg)) from None
    except yaml.YAMLError as exc:
        # One line: PyYAML's own text spans several (context, caret, problem).
        mark = getattr(exc, 'problem_mark', None)
        at = f' at line {mark.line + 1}, column {mark.column + 1}' if mark is not None else ''
        problem = shown(str(getattr(exc, 'problem', None) or exc), 120).strip('\'"')
        msg = f'{where}: not valid YAML ({problem}{at})'
        raise InputFileError(one_line(msg)) from None
    except (ValueError, TypeError, OverflowError, RecursionError) as exc:
        # A constructor's own error (an integer of too many digits, a date out of range).
        msg = f'{where}: not valid YAML ({shown(str(exc), 120).strip(chr(39))})'
        raise InputFileError(one_line(msg)) from None
    finally:
        loader.dispose()
    lines: KeyLines = {}

    def walk(n: yaml.Node | None, prefix: tuple[str, ...]) -> None:
        if not isinstance(n, yaml.MappingNode) or len(prefix) >= 4:
            return
        for k, v in n.value:
            if isinstance(k, yaml.ScalarNode):
                lines.setdefault((*prefix, k.value), k.start_mark.line + 1)
                walk(v, (*prefix, k.value))

    walk(node, ())
    return data, lines


def parse_yaml(text: str, where: str) -> Any:
    """The one YAML document of ``text`` (:func:`parse_yaml_lines` without the lines)."""
    return parse_yaml_lines(text, where)[0]


def load_yaml_lines(path: str | os.PathLike[str], what: str, max_bytes: int = MAX_YAML_BYTES) -> tuple[Any, KeyLines]:
    """:func:`load_yaml` and the line of each mapping key (:func:`parse_yaml_lines`)."""
    text = read_text(path, what, max_bytes)
    return parse_yaml_lines(text, f'{what} {Path(path)}')


def load_yaml(path: str | os.PathLike[str], what: str, max_bytes: int = MAX_YAML_BYTES) -> Any:
    """The YAML document of a file (:func:`read_text`, :func:`parse_yaml`); errors name ``what`` and the path."""
    text = read_text(path, what, max_bytes)
    return parse_yaml(text, f'{what} {Path(path)}')


def csv_rows(
    path: str | os.PathLike[str], what: str, max_bytes: int = MAX_CSV_BYTES, max_rows: int = MAX_CSV_ROWS
) -> Iterator[tuple[int, list[str]]]:
    """``(line number, fields)`` of each line of a UTF-8 CSV file (:func:`check_file`), blank lines
    included (``[]``); :class:`InputFileError` naming ``what``, the path and the line when the file
    cannot be read, is not UTF-8, has a line longer than :data:`MAX_CSV_LINE_CHARS` or more than
    ``max_rows`` lines.

    One physical line is one row (a quoted field cannot span lines): read a line at a time, bounded,
    so that a file of one endless line costs :data:`MAX_CSV_LINE_CHARS`, not the whole file."""
    p = check_file(path, what, max_bytes)
    lineno = 0
    try:
        with p.open(newline='', encoding='utf-8') as fh:
            while True:
                line = fh.readline(MAX_CSV_LINE_CHARS + 1)
                if not line:
                    return
                lineno += 1
                if len(line) > MAX_CSV_LINE_CHARS:
                    msg = f'{what} {p}: line {lineno} is longer than {MAX_CSV_LINE_CHARS} characters'
                    raise InputFileError(msg)
                if lineno > max_rows:
                    msg = f'{what} {p}: more than {max_rows} lines'
                    raise InputFileError(msg)
                yield lineno, next(csv.reader([line.rstrip('\r\n')]), [])
    except UnicodeDecodeError as exc:
        msg = f'{what} {p}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at line {lineno + 1}): not a CSV file?'
        raise InputFileError(msg) from None
    except csv.Error as exc:
        msg = f'{what} {p}: line {lineno}: {shown(str(exc), 120)}'
        raise InputFileError(one_line(msg)) from None
    except OSError as exc:
        msg = f'{what} {p} cannot be read: {exc.strerror or exc}'
        raise InputFileError(msg) from None
