"""The topic contract: every topic of the package with its type, QoS, unit and rate, and
every service with its type and meaning.

Nodes, tests and the README table all read this module; nothing else spells a topic or a
service name. Values on the wire are SI (REP 103). ROS 2 has no standard stamped scalar, so
stamped signals travel as ``sensor_msgs/JointState`` with one named entry (the
``joint`` below) and the value in the field named by ``field``.

Names are relative (they follow the node's namespace) except ``/clock`` and
``/diagnostics``.

Timing rule of every consumer of a stamped topic: at instant t it uses the newest sample
stamped strictly before t (:meth:`sprayer_control.common.conditioning.Conditioner.latest`).
On a machine that is the latest reading; on simulated time it makes the graph
deterministic, a sample published at the same instant being used at the next one.

Each node reports its health on ``/diagnostics`` as one status named after the node's fully
qualified name and its :class:`Diagnostic` (``/left/flow_controller: flow GPC``).
"""

from dataclasses import dataclass
import math

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, QuaternionStamped, TwistStamped
from nav_msgs.msg import Odometry, Path
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.qos import qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure, Imu, JointState, NavSatFix, Range
from std_msgs.msg import Float64, Float64MultiArray, Int32, MultiArrayDimension
from std_srvs.srv import Trigger

#: m^3/s to l/min.
LPM_PER_M3S = 60000.0
#: Pa to bar.
BAR_PER_PA = 1e-5
#: m (m^3 of liquid per m^2 of field) to l/ha.
LHA_PER_M = 1e7

#: Sensor streams: best effort, keep last 5 (rclpy's qos_profile_sensor_data).
SENSOR_QOS = qos_profile_sensor_data
#: Commands: reliable, keep last 10.
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
#: Setpoints: reliable, not latched (volatile), so any publisher matches, `ros2 topic pub`
#: included; a controller started later holds until it receives one.
SETPOINT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
#: Latched: reliable, transient local, keep last 1: a subscriber that starts later gets the
#: last message published (a plan known once).
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: /clock: reliable, keep last 1 (rclpy's time source subscribes best effort, depth 1).
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
#: /diagnostics: reliable, keep last 10.
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)


@dataclass(frozen=True)
class Topic:
    """One topic of the contract.

    name: topic name; msg_type: message class; qos: QoS profile; unit: unit of ``field``;
    rate: when it is published; field: where the value sits in the message;
    joint: for JointState topics, the entry name in ``name[0]``; joints: for JointState
    topics with several named entries, their names; description: what it is.
    """

    name: str
    msg_type: type
    qos: QoSProfile
    unit: str
    rate: str
    field: str
    description: str
    joint: str = ''
    joints: tuple = ()

    @property
    def type_name(self):
        """``package/msg/Type`` as ``ros2 topic`` prints it."""
        module = self.msg_type.__module__.split('.')[0]
        return f'{module}/msg/{self.msg_type.__name__}'


FLOW_SETPOINT = Topic(
    'flow/setpoint', Float64, SETPOINT_QOS, 'm^3/s', 'on change', 'data',
    'Target spray-liquid flow. 15 l/min = 2.5e-4 m^3/s.')
FLOW_MEASURED = Topic(
    'flow/measured', JointState, SENSOR_QOS, 'm^3/s; m^3', 'every flow_plant sample_time_s',
    'velocity[0]; position[0]',
    'Flowmeter reading: velocity[0] the flow [m^3/s], position[0] the totalised volume '
    '[m^3]. header.stamp is the sample time.', joint='flowmeter')
FLOW_VALVE_COMMAND = Topic(
    'flow/valve_command', JointState, COMMAND_QOS, '1 (fraction of full PWM)',
    'every flow_controller sample_time_s', 'effort[0]',
    'Proportional-valve motor command: PWM duty Dv as a fraction, -1 (close) .. 1 (open). '
    'header.stamp is the control instant.', joint='flow_valve')
FLOW_TRUE = Topic(
    'flow/true', JointState, SENSOR_QOS, 'm^3/s', 'every flow_plant sample_time_s',
    'velocity[0]', 'Simulation only: the true flow the flowmeter sees, for analysis.',
    joint='flow_true')
BOOM_HEIGHT = Topic(
    'boom/height', Range, SENSOR_QOS, 'm', 'every ultrasonic_sensor period_s', 'range',
    'Ultrasonic boom height (REP 117: -Inf too close, +Inf no echo, NaN invalid; use only '
    'min_range <= range <= max_range). header.stamp is when the reading is produced; it '
    'describes the ground one latency (echo round trip + processing) earlier.')
