"""The topic table: every topic's name, message type, publishers, subscribers, units, QoS and modes (plain data)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .builders import msg_class
from .names import (
    MODES,
    NODE_BENCH_IO,
    NODE_BENCH_PLANT,
    NODE_COMPENSATOR,
    NODE_POWER_MONITOR,
    NODE_QUARTER_CAR,
    NODE_RECORDER,
    NODE_ROAD_PROFILE,
    NODE_RRSA_CONTROLLER,
)
from .qos import QOS_SPECS, QosSpec

TOPIC_CLOCK = '/clock'
TOPIC_ROAD = '/road/profile'
TOPIC_REFERENCE = '/rrsa/reference'
TOPIC_MEASURED = '/rrsa/measured'
TOPIC_LOAD_CELL = '/bench/load_cell'
TOPIC_DAMPER_FORCE = '/quarter_car/damper_force'
TOPIC_QC_STATE = '/quarter_car/state'
TOPIC_KOLLMORGEN_CURRENT = '/kollmorgen/current'
TOPIC_RRSA_CURRENT = '/rrsa/current'
TOPIC_POWER_MECH = '/power/mech'
TOPIC_POWER_ELEC = '/power/elec'
TOPIC_POWER_LOSS = '/power/loss'
TOPIC_DAMPING = '/bench/damping'
TOPIC_BENCH_LINK = '/bench/link'
TOPIC_DIAGNOSTICS = '/diagnostics'
TOPIC_PARAMETER_EVENTS = '/parameter_events'

T_CLOCK = 'rosgraph_msgs/msg/Clock'
T_JOINT_STATE = 'sensor_msgs/msg/JointState'
T_WRENCH = 'geometry_msgs/msg/WrenchStamped'
T_VECTOR3 = 'geometry_msgs/msg/Vector3Stamped'
T_TRAJECTORY = 'trajectory_msgs/msg/JointTrajectory'
T_DIAGNOSTICS = 'diagnostic_msgs/msg/DiagnosticArray'
T_PARAMETER_EVENT = 'rcl_interfaces/msg/ParameterEvent'


@dataclass(frozen=True)
class TopicSpec:
    """One row of the topic table (plain data, usable without rclpy)."""

    name: str
    type_name: str  # 'sensor_msgs/msg/JointState'
    publishers: tuple[str, ...]
    subscribers: tuple[str, ...]
    units: str
    description: str
    qos: str = 'loop'  # key of QOS_SPECS
    #: exactly one message per step (and per run step 0..N-1) when True.
    per_step: bool = True
    modes: tuple[str, ...] = MODES

    @property
    def publisher(self) -> str:
        """Publisher(s) as one string ('a / b' when it depends on the mode)."""
        return ' / '.join(self.publishers)

    @property
    def qos_spec(self) -> QosSpec:
        """The topic's QoS profile (``QOS_SPECS[qos]``)."""
        return QOS_SPECS[self.qos]

    @property
    def msg_class(self) -> Any:
        """The rclpy message class (imports the ROS message package)."""
        return msg_class(self.type_name)


_ALL = (NODE_RECORDER,)

