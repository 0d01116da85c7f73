"""Interface contract of the RRSA HIL node graph: time base, names, QoS, topics, CDR layouts, readers, builders.

Every node imports it, the bag tools too: ``from rrsa_msgs_py import contract as C``. It is
importable **without rclpy** (standard library only at import time); only the builders of rclpy
message objects and :func:`qos_profile` load ROS on first use. The modules, bottom to top:

* :mod:`rrsa_msgs_py.timebase` (re-exported here): STEP_HZ = 4000, STEP_NS, DT and exact
  step <-> stamp arithmetic; ROS-free, so the physics cores import it directly;
* :mod:`.names`: node names and their packages, graph modes, joints, frame ids;
* :mod:`.qos`: QosSpec (plain data) and the rclpy / rosbags profiles built from it;
* :mod:`.builders`: rclpy message objects (tests, tools, diagnostics), ROS imported on first use;
* :mod:`.topics`: the topic table (TopicSpec: type, publishers, subscribers, units, QoS, modes);
* :mod:`.layouts`: fixed CDR layouts of the per-step topics with named fields (:data:`CODECS`);
* :mod:`.readers`: duck-typed readers of rclpy and rosbags messages;
* :mod:`.stall`: which node stopped a stalled loop (a waiting node's missing input, followed
  through the topic table's publishers).

Simulated time
--------------
The graph runs in 4 kHz lockstep. Step ``k`` (``k >= 0``) is stamped exactly ``k / 4000`` s,
built from integer nanoseconds ``k * 250_000`` (never from a float): ``stamp_of_step`` and
``step_of_stamp`` are exact inverses, and ``step_of_stamp`` refuses a stamp that is not on the
4 kHz grid.

Topic table (standard messages only)
------------------------------------
The field names are those of :data:`CODECS` (``CODECS[topic].encode(k, name=value)``); a slot
without a contract name keeps its slot name (``fy``, ``effort_rrsa``, ``z``) and is 0.0.

=============================  ==================================  =====================================
topic                          type                                fields, units
=============================  ==================================  =====================================
/clock                         rosgraph_msgs/msg/Clock             clock = k/4000 s
/road/profile                  sensor_msgs/msg/JointState          joint 'road': zr m, vr m/s, effort 0
/rrsa/reference                sensor_msgs/msg/JointState          joint 'rrsa': theta_ref rad, omega_ref
                                                                   rad/s, effort 0; joint 'sprung': zs m,
                                                                   vs m/s, effort 0
/rrsa/measured                 sensor_msgs/msg/JointState          joint 'rrsa': theta_out rad, omega_out
                                                                   rad/s, torque N m
/bench/load_cell               geometry_msgs/msg/WrenchStamped     frame 'load_cell', force.x load_cell N
/quarter_car/damper_force      geometry_msgs/msg/WrenchStamped     frame 'suspension', force.z force N
                                                                   (on the sprung mass, + up)
/quarter_car/state             trajectory_msgs/msg/JointTrajectory joints ['sprung','unsprung','tyre'],
                                                                   one point: zs zu zr m, vs vu vr m/s,
                                                                   acc_s acc_u m/s^2, tyre_force N
/kollmorgen/current            geometry_msgs/msg/Vector3Stamped    x current (saturated) A, y
                                                                   current_request (unsaturated) A,
                                                                   z target rad
/rrsa/current                  geometry_msgs/msg/Vector3Stamped    x current A
/power/mech                    geometry_msgs/msg/Vector3Stamped    x power W, y energy since step 0 J
/power/elec                    geometry_msgs/msg/Vector3Stamped    x power W, y energy J
/power/loss                    geometry_msgs/msg/Vector3Stamped    x power W, y energy J
/bench/damping                 geometry_msgs/msg/Vector3Stamped    stamp = step it takes effect,
                                                                   x damping Ns/m, y step (that step),
                                                                   z previous damping Ns/m
/diagnostics                   diagnostic_msgs/msg/DiagnosticArray status, parameter changes
/parameter_events              rcl_interfaces/msg/ParameterEvent   rclpy's own (record it)
=============================  ==================================  =====================================

Why these types
---------------
* **JointState** for the RRSA rotation (issue requirement): angle/speed/torque are exactly a
  revolute joint's position/velocity/effort, in REP 103 units. The **road** is published as a
  *prismatic* joint ``road`` for the same reason: JointState's prismatic convention is
  position m / velocity m/s, so height and its rate travel in one message with no ad-hoc axis
  convention (a ``PointStamped`` has no velocity; a ``Vector3Stamped`` would need "x means
  height, y means velocity"). ``effort`` is ``[0.0]``: JointState allows an empty array, but
  ``rclpy.serialization.serialize_message`` returns an over-long buffer (uninitialised tail
  bytes) for messages with empty sequences, which rosbags 0.11.9 refuses ("CDR message size
  mismatch"); wire bytes of a raw subscription are exact, but the contract keeps every array
  filled so that both paths read everywhere.
* **WrenchStamped** for forces (issue requirement); the frame names the sensor/where it acts,
  the axis is fixed here: load cell along its own axis (x), damper force vertical (z, + up).
* **Vector3Stamped** for currents and powers: it is the smallest *stamped* standard message
  with **float64** payload. ``sensor_msgs/BatteryState`` has a current field but it is float32
  (would break the 1e-9 relative equality with the in-process engine) and a dozen irrelevant
  fields; ``sensor_msgs/Temperature``-style scalars would be misleading; std_msgs has no stamped
  scalar. The two spare components carry useful companions (unsaturated demand, energy).
* **JointTrajectory** (one point, ``time_from_start`` 0) for the quarter-car state: it is the
  only standard stamped message with named degrees of freedom *and* positions, velocities,
  accelerations and efforts, all float64. The sprung/unsprung accelerations are needed (comfort
  metric, vehicle-mode strategies) and JointState has no acceleration field. Joint ``tyre``
  carries the road height under the tyre (position, velocity) and the tyre force (effort,
  ``Ft >= 0``, 0 on lift-off); unused entries (effort of the masses, acceleration of the tyre)
  are 0.0.
* **/bench/damping** is an event topic (one message at step 0, then one per accepted change),
  stamped with the step the value *acts from*, so the bag shows when a change took effect.
  Other runtime-changed coefficients are announced on /diagnostics with
  :func:`param_change_status` (same "effective step" stamp).

QoS: see :mod:`.qos`.
"""