BOOM_CYLINDER = Topic(
    'boom/cylinder', JointState, SENSOR_QOS, 'm; m/s', 'every boom_plant sample_time_s',
    'position[0]; velocity[0]', 'Boom-lift cylinder position and speed.',
    joint='boom_cylinder')
BOOM_VALVE_COMMAND = Topic(
    'boom/valve_command', JointState, COMMAND_QOS, 'V', 'every boom_controller sample_time_s',
    'effort[0]', 'Servo-valve voltage command. header.stamp is the control instant.',
    joint='boom_servo_valve')
BOOM_HEIGHT_SETPOINT = Topic(
    'boom/height_setpoint', Float64, SETPOINT_QOS, 'm', 'on change', 'data',
    'Target boom height above the ground (or canopy, in crop mode).')
BOOM_TRUE_HEIGHT = Topic(
    'boom/true_height', JointState, SENSOR_QOS, 'm', 'every boom_plant sample_time_s',
    'position[0]', 'Simulation only: the true distance from the height sensor to the soil.',
    joint='boom_sensor')
VALVE_POSITION = Topic(
    'valve/position', JointState, SENSOR_QOS, 'rad', 'every sprayer_plant sample_time_s',
    'position[0]',
    "Regulating valve's plunger position sensor (seed 000's encoder): position[0] the "
    'plunger angle [rad], 0 (boom port shut) .. the valve\'s travel (return port shut). '
    'Published only by a sprayer whose valve has the sensor (valve.position_sensor). '
    'header.stamp is the sample time.', joint='valve_plunger')
FLOW_PRESSURE = Topic(
    'flow/pressure', FluidPressure, SENSOR_QOS, 'Pa', 'every sprayer_plant sample_time_s',
    'fluid_pressure', 'Boom pressure sensor (gauge). 3 bar = 3e5 Pa. header.stamp is the '
    'sample time.')
SECTION_STATES = Topic(
    'sections/state', JointState, SENSOR_QOS, '1 (open) / 0 (closed)',
    'on change and at least every sections_timeout_s / 2', 'position[i]',
    'Boom section valve commands, one entry per section named section_1 .. section_N from '
    'the left (section_joint(i)), any number of them; position 1.0 open, 0.0 closed; a '
    'message with another number of entries than the boom has sections is refused. '
    'header.stamp is when they apply.', joint='section_')
SECTION_OVERRIDE = Topic(
    'sections/override', JointState, COMMAND_QOS, '1 (on) / 0 (off) / NaN (automatic)',
    'on the operator\'s command', 'position[i]',
    'Operator override of section_controller: entries section_1 .. section_N, or all '
    '(SECTION_OVERRIDE_ALL, applied first) for every section; position 1.0 keeps the section '
    'open, 0.0 closed, NaN back to automatic. Sections not named keep their mode; an '
    'override stays until released.', joint='section_')
SECTION_PLAN = Topic(
    'sections/plan', Float64MultiArray, COMMAND_QOS, 's; 1 (open) / 0 (closed)',
    'every section_controller sample_time_s', 'data (rows of layout.dim)',
    'The section switches section_controller plans ahead (plan_horizon_s), for the rate '
    'controller\'s preview: rows of 1 + N values, row 0 the control instant [s, ROS time] '
    'and the states commanded then, each further row the time a change of the commands will '
    'be issued on sections/state (the valves switch a latency later) and the states commanded '
    'from then; layout.dim[0] "switches" (rows), dim[1] "time_and_states" (1 + N).')
FIELD_GUIDANCE = Topic(
    'field/guidance', Path, LATCHED_QOS, 'm; rad', 'once, latched (when the plan is known)',
    'poses[i].pose.position.x/y; yaw of poses[i].pose.orientation',
    'The guidance line: the planned path the vehicle follows (autosteer\'s: passes, turns, '
    'headland legs) in driving order, in the map frame (header.frame_id map_frame_id). '
    'section_controller reads the strips ahead along it while the vehicle is within '
    'guidance_tolerance_m of it, else on the arc of the turn rate; an empty path removes '
    'it. Published by field_drive.')
VEHICLE_TWIST = Topic(
    'vehicle/twist', TwistStamped, SENSOR_QOS, 'm/s', 'at the speed sensor\'s rate',
    'twist.linear.x', 'Ground speed: twist.linear.x, forward in the vehicle frame (REP 103; '
    'header.frame_id the rate controller\'s vehicle_frame_id), negative reversing. Read by '
    'rate_controller with speed_source twist.')
