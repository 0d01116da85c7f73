"""A run's output folder (``--out``): claimed for one run, recognised by its marker, never guessed.

* :func:`claim_out` creates the folder if needed and locks it for the whole run (:data:`OUT_LOCK`,
  ``flock``; the lock file holds the pid): a second run on the same folder is refused while the
  first runs. It then writes the run's marker, :data:`RUN_MARKER` (``run.json``: the rrsa_hil
  version, the command line, the start time in UTC, the pid).
* The folder must be new or empty. ``--force`` replaces a folder only when it is a previous run's
  output: it holds the marker and nothing a run does not write, at any depth (:func:`scan_run`: the
  names of :data:`TOP_FILES`, :data:`TOP_DIRS` (the bag and each original a repair kept) and
  :data:`LOG_FILES`, and in each bag folder the files the bag writer writes,
  :func:`rrsa_hil.bag.runfiles.is_bag_file`; no other folder anywhere, no symlink). Anything else is
  refused in one line naming the first foreign path and how many more, and nothing is deleted. The
  replace then deletes exactly the files it checked and removes their folders only once empty: a
  file that appeared meanwhile is kept (and named).
* :func:`unique_out`: the default folder ``runs/<scenario>-<time>``, with ``-2``, ``-3``, ... when taken.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

from rrsa_hil import version
from rrsa_hil.analysis.plots import PLOTS
from rrsa_hil.bag.runfiles import BAG_DIR, LOGS_DIR, PARAMS_FILE, RESERVE_FILE, STATS_FILE, is_bag_file, is_kept_original
from rrsa_hil.errors import HilError
from rrsa_hil.graph.fastdds import PROFILE_FILE
from rrsa_hil.graph.plan import COMPOSED, GRAPH_NODES, LIVE_VIEW, LIVE_VIEW_PARAMS
from rrsa_hil.output import make_dir
from rrsa_msgs_py.pacing import STEP_TIMES_FILE

#: Lock file of a run inside its output folder (holds the pid of the run that has it).
OUT_LOCK = '.rrsa-run.lock'
#: The marker every run writes into its output folder when it claims it: what makes it a run folder.
RUN_MARKER = 'run.json'


def _tmp(name: str) -> str:
    """The temporary file an atomic write of ``name`` goes through (``write_atomic``, the recorder's stats)."""
    return f'.{name}.tmp'


#: Folders of a run's output: the bag, the logs (and each original a repair kept: ``bag.partial``,
#: ``bag.partial.2``, ..., :func:`rrsa_hil.bag.runfiles.is_kept_original`).
TOP_DIRS = frozenset({BAG_DIR, LOGS_DIR})
#: Files at the top of a run's output: marker, lock, parameters (and their temporary files), the summary plots.
TOP_FILES = frozenset(
    {RUN_MARKER, OUT_LOCK, PARAMS_FILE, _tmp(RUN_MARKER), _tmp(PARAMS_FILE), *(f'{name}.png' for name in PLOTS)}
)
#: Files of a run's logs folder: each process's log, the live view's parameters, the Fast DDS profile,
#: the recorder's progress (and its temporary file), its disk reserve and its step times.
LOG_FILES = frozenset(
    {
        *(f'{name}.log' for name in (*GRAPH_NODES, COMPOSED, LIVE_VIEW)),
        LIVE_VIEW_PARAMS,
        _tmp(LIVE_VIEW_PARAMS),
        PROFILE_FILE,
        STATS_FILE.name,
        f'{STATS_FILE.name}.tmp',
        RESERVE_FILE.name,
        STEP_TIMES_FILE,
    }
)


class OutDirError(HilError):
    """The output folder cannot be used: not empty, in use by another run, not writable, not a run's."""


def _names(entries: Sequence[Path], most: int = 4) -> str:
    names = sorted(e.name for e in entries)
    return ', '.join(names[:most]) + (f' and {len(names) - most} more' if len(names) > most else '')


@dataclass
class RunTree:
    """What :func:`scan_run` found in a folder: the files and folders a run writes there (``files``,
    ``dirs``: paths, folders deepest first) and everything else (``foreign``: relative paths, sorted,
    a folder with a trailing ``/``)."""

    files: list[Path] = field(default_factory=list)
    dirs: list[Path] = field(default_factory=list)
    foreign: list[str] = field(default_factory=list)


def _is_dir(p: Path) -> bool:
    return p.is_dir() and not p.is_symlink()


def _is_file(p: Path) -> bool:
    return p.is_file() and not p.is_symlink()


def scan_run(out: Path, skip: frozenset[str] = frozenset()) -> RunTree:
    """The whole tree of ``out`` against what a run writes there (every folder, at every depth).

    A run writes, at the top, the files of :data:`TOP_FILES` and the folders of :data:`TOP_DIRS` and
    the kept originals of a repaired bag; in ``logs/`` the files of :data:`LOG_FILES`; in each bag
    folder the files of :func:`rrsa_hil.bag.runfiles.is_bag_file`; no other folder, nowhere a symlink.
    A file where a run writes a folder (or the reverse) is foreign; a foreign folder is named as one
    (not looked into). ``skip``: top-level names left out (the lock, held by the caller)."""
    tree = RunTree()
    for e in sorted(out.iterdir()):
        if e.name in skip:
            continue
        if e.name == LOGS_DIR and _is_dir(e):
            _scan_dir(e, f'{LOGS_DIR}/', lambda name: name in LOG_FILES, tree)
        elif (e.name == BAG_DIR or is_kept_original(e.name)) and _is_dir(e):
            _scan_dir(e, f'{e.name}/', is_bag_file, tree)
        elif e.name in TOP_FILES and _is_file(e):
            tree.files.append(e)
        else:
            tree.foreign.append(e.name + ('/' if _is_dir(e) else ''))
    tree.foreign.sort()
    return tree


def _scan_dir(folder: Path, prefix: str, ours: Callable[[str], bool], tree: RunTree) -> None:
    """The files of one of a run's folders (no sub-folder of its own): ``ours`` tells a run's file by name."""
    for f in sorted(folder.iterdir()):
        if _is_file(f) and ours(f.name):
            tree.files.append(f)
        else:
            tree.foreign.append(prefix + f.name + ('/' if _is_dir(f) else ''))
    tree.dirs.append(folder)


def foreign_entries(out: Path) -> list[str]:
    """Paths under ``out`` (relative, sorted; a folder with a trailing ``/``) that a run does not write
    there, at any depth (:func:`scan_run`)."""
    return scan_run(out, frozenset({OUT_LOCK})).foreign


def read_marker(out: Path) -> dict[str, Any] | None:
    """The run marker of ``out`` (:data:`RUN_MARKER`), None when there is none or it is not one."""
    try:
        marker = json.loads((out / RUN_MARKER).read_text())
    except (OSError, ValueError):
        return None
    return marker if isinstance(marker, dict) and 'rrsa_hil' in marker and 'pid' in marker else None


def record_domain(out: Path, domain: int) -> None:
    """Add the run's ROS domain to its marker (``ros_domain``), atomically: ``rrsa param --run OUT``
    reads it there. Nothing when ``out`` has no marker of this process's run."""
    marker = read_marker(out)
    if marker is None or marker.get('pid') != os.getpid():
        return
    marker['ros_domain'] = int(domain)
    tmp = out / _tmp(RUN_MARKER)
    tmp.write_text(json.dumps(marker, indent=1) + '\n')
    os.replace(tmp, out / RUN_MARKER)


def run_marker(command: Sequence[str] | None = None) -> dict[str, Any]:
    """The marker of a run started now by this process (``command``: its command line, default this
    interpreter's own, ``sys.orig_argv``)."""
    return {
        'rrsa_hil': version(),
        'command': list(sys.orig_argv if command is None else command),
        'started_utc': datetime.now(UTC).isoformat(timespec='seconds'),
        'pid': os.getpid(),
    }


def _check_replaceable(out: Path, entries: Sequence[Path], force: bool) -> None:
    """Refuse (:class:`OutDirError`) a non-empty ``out``: always without ``force``; with it, unless ``out``
    is a previous run's output (its marker, nothing foreign)."""
    if not entries:
        return
    if not force:
        msg = (
            f'--out {out} is not empty ({_names(entries)}): a run never overwrites another; choose another --out or pass --force'
        )
        raise OutDirError(msg)
    if read_marker(out) is None:
        msg = (
            f'--out {out} is not a run folder (no {RUN_MARKER} of a run, it holds {_names(entries)}): '
            '--force replaces only the output of a previous run; nothing was deleted'
        )
        raise OutDirError(msg)
    foreign = foreign_entries(out)
    if foreign:
        more = f' and {len(foreign) - 1} more' if len(foreign) > 1 else ''
        msg = (
            f'--out {out} holds {foreign[0]}{more}, which a run does not write: --force replaces only the '
            'output of a previous run; nothing was deleted'
        )
        raise OutDirError(msg)


def _replace(out: Path) -> None:
    """Delete a previous run's output in ``out`` (checked by :func:`_check_replaceable`, lock held): exactly
    the files of a run found now, then their folders once empty. Anything that appeared since the check
    is kept and refused (:class:`OutDirError`, naming it): never a file that was not checked."""
    tree = scan_run(out, frozenset({OUT_LOCK}))
    if tree.foreign:  # appeared between the check and now
        msg = f'--out {out}: {tree.foreign[0]} appeared while it was checked; it was kept, and so was the previous run'
        raise OutDirError(msg)
    for f in tree.files:
        f.unlink(missing_ok=True)
    for d in tree.dirs:
        try:
            d.rmdir()
        except OSError as exc:
            if exc.errno != errno.ENOTEMPTY:
                raise
            left = sorted(p.name for p in d.iterdir())
            msg = (
                f'--out {out}: {d.relative_to(out)}/{left[0] if left else ""} appeared while the previous run was '
                'deleted; it was kept'
            )
            raise OutDirError(msg) from None


def claim_out(out: Path, force: bool = False, command: Sequence[str] | None = None) -> IO[str]:
    """Create ``out`` if needed, lock it for one run and write its marker (``command``: see
    :func:`run_marker`); the open lock file (close it to release).

    Refused (:class:`OutDirError`, one sentence): another run holds the lock; ``out`` is not
    empty and ``force`` is not set; ``force`` is set but ``out`` is not a previous run's output
    (:func:`_check_replaceable`: ``--force`` never empties an arbitrary folder); ``out`` cannot be
    created or written (read-only, a file, a path through a file). With ``force`` a previous run's
    output is deleted once the lock is held. A refused folder is left as it was.
    """
    make_dir(out, '--out', OutDirError)
    new_lock = not (out / OUT_LOCK).exists()
    try:
        fh = open(out / OUT_LOCK, 'a+')  # noqa: SIM115 - returned open: it holds the lock
    except OSError as exc:
        msg = f'--out {out} is not writable: {exc.strerror or exc}'
        raise OutDirError(msg) from None
    locked = False
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            locked = True
        except OSError:
            fh.seek(0)
            holder = fh.read().strip()
            msg = f'--out {out} is in use by another run' + (f' (pid {holder})' if holder.isdigit() else '')
            raise OutDirError(msg) from None
        entries = [e for e in out.iterdir() if e.name != OUT_LOCK]
        _check_replaceable(out, entries, force)
        if entries:
            _replace(out)
        fh.seek(0)
        fh.truncate()
        fh.write(f'{os.getpid()}\n')
        fh.flush()
        tmp = out / _tmp(RUN_MARKER)
        tmp.write_text(json.dumps(run_marker(command), indent=1) + '\n')
        os.replace(tmp, out / RUN_MARKER)
    except OutDirError:
        if new_lock and locked:  # a refused folder is left as it was (our lock file removed while we hold it)
            (out / OUT_LOCK).unlink(missing_ok=True)
        fh.close()
        raise
    except OSError as exc:
        fh.close()
        msg = f'--out {out} is not writable: {exc.strerror or exc}'
        raise OutDirError(msg) from None
    return fh


def unique_out(base: Path) -> Path:
    """``base``, or ``base-2``, ``base-3``, ... : the first that did not exist, created here (atomically:
    two runs started in the same second get two folders)."""
    try:
        base.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        msg = f'{base.parent} cannot be created: {exc.strerror or exc}'
        raise OutDirError(msg) from None
    for i in range(1, 1000):
        path = base if i == 1 else base.with_name(f'{base.name}-{i}')
        try:
            path.mkdir()
        except FileExistsError:
            continue
        except OSError as exc:
            msg = f'{path} cannot be created: {exc.strerror or exc}'
            raise OutDirError(msg) from None
        return path
    msg = f'no free output folder name for {base}'
    raise OutDirError(msg)