from __future__ import annotations

from rrsa_msgs_py.timebase import (
    DT,
    NS_PER_S,
    STEP_HZ,
    STEP_NS,
    StampError,
    ns_of_stamp,
    ns_of_step,
    sec_nanosec_of_step,
    step_of,
    step_of_ns,
    step_of_sec_nanosec,
    step_of_stamp,
    time_of_step,
)

from .builders import (
    clock,
    damper_force,
    damping,
    diagnostic_array,
    diagnostic_status,
    joint_state,
    kollmorgen_current,
    load_cell,
    msg_class,
    param_change_status,
    power,
    quarter_car_state,
    road_profile,
    rrsa_current,
    rrsa_state,
    scalar,
    stamp_of_step,
    wrench,
)
from .layouts import (
    CODECS,
    MAX_TAIL,
    ByteMap,
    CdrLayout,
    LayoutError,
    LayoutItem,
    QuarterCarState,
    clock_layout,
    decode_quarter_car_state,
    encode_quarter_car_state,
    joint_state_layout,
    quarter_car_layout,
    vector3_layout,
    wrench_layout,
)
from .names import (
    FRAME_BENCH,
    FRAME_BENCH_IO,
    FRAME_KOLLMORGEN,
    FRAME_LOAD_CELL,
    FRAME_POWER,
    FRAME_QUARTER_CAR,
    FRAME_ROAD,
    FRAME_RRSA,
    FRAME_SUSPENSION,
    JOINT_ROAD,
    JOINT_RRSA,
    JOINT_SPRUNG,
    JOINT_TYRE,
    JOINT_UNSPRUNG,
    MODES,
    NODE_BENCH_IO,
    NODE_BENCH_PLANT,
    NODE_COMPENSATOR,
    NODE_PACKAGES,
    NODE_POWER_MONITOR,
    NODE_QUARTER_CAR,
    NODE_RECORDER,
    NODE_ROAD_PROFILE,
    NODE_RRSA_CONTROLLER,
    QC_JOINTS,
)
from .qos import (
    QOS_CLOCK,
    QOS_DIAGNOSTICS,
    QOS_LATCHED,
    QOS_LOOP,
    QOS_PARAMETER_EVENTS,
    QOS_SPECS,
    QosSpec,
    qos_profile,
)
from .readers import (
    read_clock,
    read_damper_force,
    read_damping,
    read_joint,
    read_load_cell,
    read_param_changes,
    read_quarter_car_state,
    read_road_profile,
    read_rrsa_state,
    read_scalar,
    read_vector3,
    read_wrench,
)
from .stall import Stall, missing_topics, publishers_of, runs_in, stopped_node
from .topics import (
    T_CLOCK,
    T_DIAGNOSTICS,
    T_JOINT_STATE,
    T_PARAMETER_EVENT,
    T_TRAJECTORY,
    T_VECTOR3,
    T_WRENCH,
    TOPIC_BENCH_LINK,
    TOPIC_BY_NAME,
    TOPIC_CLOCK,
    TOPIC_DAMPER_FORCE,
    TOPIC_DAMPING,
    TOPIC_DIAGNOSTICS,
    TOPIC_KOLLMORGEN_CURRENT,
    TOPIC_LOAD_CELL,
    TOPIC_MEASURED,
    TOPIC_PARAMETER_EVENTS,
    TOPIC_POWER_ELEC,
    TOPIC_POWER_LOSS,
    TOPIC_POWER_MECH,
    TOPIC_QC_STATE,
    TOPIC_REFERENCE,
    TOPIC_ROAD,
    TOPIC_RRSA_CURRENT,
    TOPICS,
    TopicSpec,
    bag_topics,
    topic,
    topic_table_markdown,
    topics_for_mode,
)