VEHICLE_ODOMETRY = Topic(
    'vehicle/odom', Odometry, SENSOR_QOS, 'm; rad; m/s', 'at the localisation\'s rate',
    'pose.pose.position.x/y; yaw of pose.pose.orientation; twist.twist.linear.x',
    'Vehicle odometry: position in the map frame of the prescription map (header.frame_id '
    'map_frame_id), heading and forward speed (in child_frame_id, vehicle_frame_id). Read '
    'by rate_controller with speed_source odometry, and for its pose with pose_source odometry '
    'and a prescription_file.')
FALLBACK_SPEED = Topic(
    'vehicle/fallback_twist', TwistStamped, SENSOR_QOS, 'm/s', 'at the sensor\'s rate',
    'twist.linear.x', 'Second ground-speed source (radar, wheel; header.frame_id '
    'vehicle_frame_id), used while the primary is stale when fallback_speed is set and it '
    'agreed with the primary the last time both were known.')
GNSS_FIX = Topic(
    'gnss/fix', NavSatFix, SENSOR_QOS, 'deg; m^2', 'at the receiver\'s rate (1-20 Hz)',
    'latitude, longitude; status.status; position_covariance[0], [4]',
    'GNSS antenna position, WGS 84 (REP 145): status.status -1 (no fix) is refused, a known '
    'covariance (position_covariance_type > 0) whose horizontal standard deviation is above '
    'gnss_max_std_m is refused. Projected to the field\'s local frame around its origin and '
    'moved to the boom centre by the lever arm (gnss_antenna_forward_m, '
    'gnss_antenna_left_m). Read by rate_controller with pose_source gnss.')
GNSS_HEADING = Topic(
    'gnss/heading', QuaternionStamped, SENSOR_QOS, 'rad', 'at the receiver\'s rate',
    'yaw of quaternion',
    'Dual-antenna heading of the vehicle: the quaternion\'s yaw from true (geographic) east, '
    'counter-clockwise (REP 103; a heading of 30 deg from true north clockwise is a yaw of '
    '60 deg); the meridian convergence to the local frame is applied by the reader. Read by '
    'rate_controller with pose_source gnss and heading_source dual_antenna.')
GNSS_VELOCITY = Topic(
    'gnss/velocity', TwistStamped, SENSOR_QOS, 'm/s', 'at the receiver\'s rate',
    'twist.linear.x (east), twist.linear.y (north)',
    'The GNSS receiver\'s ground velocity, east and north (ENU, as nmea_navsat_driver\'s '
    'vel); its direction is the course over ground, used at cog_min_speed_kmh or faster by '
    'rate_controller with pose_source gnss and heading_source course_over_ground.')
RATE_TARGET = Topic(
    'rate/target', Float64, SETPOINT_QOS, 'm (m^3/m^2)', 'on change', 'data',
    'Target application rate where no prescription map gives one. 200 l/ha = 2e-5 m.')
TANK_FILL = Topic(
    'tank/fill', Float64, COMMAND_QOS, 'm^3', 'on the operator\'s command', 'data',
    'The volume in the tank after a fill: the rate controller\'s tank counter is set to it '
    '(1000 l = 1.0), then decremented by the metered flow; negative, above 1000 m^3 or not '
    'finite: refused.')
RATE_BUMP = Topic(
    'rate/bump', Int32, COMMAND_QOS, 'steps', 'on the operator\'s command', 'data',
    'Rate bump: +1 raises the target rate (the map\'s or the parameter\'s) by one '
    'rate_bump_step_pct, -1 lowers it, n several steps at once, 0 resets it; bounded to '
    '±rate_bump_max_pct.')
RATE_MANUAL = Topic(
    'rate/manual', Float64, COMMAND_QOS, '1 (fraction of full PWM)',
    'on the operator\'s command', 'data',
    'Manual valve: NaN back to automatic, 0 hold the valve, -1 .. 1 a fixed duty (close .. '
    'open) for manual_duty_timeout_s after the last command, then hold; an opening duty is '
    'refused at or above line_max_pressure_bar or with no boom pressure.')
