"""QoS profiles of the contract as plain data; rclpy and rosbags profiles are built from them.

* ``QOS_LOOP`` (every per-step topic, /clock included): reliable, **keep_all**, volatile.
  In lockstep a loop subscriber in the chain is never more than one step behind, so any depth
  >= 1 would do for it, but the recorder (and ``ros2 bag record``, ``topic echo``) is *not*
  gated by the loop and may lag. Measured with Fast DDS (rmw_fastrtps_cpp, Jazzy wheels): a
  keep_last(10) pair with a subscriber that does not take for 3 s silently delivers only the
  last 10 of 20000 messages; keep_all delivers all of them and, when the writer's history is
  full (10000 unacknowledged samples), ``publish`` raises ``RCLError`` instead of dropping. So
  keep_all turns "recorder too slow" into a loud error instead of a hole in the bag. Reliable +
  keep_all publishers are compatible with every subscriber (rclpy's /clock TimeSource asks
  best-effort depth 1: still matches).
* ``QOS_LATCHED`` (/bench/damping): reliable, transient_local, keep_last(1000): a late
  subscriber (recorder started after the plant) still gets the initial value and the history
  of changes.
* ``QOS_DIAGNOSTICS``: reliable, transient_local, keep_last(100). A transient_local publisher
  also matches volatile subscribers (diagnostic_aggregator, ``topic echo``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile as plain data; :meth:`to_rclpy` / :meth:`to_rosbags` build the real ones."""

    name: str
    reliability: str = 'reliable'  # 'reliable' | 'best_effort'
    history: str = 'keep_all'  # 'keep_all' | 'keep_last'
    depth: int = 1  # used by keep_last (keep_all ignores it)
    durability: str = 'volatile'  # 'volatile' | 'transient_local'

    def to_rclpy(self) -> Any:
        """``rclpy.qos.QoSProfile`` of this spec."""
        # lazy: the contract is importable without rclpy (bag tools, rrsa --help)
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        return QoSProfile(
            history=HistoryPolicy.KEEP_ALL if self.history == 'keep_all' else HistoryPolicy.KEEP_LAST,
            depth=self.depth,
            reliability=(ReliabilityPolicy.RELIABLE if self.reliability == 'reliable' else ReliabilityPolicy.BEST_EFFORT),
            durability=(DurabilityPolicy.TRANSIENT_LOCAL if self.durability == 'transient_local' else DurabilityPolicy.VOLATILE),
        )

    def to_rosbags(self) -> Any:
        """``rosbags.interfaces.Qos`` (offered_qos_profiles of a bag's topic metadata)."""
        # lazy: rosbags is needed by the bag tools only, not by the nodes
        from rosbags.interfaces import (
            Qos,
            QosDurability,
            QosHistory,
            QosLiveliness,
            QosReliability,
            QosTime,
        )

        zero = QosTime(0, 0)
        return Qos(
            history=QosHistory.KEEP_ALL if self.history == 'keep_all' else QosHistory.KEEP_LAST,
            depth=0 if self.history == 'keep_all' else self.depth,
            reliability=QosReliability.RELIABLE if self.reliability == 'reliable' else QosReliability.BEST_EFFORT,
            durability=(QosDurability.TRANSIENT_LOCAL if self.durability == 'transient_local' else QosDurability.VOLATILE),
            deadline=zero,
            lifespan=zero,
            liveliness=QosLiveliness.AUTOMATIC,
            liveliness_lease_duration=zero,
            avoid_ros_namespace_conventions=False,
        )


QOS_LOOP = QosSpec('loop', 'reliable', 'keep_all', 1, 'volatile')
QOS_CLOCK = QosSpec('clock', 'reliable', 'keep_all', 1, 'volatile')
QOS_LATCHED = QosSpec('latched', 'reliable', 'keep_last', 1000, 'transient_local')
QOS_DIAGNOSTICS = QosSpec('diagnostics', 'reliable', 'keep_last', 100, 'transient_local')
#: rclpy's own /parameter_events profile (qos_profile_parameter_events).
QOS_PARAMETER_EVENTS = QosSpec('parameter_events', 'reliable', 'keep_last', 1000, 'volatile')

QOS_SPECS: dict[str, QosSpec] = {q.name: q for q in (QOS_LOOP, QOS_CLOCK, QOS_LATCHED, QOS_DIAGNOSTICS, QOS_PARAMETER_EVENTS)}

_rclpy_qos_cache: dict[str, Any] = {}


def qos_profile(spec: str | QosSpec) -> Any:
    """rclpy QoSProfile for a spec or spec name ('loop', 'latched', ...), cached."""
    if isinstance(spec, str):
        spec = QOS_SPECS[spec]
    prof = _rclpy_qos_cache.get(spec.name)
    if prof is None:
        prof = _rclpy_qos_cache[spec.name] = spec.to_rclpy()
    return prof