__all__ = [
    'Stall',
    'missing_topics',
    'publishers_of',
    'runs_in',
    'stopped_node',
    'ByteMap',
    'CODECS',
    'CdrLayout',
    'DT',
    'FRAME_BENCH',
    'FRAME_BENCH_IO',
    'FRAME_KOLLMORGEN',
    'FRAME_LOAD_CELL',
    'FRAME_POWER',
    'FRAME_QUARTER_CAR',
    'FRAME_ROAD',
    'FRAME_RRSA',
    'FRAME_SUSPENSION',
    'JOINT_ROAD',
    'JOINT_RRSA',
    'JOINT_SPRUNG',
    'JOINT_TYRE',
    'JOINT_UNSPRUNG',
    'LayoutError',
    'LayoutItem',
    'MAX_TAIL',
    'MODES',
    'NODE_BENCH_IO',
    'NODE_BENCH_PLANT',
    'NODE_COMPENSATOR',
    'NODE_PACKAGES',
    'NODE_POWER_MONITOR',
    'NODE_QUARTER_CAR',
    'NODE_RECORDER',
    'NODE_ROAD_PROFILE',
    'NODE_RRSA_CONTROLLER',
    'NS_PER_S',
    'QC_JOINTS',
    'QOS_CLOCK',
    'QOS_DIAGNOSTICS',
    'QOS_LATCHED',
    'QOS_LOOP',
    'QOS_PARAMETER_EVENTS',
    'QOS_SPECS',
    'QosSpec',
    'QuarterCarState',
    'STEP_HZ',
    'STEP_NS',
    'StampError',
    'TOPICS',
    'TOPIC_BENCH_LINK',
    'TOPIC_BY_NAME',
    'TOPIC_CLOCK',
    'TOPIC_DAMPER_FORCE',
    'TOPIC_DAMPING',
    'TOPIC_DIAGNOSTICS',
    'TOPIC_KOLLMORGEN_CURRENT',
    'TOPIC_LOAD_CELL',
    'TOPIC_MEASURED',
    'TOPIC_PARAMETER_EVENTS',
    'TOPIC_POWER_ELEC',
    'TOPIC_POWER_LOSS',
    'TOPIC_POWER_MECH',
    'TOPIC_QC_STATE',
    'TOPIC_REFERENCE',
    'TOPIC_ROAD',
    'TOPIC_RRSA_CURRENT',
    'T_CLOCK',
    'T_DIAGNOSTICS',
    'T_JOINT_STATE',
    'T_PARAMETER_EVENT',
    'T_TRAJECTORY',
    'T_VECTOR3',
    'T_WRENCH',
    'TopicSpec',
    'bag_topics',
    'clock',
    'clock_layout',
    'damper_force',
    'damping',
    'decode_quarter_car_state',
    'diagnostic_array',
    'diagnostic_status',
    'encode_quarter_car_state',
    'joint_state',
    'joint_state_layout',
    'kollmorgen_current',
    'load_cell',
    'msg_class',
    'ns_of_stamp',
    'ns_of_step',
    'param_change_status',
    'power',
    'qos_profile',
    'quarter_car_layout',
    'quarter_car_state',
    'read_clock',
    'read_damper_force',
    'read_damping',
    'read_joint',
    'read_load_cell',
    'read_param_changes',
    'read_quarter_car_state',
    'read_road_profile',
    'read_rrsa_state',
    'read_scalar',
    'read_vector3',
    'read_wrench',
    'road_profile',
    'rrsa_current',
    'rrsa_state',
    'scalar',
    'sec_nanosec_of_step',
    'stamp_of_step',
    'step_of',
    'step_of_ns',
    'step_of_sec_nanosec',
    'step_of_stamp',
    'time_of_step',
    'topic',
    'topic_table_markdown',
    'topics_for_mode',
    'vector3_layout',
    'wrench',
    'wrench_layout',
]