#: The entries of :data:`CONSOLE_COUNTERS`, in order.
COUNTER_JOINTS = ('tank_volume', 'volume_applied', 'area_sprayed', 'area_left')
CONSOLE_COUNTERS = Topic(
    'console/counters', JointState, SENSOR_QOS, 'm^3; m^2',
    'every diagnostics_period_s (rate_controller; 1 s)',
    'position[i]',
    'The machine\'s counters: tank_volume [m^3] (NaN before the first tank/fill), '
    'volume_applied [m^3] and area_sprayed [m^2] since the start, area_left [m^2] the tank '
    'sprays at the current target rate (NaN before a fill or at 0). header.stamp is when '
    'they were taken.', joints=COUNTER_JOINTS)
DIAGNOSTICS = Topic(
    '/diagnostics', DiagnosticArray, DIAGNOSTICS_QOS, '-',
    'every diagnostics_period_s per node (1 Hz)', 'status[]',
    'Health of each node: level OK / WARN / ERROR / STALE and key-values (solver, '
    'iterations, saturation, step compute time).')
CLOCK = Topic(
    '/clock', Clock, CLOCK_QOS, 's', 'every sim_clock step_s (simulation only)', 'clock',
    'Simulated time, published by sim_clock; nodes follow it with use_sim_time.')


# --- The full boom (centre lift, roll, two wings; 1-6 sensors) ------------------------------

#: The full boom's cylinders, in the order of its loops (lift, roll, left wing, right wing):
#: the JointState entry names of :data:`FULL_BOOM_CYLINDERS` and :data:`BOOM_OVERRIDE`.
CYLINDER_JOINTS = ('lift_cylinder', 'roll_cylinder', 'left_wing_cylinder',
                   'right_wing_cylinder')
#: The full boom's servo valves, in the same order: the entries of
#: :data:`FULL_BOOM_VALVE_COMMANDS`.
VALVE_JOINTS = ('lift_servo_valve', 'roll_servo_valve', 'left_wing_servo_valve',
                'right_wing_servo_valve')
#: How many height sensors a full boom carries (NORAC UC5: normally 3, up to 6).
MAX_BOOM_SENSORS = 6

FULL_BOOM_CYLINDERS = Topic(
    'boom/cylinders', JointState, SENSOR_QOS, 'm; m/s', 'every full_boom_plant sample_time_s',
    'position[i]; velocity[i]', 'The full boom\'s four cylinder positions and speeds, one '
    'entry per cylinder (lift, roll, left wing, right wing). header.stamp is the sample '
    'time.', joints=CYLINDER_JOINTS)
FULL_BOOM_VALVE_COMMANDS = Topic(
    'boom/valve_commands', JointState, COMMAND_QOS, 'V',
    'every full_boom_controller sample_time_s', 'effort[i]',
    'The full boom\'s servo-valve voltages, one entry per cylinder, all four from one control '
    'instant (its header.stamp); 0 V holds a cylinder.', joints=VALVE_JOINTS)
BOOM_OVERRIDE = Topic(
    'boom/override', JointState, COMMAND_QOS, '1 (direction)', 'on the operator\'s command',
    'velocity[i]',
    'Operator override of the full boom, over any automatic command: one entry per cylinder '
    'commanded (any subset of the cylinders\' names), velocity +1 raise (extend at '
    'manual_speed_m_s), -1 lower, 0 stop (hold where it is), NaN back to automatic '
    '(bumpless). Cylinders not named keep their state; an override stays until released '
    'or override_timeout_s after its last command; one that lowers ends at '
    'override_min_height_m.',
    joints=CYLINDER_JOINTS)

BOOM_FRAME_IMU = Topic(
    'boom/frame_imu', Imu, SENSOR_QOS, 'quaternion (rad of roll)', 'every 20 ms (50 Hz)',
    'orientation',
    'Inertial roll sensor on the full boom\'s centre frame: its orientation in the world '
    'frame (REP 103; the roll about the travel axis used, > 0 right side up); '
    'angular_velocity and linear_acceleration as the IMU gives them. The roll loop\'s '
    'IMU-aided measurement (roll_sensing imu).')
CHASSIS_IMU = Topic(
    'chassis/imu', Imu, SENSOR_QOS, 'quaternion (rad of roll)', 'every 20 ms (50 Hz)',
    'orientation',
    'Inertial roll sensor on the sprayer\'s chassis, as boom/frame_imu: the chassis roll, '
    'whose slow part is the ground\'s cross slope under the wheels.')

