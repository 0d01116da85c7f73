"""Output shared by every command and report: ``--set`` parsing, one-line usage errors, checked
output paths, JSON emission, the number formatter.

Standard library only (plus the parameter coercion, the shortened values and the input limits of
rrsa_msgs_py), so that any layer may use it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from rrsa_msgs_py.oneline import one_line, shown
from rrsa_msgs_py.params import coerce
from rrsa_msgs_py.textfiles import MAX_ITEMS, MAX_SCALAR_CHARS


class UsageError(Exception):
    """Bad command-line input (exit code 2)."""


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr (``PROG: error: MESSAGE (PROG --help)``),
    exit code 2, instead of argparse's usage block and error line. Its subparsers are of this class too."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f'{self.prog}: error: {one_line(message)} (see {self.prog} --help)\n')


def _why(exc: OSError) -> str:
    return exc.strerror or str(exc)


def check_output_file(dest: str | os.PathLike[str] | None, option: str = '--json') -> None:
    """Refuse (:class:`UsageError`, naming ``option`` and the path) an output file that cannot be written:
    a directory, a path through a missing folder or a file, a read-only place. ``None`` and ``'-'``
    (stdout) pass. Checked by opening it (an existing file is not truncated, a new one is removed
    again): permission bits alone say nothing for root or on /proc."""
    if dest is None or str(dest) == '-':
        return
    path = Path(dest)
    if path.is_dir():
        msg = f'{option} {path} is a directory, not a file'
        raise UsageError(msg)
    existed = path.exists()
    try:
        with open(path, 'a'):
            pass
    except OSError as exc:
        msg = f'{option} {path} cannot be written: {_why(exc)}'
        raise UsageError(msg) from None
    if not existed:
        path.unlink(missing_ok=True)


def make_dir(path: Path, option: str, error: type[Exception] = UsageError) -> None:
    """Create the folder ``path`` (and its parents); else ``error`` in one line naming ``option`` and
    the path (a file, a path through a file, a place that cannot be written)."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        msg = f'{option} {path} is a file, not a folder'
        raise error(msg) from None
    except OSError as exc:
        msg = f'{option} {path} cannot be created: {_why(exc)}'
        raise error(msg) from None


def check_output_dir(out: str | os.PathLike[str], option: str = '--out') -> Path:
    """Create the output folder ``out`` (and its parents) and make sure a file can be written in it;
    else :class:`UsageError` naming ``option`` and the path (a file, a path through a file, read-only)."""
    path = Path(out)
    make_dir(path, option)
    try:
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        msg = f'{option} {path} is not writable: {_why(exc)}'
        raise UsageError(msg) from None
    return path


#: ``--set`` options of one command at most, and characters of one's value at most (the limits of a
#: parameter file's mapping and scalar, :mod:`rrsa_msgs_py.textfiles`).
MAX_SETS = MAX_ITEMS
MAX_SET_CHARS = MAX_SCALAR_CHARS


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """The options of a run that ``rrsa simulate`` and the run script both take, with one help text:
    ``--mode``, ``--duration`` (s), ``--seed`` (each defaults to the scenario's)."""
    p.add_argument(
        '--mode',
        choices=('hil', 'vehicle'),
        help="hil (the bench in the loop) or vehicle (the quarter car alone) (default: the scenario's mode)",
    )
    p.add_argument(
        '--duration',
        type=float,
        metavar='S',
        help="simulated time to run, s (default: the scenario's duration, e.g. 30 s for iso_b_70)",
    )
    p.add_argument(
        '--seed',
        type=int,
        metavar='N',
        help="seed of the random road, an integer (default: the scenario's seed, e.g. 1 for iso_b_70)",
    )


def parse_sets(items: Sequence[str]) -> dict[str, Any]:
    """``NAME=VALUE`` pairs -> {name: value} (values parsed as bool, int, float or string); more than
    :data:`MAX_SETS` of them, or a value longer than :data:`MAX_SET_CHARS`, is refused (:class:`UsageError`)."""
    if len(items) > MAX_SETS:
        msg = f'--set given {len(items)} times: at most {MAX_SETS}'
        raise UsageError(msg)
    out: dict[str, Any] = {}
    for item in items:
        name, sep, value = item.partition('=')
        if not sep or not name.strip():
            msg = f'--set expects NAME=VALUE, got {shown(item)}'
            raise UsageError(msg)
        if len(item) > MAX_SET_CHARS:
            msg = f'--set {shown(name.strip())}: {len(item)} characters, at most {MAX_SET_CHARS}'
            raise UsageError(msg)
        out[name.strip()] = coerce(value)
    return out


def _clean(obj: Any) -> Any:
    """JSON-safe: non-finite floats become null."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if hasattr(obj, 'item'):
        return _clean(obj.item())
    return obj


def emit(obj: Any, dest: str | None) -> None:
    """Write JSON to ``dest`` ('-' for stdout); a file that cannot be written is a :class:`UsageError`
    naming it (check it before the work with :func:`check_output_file`)."""
    text = json.dumps(_clean(obj), indent=None if dest == '-' else 2, sort_keys=False)
    if dest is None or dest == '-':
        print(text, flush=True)
        return
    try:
        with open(dest, 'w') as fh:
            fh.write(text + '\n')
    except OSError as exc:
        msg = f'cannot write {dest}: {_why(exc)}'
        raise UsageError(msg) from None


# --- numbers in reports, tables and titles ------------------------------------------------------


def fmt(v: Any, digits: int = 3, *, plain: bool = False) -> str:
    """A value for a Markdown table, a report or a figure title.

    ``-`` when missing or not finite, ``yes``/``no`` for a flag, an integer as it is, a string as it
    is. A float to ``digits`` significant digits: ``plain`` gives ``{:.{digits}g}``; otherwise (the
    studies' tables) scientific notation below 1e-3 and from 1e6, and no decimals from 10**digits.
    numpy scalars count as the Python value they hold.
    """
    if v is None:
        return '-'
    if hasattr(v, 'item') and not isinstance(v, (str, bytes)):
        v = v.item()  # numpy scalar -> bool / int / float
    if isinstance(v, bool):
        return 'yes' if v else 'no'
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return '-'
        if plain:
            return f'{v:.{digits}g}'
        if v != 0.0 and (abs(v) >= 1e6 or abs(v) < 1e-3):
            return f'{v:.{digits - 1}e}'
        if abs(v) >= 10**digits:
            return f'{v:.0f}'
        return f'{v:.{digits}g}'
    return str(v)


def pct(v: float | None, digits: int = 2) -> str:
    """A relative change (0.05 -> ``+5.00 %``) as a signed percentage; ``-`` when missing or not finite."""
    if v is None or not math.isfinite(v):
        return '-'
    if v != 0.0 and abs(100.0 * v) < 0.5 * 10.0**-digits:
        return f'{100.0 * v:+.1e} %'
    return f'{100.0 * v:+.{digits}f} %'
