"""Process exit codes of every node, the run script, the recorder and the bag player.

One table, so that the launcher's explanation of a node's end and the code the node leaves
with cannot drift apart. Pure standard library (the launcher imports it without rclpy).
"""

from __future__ import annotations

import enum


class ExitCode(enum.IntEnum):
    """Why a process of the graph ended."""

    #: The run completed.
    OK = 0
    #: A run or a replay did not complete (a node failed, messages were not delivered).
    FAILED = 1
    #: Bad input: a parameter, a scenario file, an option (one line on stderr says which).
    USAGE = 2
    #: The recorder saw no progress (a stalled loop, or a run that never started).
    STALLED = 3
    #: An interlock of the bench tripped: current saturation, load-cell force, tracking error or a non-finite value.
    TRIPPED = 4
    #: A node's watchdog stopped it: an input did not arrive in time.
    WATCHDOG = 5
    #: The recorder could not write its bag: the disk is full (ENOSPC, EDQUOT). The bag is kept up to
    #: its last checkpoint; the run script repairs it.
    DISK_FULL = 6
    #: Ctrl-C (128 + SIGINT, as a shell reports it).
    INTERRUPTED = 130


#: What the launcher says of a node that ended with a code (negative: killed by that signal).
_VERBS: dict[int, str] = {
    ExitCode.STALLED: 'stopped: the run stalled',
    ExitCode.TRIPPED: 'tripped',
    ExitCode.WATCHDOG: 'stopped by its watchdog',
    ExitCode.DISK_FULL: 'stopped: the disk is full',
    -9: 'was killed (SIGKILL)',
    -15: 'was terminated',
}


#: The node codes the run script passes on as its own; every other failure of a node is FAILED (1).
RUN_SCRIPT_PASSES: tuple[int, ...] = (ExitCode.TRIPPED, ExitCode.DISK_FULL)


def run_script_code(node_code: int) -> int:
    """The run script's exit code when a node (or the recorder) ending with ``node_code`` ends the
    run: 0 for a complete run, a trip (4) and a full disk (6) as they are, anything else 1. An
    interrupted run script exits 130 whatever its nodes did (that is decided before any node ends)."""
    if node_code == ExitCode.OK or node_code in RUN_SCRIPT_PASSES:
        return int(node_code)
    return int(ExitCode.FAILED)


def describe(code: int) -> str:
    """The verb phrase of a node's end: ``'tripped'``, ``'died (exit code 7)'``, ..."""
    return _VERBS.get(code, f'died (exit code {code})')