#: Every topic of the contract, in README order.
TOPICS = (FLOW_SETPOINT, FLOW_MEASURED, FLOW_VALVE_COMMAND, FLOW_TRUE, FLOW_PRESSURE,
          VALVE_POSITION,
          RATE_TARGET, RATE_BUMP, RATE_MANUAL, TANK_FILL, CONSOLE_COUNTERS,
          SECTION_STATES, SECTION_OVERRIDE, SECTION_PLAN, FIELD_GUIDANCE, VEHICLE_TWIST,
          VEHICLE_ODOMETRY,
          FALLBACK_SPEED, GNSS_FIX, GNSS_HEADING, GNSS_VELOCITY,
          BOOM_HEIGHT_SETPOINT, BOOM_HEIGHT, BOOM_CYLINDER, BOOM_VALVE_COMMAND, BOOM_TRUE_HEIGHT,
          FULL_BOOM_CYLINDERS, FULL_BOOM_VALVE_COMMANDS, BOOM_OVERRIDE, BOOM_FRAME_IMU,
          CHASSIS_IMU, DIAGNOSTICS, CLOCK)


def boom_sensor_namespace(index):
    """The namespace of the full boom's height sensor ``index`` (0-based, in the order of the
    controller's ``sensor_y_m``): ``boom_sensor_1`` .. ``boom_sensor_6``, relative (under the
    graph's own namespace). Its ``ultrasonic_sensor`` node runs there, so it reads
    ``boom_sensor_<i>/boom/true_height`` and publishes ``boom_sensor_<i>/boom/height``
    (:data:`BOOM_HEIGHT`, :data:`BOOM_TRUE_HEIGHT`)."""
    if not 0 <= index < MAX_BOOM_SENSORS:
        raise ValueError(f'sensor index must be in [0, {MAX_BOOM_SENSORS}), got {index}')
    return f'boom_sensor_{index + 1}'


def boom_sensor_topic(index, topic):
    """``topic`` (:data:`BOOM_HEIGHT` or :data:`BOOM_TRUE_HEIGHT`) of sensor ``index``:
    ``boom_sensor_<i>/<topic>``."""
    if topic not in (BOOM_HEIGHT, BOOM_TRUE_HEIGHT):
        raise ValueError(f'{topic.name} is not a per-sensor topic')
    return f'{boom_sensor_namespace(index)}/{topic.name}'


@dataclass(frozen=True)
class Service:
    """One service of the contract.

    name: service name (``~/`` names it under the node's own name); srv_type: service class;
    node: the node that serves it; description: what a call does and what it answers.
    """

    name: str
    srv_type: type
    node: str
    description: str

    @property
    def type_name(self):
        """``package/srv/Type`` as ``ros2 service`` prints it."""
        module = self.srv_type.__module__.split('.')[0]
        return f'{module}/srv/{self.srv_type.__name__}'


FLOW_EXCITATION_START = Service(
    '~/excitation/start', Trigger, 'flow_controller',
    'Start the excitation test (the excitation_* parameters) at the next control instant, '
    'around the setpoint in force: success false with the reason when it cannot (one '
    'running, no setpoint, flow not regulated, outside the envelope); the message says what '
    'runs and where the log goes.')
FLOW_EXCITATION_ABORT = Service(
    '~/excitation/abort', Trigger, 'flow_controller',
    'Abort the running excitation test: at the next control instant the valve holds (duty '
    '0), the log is written and regulation resumes; success false when no test runs.')

#: Every service of the contract.
SERVICES = (FLOW_EXCITATION_START, FLOW_EXCITATION_ABORT)


def service(node, svc, callback):
    """``node.create_service`` for a Service of the contract."""
    return node.create_service(svc.srv_type, svc.name, callback)


def service_client(node, svc, namespace=''):
    """``node.create_client`` for a Service of the contract, served by ``svc.node`` under
    ``namespace`` (``/left``)."""
    name = f'{namespace.rstrip("/")}/{svc.node}/{svc.name.removeprefix("~/")}'
    return node.create_client(svc.srv_type, name)


@dataclass(frozen=True)
class Diagnostic:
    """The status a node publishes on ``/diagnostics``: ``component`` names what it reports
    on, ``hardware_id`` the device."""

    component: str
    hardware_id: str

    def status_name(self, node_name):
        """The status name for the node called ``node_name`` (its fully qualified name)."""
        return f'{node_name}: {self.component}'