TOPICS: tuple[TopicSpec, ...] = (
    TopicSpec(
        TOPIC_CLOCK,
        T_CLOCK,
        (NODE_ROAD_PROFILE,),
        ('every node (use_sim_time)', NODE_RECORDER),
        's',
        'Simulated time k/4000 s of step k; the step driver publishes it at road_profile.clock_rate '
        '(default 100 Hz: every 40 steps from step 0), not per step.',
        qos='clock',
        per_step=False,
    ),
    TopicSpec(
        TOPIC_ROAD,
        T_JOINT_STATE,
        (NODE_ROAD_PROFILE,),
        (NODE_QUARTER_CAR,) + _ALL,
        "position: zr m; velocity: zr' m/s (prismatic joint 'road'); effort 0",
        'Road height under the tyre and its rate at step k.',
    ),
    TopicSpec(
        TOPIC_QC_STATE,
        T_TRAJECTORY,
        (NODE_QUARTER_CAR,),
        (NODE_ROAD_PROFILE, f'{NODE_RRSA_CONTROLLER} (loss_map model)') + _ALL,
        'sprung/unsprung: m, m/s, m/s^2; tyre: road height m, m/s, tyre force N (effort)',
        'Quarter-car state at step k: zs, zu, vs, vu, accelerations and tyre force (one point).',
    ),
    TopicSpec(
        TOPIC_REFERENCE,
        T_JOINT_STATE,
        (NODE_QUARTER_CAR,),
        (
            NODE_COMPENSATOR,
            f'{NODE_BENCH_PLANT} (interlock)',
            NODE_BENCH_IO,
            NODE_RRSA_CONTROLLER,
            f'{NODE_POWER_MONITOR} (vehicle)',
        )
        + _ALL,
        "joint 'rrsa': theta_ref rad, omega_ref rad/s, effort 0; joint 'sprung': zs m, zs' m/s, 0",
        'Reference RRSA rotation theta_ref = (zs - zu) / tau_qc at the start of step k, and the '
        "sprung-mass position and speed (sky-hook needs zs'); published before the step.",
    ),
    TopicSpec(
        TOPIC_KOLLMORGEN_CURRENT,
        T_VECTOR3,
        (NODE_COMPENSATOR,),
        (NODE_BENCH_PLANT, NODE_BENCH_IO) + _ALL,
        'x: commanded current A (after saturation); y: unsaturated demand A; z: compensated target rad',
        'Kollmorgen current command (PID + compensator).',
        modes=('hil',),
    ),
    TopicSpec(
        TOPIC_MEASURED,
        T_JOINT_STATE,
        (NODE_BENCH_PLANT, NODE_BENCH_IO),
        (NODE_COMPENSATOR, f'{NODE_POWER_MONITOR} (hil)') + _ALL,
        "joint 'rrsa': position theta_out rad; velocity rad/s; effort N m",
        'Measured bench rotation (piston position / tau_bench, with sensor noise), speed, torque.',
        modes=('hil',),
    ),
    TopicSpec(
        TOPIC_LOAD_CELL,
        T_WRENCH,
        (NODE_BENCH_PLANT, NODE_BENCH_IO),
        (NODE_QUARTER_CAR,) + _ALL,
        "force.x: load-cell force N (frame 'load_cell'); other components 0",
        'Load-cell force (with noise); the quarter car applies F_lc * tau_bench / tau_qc.',
        modes=('hil',),
    ),
    TopicSpec(
        TOPIC_DAMPER_FORCE,
        T_WRENCH,
        (NODE_RRSA_CONTROLLER,),
        (NODE_QUARTER_CAR, NODE_POWER_MONITOR) + _ALL,
        "force.z: damper force on the sprung mass N, + up (frame 'suspension')",
        'Damper force of the vehicle-mode strategy.',
        modes=('vehicle',),
    ),
    TopicSpec(
        TOPIC_RRSA_CURRENT,
        T_VECTOR3,
        (NODE_BENCH_PLANT, NODE_RRSA_CONTROLLER, NODE_BENCH_IO),
        _ALL,
        'x: RRSA machine current A; y, z: 0',
        'RRSA current imposed by the MPPM damping law (bench_plant in hil, rrsa_controller in vehicle).',
    ),
    TopicSpec(
        TOPIC_POWER_MECH,
        T_VECTOR3,
        (NODE_POWER_MONITOR,),
        _ALL,
        'x: power W (dissipated in the suspension, > 0); y: energy since step 0 J',
        'Mechanical power of the damper.',
    ),
    TopicSpec(
        TOPIC_POWER_ELEC,
        T_VECTOR3,
        (NODE_POWER_MONITOR,),
        _ALL,
        'x: power W drawn from the battery (< 0: regenerated into it); y: energy since step 0 J',
        'Electric power to/from the battery (BMS).',
    ),
    TopicSpec(
        TOPIC_POWER_LOSS,
        T_VECTOR3,
        (NODE_POWER_MONITOR,),
        _ALL,
        'x: power W (> 0); y: energy since step 0 J',
        'Machine losses (loss map): p_loss = p_mech + p_elec.',
    ),
    TopicSpec(
        TOPIC_DAMPING,
        T_VECTOR3,
        (NODE_BENCH_PLANT, NODE_RRSA_CONTROLLER, NODE_BENCH_IO),
        (NODE_RECORDER, NODE_COMPENSATOR),
        'stamp: step the value acts from; x: damping Ns/m; y: that step; z: previous damping Ns/m',
        'Active damping: one message at step 0 and one per accepted change.',
        qos='latched',
        per_step=False,
    ),
    TopicSpec(
        TOPIC_BENCH_LINK,
        T_VECTOR3,
        (NODE_BENCH_IO,),
        _ALL,
        'x: round trip s (command out -> the measurement that applied it; -1 unknown); '
        'y: missed deadlines so far; z: bench status bits',
        'The bench link at step k, one per step in a run with the real bench (or its emulator) in the loop.',
        per_step=False,
        modes=('hil',),
    ),
    TopicSpec(
        TOPIC_DIAGNOSTICS,
        T_DIAGNOSTICS,
        ('every node',),
        _ALL,
        'key/values',
        'Node status; parameter changes (name, value, effective step) via param_change_status.',
        qos='diagnostics',
        per_step=False,
    ),
    TopicSpec(
        TOPIC_PARAMETER_EVENTS,
        T_PARAMETER_EVENT,
        ('every node (rclpy)',),
        _ALL,
        '',
        "rclpy's parameter events (stamped with the node's sim-time clock); recorded for the log.",
        qos='parameter_events',
        per_step=False,
    ),
)

TOPIC_BY_NAME: dict[str, TopicSpec] = {t.name: t for t in TOPICS}


def topic(name: str) -> TopicSpec:
    """The TopicSpec of a topic name (KeyError names the topic)."""
    try:
        return TOPIC_BY_NAME[name]
    except KeyError:
        msg = f'unknown topic {name!r}; known: {", ".join(TOPIC_BY_NAME)}'
        raise KeyError(msg) from None


def topics_for_mode(mode: str, *, per_step: bool | None = None) -> tuple[TopicSpec, ...]:
    """Topics present in ``mode`` ('hil' or 'vehicle'), optionally only (non-)per-step ones."""
    if mode not in MODES:
        msg = f'unknown mode {mode!r}; expected one of {MODES}'
        raise ValueError(msg)
    return tuple(t for t in TOPICS if mode in t.modes and (per_step is None or t.per_step == per_step))


def bag_topics(mode: str | None = None) -> list[tuple[str, str]]:
    """``[(topic, type_name)]`` to record (all topics, or those of a mode)."""
    rows = TOPICS if mode is None else topics_for_mode(mode)
    return [(t.name, t.type_name) for t in rows]


def topic_table_markdown() -> str:
    """The README topic table (topic, type, publisher, subscribers, units, QoS)."""
    lines = [
        '| topic | type | publisher | subscribers | units / fields | QoS |',
        '| --- | --- | --- | --- | --- | --- |',
    ]
    for t in TOPICS:
        q = t.qos_spec
        qos = f'{q.reliability}, {q.history}' + (f'({q.depth})' if q.history == 'keep_last' else '')
        qos += f', {q.durability}'
        lines.append(f'| `{t.name}` | `{t.type_name}` | {t.publisher} | {", ".join(t.subscribers)} | {t.units} | {qos} |')
    return '\n'.join(lines)
