"""The Fast DDS profile of a run's processes (writer heartbeat 50 ms, participant announcement 100 ms).

Fast DDS's writers send a heartbeat every 3 s. When the recorder falls behind (seven
processes on two cores) samples on their way to it are dropped and re-sent after the next
heartbeat; with 3 s, the writers of a node that crashed are gone before that repair and the
bag misses steps the loop did run. With 50 ms the repair comes in time.

Participants announce themselves every 100 ms instead of 3 s (``leaseAnnouncement``; the lease stays
20 s): a new process (``ros2 node list``, ``ros2 topic echo``: a fresh node spun 0.5 s) that misses
the first exchange with a busy graph otherwise waits up to 3 s for the next announcement, and
lists 0 to 5 of the six nodes (test/hil/graph/test_tools_discovery.py).
"""

from __future__ import annotations

from collections.abc import MutableMapping
from pathlib import Path

#: Fast DDS profile the run's processes get unless the environment names one.
FASTDDS_XML = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="rrsa_run_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseAnnouncement><sec>0</sec><nanosec>100000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="rrsa_run_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
"""
#: Environment variables naming a Fast DDS profile file (current and legacy name).
PROFILE_VARS = ('FASTDDS_DEFAULT_PROFILES_FILE', 'FASTRTPS_DEFAULT_PROFILES_FILE')
#: The profile's file name in the run's logs folder.
PROFILE_FILE = 'fastdds.xml'
#: RMW implementations that read :data:`PROFILE_VARS`.
FASTDDS_RMWS = ('rmw_fastrtps_cpp', 'rmw_fastrtps_dynamic_cpp')


def fastdds_profile(env: MutableMapping[str, str], folder: Path) -> Path | None:
    """Write :data:`FASTDDS_XML` into ``folder`` and point ``env`` at it, unless ``env`` names a
    profile already or selects another RMW; the path written, or None."""
    if any(env.get(v) for v in PROFILE_VARS) or env.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') not in FASTDDS_RMWS:
        return None
    path = folder / PROFILE_FILE
    path.write_text(FASTDDS_XML)
    for v in PROFILE_VARS:
        env[v] = str(path)
    return path