FLOW_CONTROLLER_DIAGNOSTIC = Diagnostic('flow GPC', 'flow_valve')
RATE_CONTROLLER_DIAGNOSTIC = Diagnostic('application rate', 'flow_valve')
SPRAYER_PLANT_DIAGNOSTIC = Diagnostic('sprayer plant', 'flowmeter')
FIELD_PASS_DIAGNOSTIC = Diagnostic('simulated vehicle', 'vehicle')
FIELD_DRIVE_DIAGNOSTIC = Diagnostic('simulated field drive', 'vehicle')
BOOM_CONTROLLER_DIAGNOSTIC = Diagnostic('boom height', 'boom_servo_valve')
FLOW_PLANT_DIAGNOSTIC = Diagnostic('flow plant', 'flowmeter')
BOOM_PLANT_DIAGNOSTIC = Diagnostic('boom plant', 'boom')
ULTRASONIC_DIAGNOSTIC = Diagnostic('ultrasonic', 'boom_height_sensor')
FULL_BOOM_CONTROLLER_DIAGNOSTIC = Diagnostic('full boom height', 'boom_servo_valves')
FULL_BOOM_PLANT_DIAGNOSTIC = Diagnostic('full boom plant', 'full_boom')
SIM_CLOCK_DIAGNOSTIC = Diagnostic('simulated clock', 'sim')
SECTION_CONTROLLER_DIAGNOSTIC = Diagnostic('section control', 'section_valves')
#: Every node's diagnostic status, by node name.
DIAGNOSTICS_BY_NODE = {
    'flow_controller': FLOW_CONTROLLER_DIAGNOSTIC, 'boom_controller': BOOM_CONTROLLER_DIAGNOSTIC,
    'rate_controller': RATE_CONTROLLER_DIAGNOSTIC, 'sprayer_plant': SPRAYER_PLANT_DIAGNOSTIC,
    'field_pass': FIELD_PASS_DIAGNOSTIC, 'flow_plant': FLOW_PLANT_DIAGNOSTIC,
    'boom_plant': BOOM_PLANT_DIAGNOSTIC,
    'full_boom_controller': FULL_BOOM_CONTROLLER_DIAGNOSTIC,
    'full_boom_plant': FULL_BOOM_PLANT_DIAGNOSTIC,
    'ultrasonic_sensor': ULTRASONIC_DIAGNOSTIC, 'sim_clock': SIM_CLOCK_DIAGNOSTIC,
    'section_controller': SECTION_CONTROLLER_DIAGNOSTIC, 'field_drive': FIELD_DRIVE_DIAGNOSTIC,
}


def by_name(name):
    """The :class:`Topic` of ``name``: a contract name, or one under a namespace
    (``/left/flow/measured`` is ``flow/measured``). Raises ValueError for any other."""
    bare = name.lstrip('/')
    for topic in TOPICS:
        if topic.name == name or topic.name == bare or \
                (not topic.name.startswith('/') and bare.endswith('/' + topic.name)):
            return topic
    raise ValueError(f'no topic {name!r} in msg_defs (under any namespace); known: '
                     f'{[t.name for t in TOPICS]}')


def joint_state(topic, stamp, *, position=None, velocity=None, effort=None):
    """A JointState for ``topic`` with one entry; ``stamp`` a builtin_interfaces Time."""
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = [topic.joint]
    if position is not None:
        msg.position = [float(position)]
    if velocity is not None:
        msg.velocity = [float(velocity)]
    if effort is not None:
        msg.effort = [float(effort)]
    return msg


def joint_value(topic, msg, field):
    """The value of ``topic.joint`` in ``msg.<field>`` ('position', 'velocity', 'effort').

    Raises ValueError when the message does not carry it.
    """
    try:
        index = list(msg.name).index(topic.joint)
    except ValueError:
        raise ValueError(f'{topic.name}: no entry named {topic.joint!r} in {list(msg.name)}')
    values = getattr(msg, field)
    if index >= len(values):
        raise ValueError(f'{topic.name}: {topic.joint!r} has no {field}')
    return float(values[index])


def joint_states(topic, stamp, *, position=None, velocity=None, effort=None):
    """A JointState for ``topic`` with an entry per name of ``topic.joints``; each field a
    sequence in that order, or None to leave it empty."""
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(topic.joints)
    for name, values in (('position', position), ('velocity', velocity), ('effort', effort)):
        if values is not None:
            if len(values) != len(topic.joints):
                raise ValueError(f'{topic.name}: {len(values)} {name}s for '
                                 f'{len(topic.joints)} entries')
            setattr(msg, name, [float(v) for v in values])
    return msg


