"""A run's output folder (``--out``): claimed for one run, recognised by its marker, never guessed.

* :func:`claim_out` creates the folder if needed and locks it for the whole run (:data:`OUT_LOCK`,
  ``flock``; the lock file holds the pid): a second run on the same folder is refused while the
  first runs. It then writes the run's marker, :data:`RUN_MARKER` (``run.json``: the rrsa_hil
  version, the command line, the start time in UTC, the pid).
* The folder must be new or empty. ``--force`` replaces a folder only when it is a previous run's
  output: it holds the marker and nothing a run does not write (:func:`foreign_entries`, the names
  of :data:`TOP_FILES`, :data:`TOP_DIRS` and :data:`LOG_FILES`). Anything else is refused in one
  line naming a foreign file, and nothing is deleted.
* :func:`unique_out`: the default folder ``runs/<scenario>-<time>``, with ``-2``, ``-3``, ... when taken.
"""

from __future__ import annotations

import fcntl
import importlib.metadata
import json
import os
import shutil
import sys
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

from rrsa_hil.analysis.plots import PLOTS
from rrsa_hil.bag.runfiles import BAG_DIR, LOGS_DIR, PARAMS_FILE, RESERVE_FILE, STATS_FILE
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


#: Folders of a run's output: the bag, the original of a repaired bag (``bag.partial``), the logs.
TOP_DIRS = frozenset({BAG_DIR, f'{BAG_DIR}.partial', LOGS_DIR})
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


def foreign_entries(out: Path) -> list[str]:
    """Paths in ``out`` (relative, sorted) that a run does not write there: a file or folder whose name
    is none of a run's, a folder where a run writes a file or the reverse, anything in ``logs/`` but a
    run's files. The bag folders' contents are rosbag2's (not looked into)."""
    foreign: list[str] = []
    for e in sorted(out.iterdir()):
        is_dir = e.is_dir() and not e.is_symlink()
        if e.name in TOP_DIRS and is_dir:
            if e.name == LOGS_DIR:
                foreign += [
                    f'{LOGS_DIR}/{f.name}'
                    for f in sorted(e.iterdir())
                    if f.name not in LOG_FILES or f.is_symlink() or not f.is_file()
                ]
        elif not (e.name in TOP_FILES and not is_dir and not e.is_symlink()):
            foreign.append(e.name + ('/' if is_dir else ''))
    return foreign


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
    try:
        version = importlib.metadata.version('rrsa_hil')
    except importlib.metadata.PackageNotFoundError:  # a source tree that was never installed
        version = 'unknown'
    return {
        'rrsa_hil': version,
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
        for e in entries:
            if e.is_dir() and not e.is_symlink():
                shutil.rmtree(e)
            else:
                e.unlink()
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
