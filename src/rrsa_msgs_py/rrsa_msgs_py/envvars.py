"""The environment variables the launcher and the nodes share, in one rclpy-free module.

The launcher (``rrsa_hil.graph``) sets them; the node processes (``rrsa_msgs_py.lockstep``) read
them. Both import the names from here, so the two sides cannot drift apart.
"""

from __future__ import annotations

#: The launcher's pid: a node whose launcher is gone (or whose pid was reused) stops on its own.
LAUNCHER_PID_ENV = 'RRSA_LAUNCHER_PID'

#: How the lockstep nodes are spun (one of :data:`EXECUTORS`; empty: ``waitset``).
EXECUTOR_ENV = 'RRSA_EXECUTOR'

#: The spin loops a node process can run.
EXECUTORS = ('waitset', 'events')

#: ``0`` turns off the wait-set loop's bounded sweep (a measuring aid).
SWEEP_ENV = 'RRSA_WAITSET_SWEEP'

#: Nice increment of the loop threads (default ``rrsa_msgs_py.lockstep.LOOP_NICE``).
LOOP_NICE_ENV = 'RRSA_LOOP_NICE'

#: ``1``: every node process writes its per-step CPU profile (``rrsa_msgs_py.profiling``).
PROFILE_ENV = 'RRSA_PROFILE'

#: Set (non-empty): start nodes with ``python -m``/console scripts even where ``ros2`` is on PATH.
NO_ROS2CLI_ENV = 'RRSA_NO_ROS2CLI'

#: ``1`` (the launcher's ``--rt``): a paced loop thread asks for SCHED_FIFO, one core and locked
#: memory (``rrsa_msgs_py.lockstep.realtime``); refused measures are one stderr line each.
RT_ENV = 'RRSA_RT'

#: ``0``: a paced loop leaves the garbage collector automatic (a measuring aid; default: collections
#: only in the loop's slack, ``rrsa_msgs_py.lockstep.realtime``).
LOOP_GC_ENV = 'RRSA_LOOP_GC'

#: ``1``: a node whose launcher is gone is killed at once (SIGKILL from the kernel and the parent
#: watch) instead of stopping as on SIGTERM: for runs whose output nobody keeps (the benchmark's,
#: in a temporary folder), so that nothing of a killed benchmark outlives it by more than a moment.
ORPHAN_KILL_ENV = 'RRSA_ORPHAN_KILL'