def named_values(topic, msg, field):
    """``{name: value}`` of ``msg.<field>`` for the entries of ``msg`` named in
    ``topic.joints`` (in the message's order; a subset is allowed).

    Raises ValueError for an entry not of ``topic.joints``, a repeated one, or a field
    shorter than the names.
    """
    names = list(msg.name)
    values = list(getattr(msg, field))
    unknown = [n for n in names if n not in topic.joints]
    if unknown:
        raise ValueError(f'{topic.name}: unknown entries {unknown}; known: {list(topic.joints)}')
    if len(set(names)) != len(names):
        raise ValueError(f'{topic.name}: repeated entries in {names}')
    if len(values) < len(names):
        raise ValueError(f'{topic.name}: {len(names)} entries but {len(values)} values in '
                         f'{field}')
    return {n: float(v) for n, v in zip(names, values)}


def stamp_ns(msg):
    """``msg.header.stamp`` in integer nanoseconds."""
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def publisher(node, topic, name=None):
    """``node.create_publisher`` for a Topic of the contract (``name``: the topic under
    another namespace, by default its own name)."""
    return node.create_publisher(topic.msg_type, name or topic.name, topic.qos)


def lifecycle_publisher(node, topic, name=None):
    """As :func:`publisher`, a lifecycle publisher of a managed ``node``: it publishes only
    while the node is active."""
    return node.create_lifecycle_publisher(topic.msg_type, name or topic.name, topic.qos)


def subscription(node, topic, callback, name=None):
    """``node.create_subscription`` for a Topic of the contract (``name`` as for
    :func:`publisher`)."""
    return node.create_subscription(topic.msg_type, name or topic.name, callback, topic.qos)


def section_joint(index):
    """The JointState entry name of section ``index`` (0-based, from the left)."""
    return f'{SECTION_STATES.joint}{index + 1}'


def section_states_msg(stamp, states):
    """A ``sections/state`` message for ``states`` (bools, from the left)."""
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = [section_joint(i) for i in range(len(states))]
    msg.position = [1.0 if on else 0.0 for on in states]
    return msg


def section_states(msg, count=None):
    """The section states of a ``sections/state`` message (entries in any order), one per
    entry ``section_1`` .. ``section_N``; ``count``: the number the boom has (None: as many
    as the message carries).

    Raises ValueError, naming the length first, when the message carries another number of
    entries than ``count``, or when an entry is missing, repeated, has no position, or is
    neither 0 nor 1.
    """
    names = list(msg.name)
    if count is not None and len(names) != count:
        raise ValueError(f'{SECTION_STATES.name}: {len(names)} entries for {count} sections')
    index = {name: j for j, name in enumerate(names)}
    out = []
    for i in range(len(names)):
        name = section_joint(i)
        j = index.get(name)
        if j is None:
            raise ValueError(f'{SECTION_STATES.name}: no entry {name!r} among the '
                             f'{len(names)} entries')
        if j >= len(msg.position) or msg.position[j] not in (0.0, 1.0):
            raise ValueError(f'{SECTION_STATES.name}: {name!r} must have position 0 or 1')
        out.append(msg.position[j] == 1.0)
    return tuple(out)


def odometry_msg(stamp, frames, x_m, y_m, heading_rad, speed_m_s):
    """A ``vehicle/odom`` message: the pose (x, y [m], heading [rad] about z) in
    ``frames[0]``, the forward speed [m/s] in ``frames[1]`` (the child frame)."""
    odom = Odometry()
    odom.header.stamp = stamp
    odom.header.frame_id, odom.child_frame_id = frames
    odom.pose.pose.position.x, odom.pose.pose.position.y = float(x_m), float(y_m)
    odom.pose.pose.orientation.z = math.sin(heading_rad / 2.0)
    odom.pose.pose.orientation.w = math.cos(heading_rad / 2.0)
    odom.twist.twist.linear.x = float(speed_m_s)
    return odom


def guidance_path_msg(stamp, frame_id, points_xy):
    """A ``field/guidance`` message: the path through ``points_xy`` [(x, y)] [m] in
    ``frame_id``, each pose headed along its chord to the next (the last as the one
    before)."""
    msg = Path()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    pts = [(float(x), float(y)) for x, y in points_xy]
    for k, (x, y) in enumerate(pts):
        a, b = (pts[k], pts[k + 1]) if k + 1 < len(pts) else (pts[k - 1], pts[k])
        heading = math.atan2(b[1] - a[1], b[0] - a[0]) if len(pts) > 1 else 0.0
        pose = PoseStamped()
        pose.pose.position.x, pose.pose.position.y = x, y
        pose.pose.orientation.z = math.sin(heading / 2.0)
        pose.pose.orientation.w = math.cos(heading / 2.0)
        msg.poses.append(pose)
    return msg


