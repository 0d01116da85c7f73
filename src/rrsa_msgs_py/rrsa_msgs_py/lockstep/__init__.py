"""The node layer shared by every graph node: parameters from the core dataclasses, raw lockstep I/O,
the spin loops and the process's lifetime.

The modules, bottom to top (each imports only those below it):

* :mod:`.safepoint`: a stop signal takes effect between two messages of the wait-set loop;
* :mod:`.parameters`: ROS descriptors of the core dataclass fields, :class:`SectionNode` (parameter
  sections validated by their dataclass, changes pending until the node's next step);
* :mod:`.interfaces`: the loop's in-memory interfaces (:class:`Frame`: a float slot per field of every
  loop topic), which each node's step reads and writes, in its own process or in the composed loop;
* :mod:`.node`: :class:`LockstepNode` (raw loop I/O, start gate, refused input, diagnostics, the
  watchdog that names the node that stopped) and :class:`NodeExit`;
* :mod:`.spin`: :func:`spin_nodes` (the wait-set loop and its slow path, or the events executor);
* :mod:`.loop`: the composed process's controller-manager loop (:class:`~.loop.ControlLoop`: one
  thread steps every node; topics off the loop, :class:`~.loop.RealtimeTopic`), imported by the
  composed executable only (``rrsa_msgs_py.lockstep.loop``); :mod:`.ring`: the step ring it writes;
* :mod:`.lifetime`: :func:`run_node` / :func:`run_nodes` (every node's ``main()``), stop signals,
  :class:`ParentWatch`, loop priority and timer slack, the drain after a fault.

``from rrsa_msgs_py.lockstep import X`` gives every public name of these modules.
"""

from __future__ import annotations

from .interfaces import PROCESS, SCHEDULE, Frame, ProcessInterfaces, schedule_rank
from .lifetime import (
    EXE_NAME,
    LOOP_NICE,
    PARENT_PID_ENV,
    PARENT_WATCH_S,
    REPEAT_SIGNAL_S,
    TERMINATING,
    TIMER_SLACK_NS,
    ParentWatch,
    lower_loop_priority,
    run_node,
    run_nodes,
    set_parent_death_signal,
    set_timer_slack,
)
from .node import (
    AHEAD_WINDOW,
    BACKPRESSURE_WATCHDOGS,
    DIAG_PERIOD_S,
    DONE_FLUSH_S,
    DONE_LINGER_S,
    STALL_REPORT_FRACTION,
    START_SETTLE_S,
    START_WAIT_REPORT_S,
    UNKNOWN_NODE_NAME,
    WAITING_KEY,
    LockstepNode,
    NodeExit,
)
from .parameters import SectionNode, descriptor
from .spin import (
    CLOCK_POLLS,
    DESTROYED,
    SLOW_PERIOD_S,
    SLOW_TAKES,
    ExecutorError,
    executor_kind,
    spin_lockstep,
    spin_nodes,
)

__all__ = [
    'PROCESS',
    'Frame',
    'ProcessInterfaces',
    'schedule_rank',
    'AHEAD_WINDOW',
    'BACKPRESSURE_WATCHDOGS',
    'CLOCK_POLLS',
    'DESTROYED',
    'DIAG_PERIOD_S',
    'DONE_FLUSH_S',
    'DONE_LINGER_S',
    'EXE_NAME',
    'LOOP_NICE',
    'PARENT_PID_ENV',
    'PARENT_WATCH_S',
    'REPEAT_SIGNAL_S',
    'SCHEDULE',
    'SLOW_PERIOD_S',
    'SLOW_TAKES',
    'STALL_REPORT_FRACTION',
    'START_SETTLE_S',
    'START_WAIT_REPORT_S',
    'TERMINATING',
    'TIMER_SLACK_NS',
    'UNKNOWN_NODE_NAME',
    'WAITING_KEY',
    'ExecutorError',
    'LockstepNode',
    'NodeExit',
    'ParentWatch',
    'SectionNode',
    'descriptor',
    'executor_kind',
    'lower_loop_priority',
    'run_node',
    'run_nodes',
    'set_parent_death_signal',
    'set_timer_slack',
    'spin_lockstep',
    'spin_nodes',
]
