"""Where a run keeps its files, relative to its output folder (``run_graph.sh --out``).

One home for the names both sides use: the launcher (:mod:`rrsa_hil.graph`), which hands the
recorder these paths as parameters and reads the progress back, and the recorder node
(:mod:`rrsa_hil.nodes.recorder`), which writes them; tests and tools read them too. Standard
library only: importing it starts no ROS and no numpy.
"""

from __future__ import annotations

import re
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

#: Suffix of the original a repair keeps beside the bag it rebuilt (``bag.partial``, then ``bag.partial.2``, ...).
PARTIAL_SUFFIX = '.partial'
#: The run's parameters as the bag holds them (copied in atomically: through :data:`BAG_PARAMS_TMP`).
BAG_PARAMS = 'rrsa_params.yaml'
BAG_PARAMS_TMP = f'.{BAG_PARAMS}.tmp'
#: rosbag2's metadata file of a bag folder.
METADATA = 'metadata.yaml'


def kept_original(bag: Path, n: int) -> Path:
    """The ``n``-th name (1, 2, ...) for the original of a repaired ``bag``: ``bag.partial``, ``bag.partial.2``, ..."""
    return bag.with_name(f'{bag.name}{PARTIAL_SUFFIX}' + (f'.{n}' if n > 1 else ''))


def is_kept_original(name: str, bag_name: str = BAG_DIR) -> bool:
    """True for the name of a repair's kept original of the bag ``bag_name`` (see :func:`kept_original`)."""
    return re.fullmatch(rf'{re.escape(bag_name + PARTIAL_SUFFIX)}(\.([2-9]|[1-9][0-9]+))?', name) is not None


def is_bag_file(name: str, bag_name: str = BAG_DIR) -> bool:
    """True for the name of a file that the project's bag writer (rosbags) and a run put into the bag
    folder ``bag_name`` (its kept originals too): rosbag2's metadata, the storage files
    (rosbags' ``<bag>.mcap`` / ``<bag>.db3``, rosbag2's split files ``<bag>_<n>.mcap``, sqlite3's journal
    files), the run's parameters and their temporary file."""
    if name in (METADATA, BAG_PARAMS, BAG_PARAMS_TMP):
        return True
    return re.fullmatch(rf'{re.escape(bag_name)}(_[0-9]+)?\.(mcap|db3(-journal|-wal|-shm)?)', name) is not None