def guidance_points(msg):
    """(frame_id, [(x, y)] [m]) of a ``field/guidance`` message, as they are (the guidance
    line refuses a path that is not finite, as the pose's conditioner a pose)."""
    return msg.header.frame_id, [(p.pose.position.x, p.pose.position.y) for p in msg.poses]


def yaw_of(q):
    """Heading [rad] of a geometry_msgs Quaternion (rotation about z); NaN for one that is
    no rotation (all zero, a message's default, or not finite), which the inputs refuse as
    a NaN pose. The form is the same for any scale of ``q`` (a not quite unit one)."""
    n2 = q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z
    if not (math.isfinite(n2) and n2 > 1e-12):
        return math.nan
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y),
                      q.w * q.w + q.x * q.x - q.y * q.y - q.z * q.z)


#: The entry of a ``sections/override`` message that sets every section.
SECTION_OVERRIDE_ALL = 'all'


def section_override_msg(stamp, overrides):
    """A ``sections/override`` message: ``overrides`` {section index (0-based) or None for
    all: True (on), False (off) or None (automatic)}."""
    msg = JointState()
    msg.header.stamp = stamp
    for key, mode in overrides.items():
        msg.name.append(SECTION_OVERRIDE_ALL if key is None else section_joint(key))
        msg.position.append(math.nan if mode is None else (1.0 if mode else 0.0))
    return msg


def section_overrides(msg, count):
    """{section index or None (all): 'on', 'off' or 'auto'} of a ``sections/override``
    message for a boom of ``count`` sections. Raises ValueError for an unknown or repeated
    entry, a missing position or one that is not 0, 1 or NaN."""
    names = list(msg.name)
    if len(set(names)) != len(names) or len(msg.position) < len(names):
        raise ValueError(f'{SECTION_OVERRIDE.name}: repeated entries or missing positions in '
                         f'{names}')
    known = {section_joint(i): i for i in range(count)}
    known[SECTION_OVERRIDE_ALL] = None
    out = {}
    for name, value in zip(names, msg.position):
        if name not in known:
            raise ValueError(f'{SECTION_OVERRIDE.name}: unknown entry {name!r}; known: '
                             f'{SECTION_OVERRIDE_ALL}, {section_joint(0)} .. '
                             f'{section_joint(count - 1)}')
        if math.isnan(value):
            out[known[name]] = 'auto'
        elif value in (0.0, 1.0):
            out[known[name]] = 'on' if value == 1.0 else 'off'
        else:
            raise ValueError(f'{SECTION_OVERRIDE.name}: {name!r} must be 1 (on), 0 (off) or '
                             f'NaN (automatic), got {value}')
    return out


def section_plan_msg(t_s, states, switches):
    """A ``sections/plan`` message: the ``states`` commanded at ``t_s`` [s] and the
    commands ahead, ``switches`` [(time_s, states)] (:data:`SECTION_PLAN`)."""
    rows = [(t_s, states)] + list(switches)
    n = len(states)
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label='switches', size=len(rows), stride=len(rows) *
                                          (n + 1)),
                      MultiArrayDimension(label='time_and_states', size=n + 1, stride=n + 1)]
    msg.data = [float(v) for t, st in rows for v in (t, *[1.0 if s else 0.0 for s in st])]
    return msg


def section_plan(msg):
    """(t_s, states, [(time_s, states), ...]) of a ``sections/plan`` message. Raises
    ValueError when its layout is not rows of 1 + N values, a state is not 0 or 1, or the
    times are not finite and in order."""
    dims = list(msg.layout.dim)
    if len(dims) != 2 or dims[0].size < 1 or dims[1].size < 2 or \
            len(msg.data) != dims[0].size * dims[1].size:
        raise ValueError(f'{SECTION_PLAN.name}: expected rows of 1 + N values in a 2-D layout')
    width = dims[1].size
    rows = []
    for k in range(dims[0].size):
        row = msg.data[k * width:(k + 1) * width]
        if any(v not in (0.0, 1.0) for v in row[1:]):
            raise ValueError(f'{SECTION_PLAN.name}: row {k}: states must be 0 or 1')
        if not math.isfinite(row[0]) or (rows and row[0] < rows[-1][0]):
            raise ValueError(f'{SECTION_PLAN.name}: row {k}: its time must be finite and not '
                             f'before the row above')
        rows.append((float(row[0]), tuple(v == 1.0 for v in row[1:])))
    return rows[0][0], rows[0][1], rows[1:]
