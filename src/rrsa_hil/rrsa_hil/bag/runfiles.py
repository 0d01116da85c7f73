"""Where a run keeps its files, relative to its output folder (``run_graph.sh --out``).

One home for the names both sides use: the launcher (:mod:`rrsa_hil.graph`), which hands the
recorder these paths as parameters and reads the progress back, and the recorder node
(:mod:`rrsa_hil.nodes.recorder`), which writes them; tests and tools read them too. Standard
library only: importing it starts no ROS and no numpy.
"""

from __future__ import annotations

from pathlib import Path

#: The run's bag (a rosbag2 folder).
BAG_DIR = 'bag'
#: The run's node parameters (``node: {ros__parameters: ...}``), also copied into the bag.
PARAMS_FILE = 'params.yaml'
#: Node logs, the recorder's progress and the other files of the run that are not its result.
LOGS_DIR = 'logs'
#: The recorder's progress file (rewritten every 0.5 s: steps, messages; at the end its step rate and timing).
STATS_FILE = Path(LOGS_DIR) / 'recorder_stats.json'
#: The recorder's disk reserve, freed on a full disk for its last line and the repair.
RESERVE_FILE = Path(LOGS_DIR) / 'recorder.reserve'
