"""The full boom's height loop as a node graph on simulated time.

full_boom_controller, full_boom_plant, one ultrasonic_sensor per sensor (in its namespace
``boom_sensor_<i+1>``, with its frame id) and sim_clock in a
:class:`~sprayer_sim.harness.graph.SimGraph`, locked on every namespaced topic;
:func:`run_full_boom_graph` returns the same
:class:`~sprayer_sim.loops.full_boom_loop.FullBoomTrace` as the ROS-free
:func:`~sprayer_sim.loops.full_boom_loop.simulate_full_boom`, from the nodes' samples.
Operator overrides are published on ``boom/override`` just before the tick they apply at.
"""

from dataclasses import dataclass
import math

from builtin_interfaces.msg import Time
import numpy as np
from rclpy.duration import Duration

import msg_defs
from sprayer_control.boom.full_controller import LOOPS
from sprayer_control.boom.full_supervisor import default_frame_ids, OVERRIDE_DIRECTIONS
from sprayer_control.common.params import merged
from sprayer_control.nodes.full_boom_controller import FullBoomControllerNode
from sprayer_sim.faults import lockstep_pauses
from sprayer_sim.harness.graph import SimGraph
from sprayer_sim.loops.full_boom_loop import FullBoomTrace
from sprayer_sim.nodes.full_boom_plant import FullBoomPlantNode
from sprayer_sim.nodes.sim_clock import DISCOVERY_DELAY_S, SimClockNode
from sprayer_sim.nodes.ultrasonic_sensor import UltrasonicSensorNode
from sprayer_sim.plants.full_boom_rig import FULL_BOOM_PLANT_PARAMS
from sprayer_sim.scenarios.schedule import NS_PER_S, to_ns
from sprayer_sim.sensors.ultrasonic import ULTRASONIC_PARAMS

#: Override command -> the direction on ``boom/override`` (None: NaN, automatic).
_DIRECTION = {c: d for d, c in OVERRIDE_DIRECTIONS.items()}


@dataclass
class FullBoomGraphRun:
    """Result of :func:`run_full_boom_graph`: the trace, wall and simulated time [s], clock
    ticks, missed lock-step messages, the nodes' names (``sensor_topics``: each sensor's
    height topic, fully qualified) and the readings of each sensor as received
    (``readings[i]``: (stamp_s, frame_id, range_m))."""

    trace: FullBoomTrace
    wall_s: float
    sim_s: float
    ticks: int
    missed: int
    sensor_topics: tuple
    readings: list


def sensor_configs(sensors, count):
    """The parameter overrides of each of ``count`` sensor nodes: ``sensors`` None, one dict
    for all, or a list of one per sensor; sensor i's seed is i unless given (FullBoom's
    default sensors) and its frame id the controller's default rule."""
    if sensors is None or isinstance(sensors, dict):
        sensors = [dict(sensors or {}) for _ in range(count)]
    if len(sensors) != count:
        raise ValueError(f'{len(sensors)} sensor configs for {count} sensors')
    ids = default_frame_ids(count)
    return [dict({'seed': i, 'frame_id': ids[i]}, **s) for i, s in enumerate(sensors)]


def override_message(t_ns, loop, command):
    """The ``boom/override`` message, stamped ``t_ns``, of ``override(loop, command)``
    (loop a name of LOOPS or 'all'; command 'raise', 'lower', 'stop' or None)."""
    loops = LOOPS if loop == 'all' else (loop,)
    msg = msg_defs.BOOM_OVERRIDE.msg_type()
    msg.header.stamp = Time(sec=t_ns // NS_PER_S, nanosec=t_ns % NS_PER_S)
    msg.name = [msg_defs.CYLINDER_JOINTS[LOOPS.index(k)] for k in loops]
    msg.velocity = [math.nan if command is None else _DIRECTION[command]] * len(loops)
    return msg


def full_boom_clock_params(controller_cfg, plant_cfg, sensor_cfgs, duration_s, targets=None):
    """sim_clock parameters for the full-boom graph: lock step on the cylinders, the valve
    commands, every sensor's true distance and reading, each under its namespace, and the
    IMUs when the plant publishes them."""
    topics = [msg_defs.FULL_BOOM_CYLINDERS.name, msg_defs.FULL_BOOM_VALVE_COMMANDS.name]
    periods = [plant_cfg['sample_time_s'], controller_cfg['sample_time_s']]
    pauses = []
    for i, s in enumerate(sensor_cfgs):
        reading = msg_defs.boom_sensor_topic(i, msg_defs.BOOM_HEIGHT)
        topics += [msg_defs.boom_sensor_topic(i, msg_defs.BOOM_TRUE_HEIGHT), reading]
        periods += [plant_cfg['sample_time_s'], s['period_s']]
        pauses += lockstep_pauses(s['faults'], 'ultrasonic_sensor', reading)
    if plant_cfg['imus']:
        topics += [msg_defs.BOOM_FRAME_IMU.name, msg_defs.CHASSIS_IMU.name]
        periods += [plant_cfg['imu_period_s']] * 2
    params = {'step_s': plant_cfg['sample_time_s'], 'duration_s': float(duration_s),
              'lockstep_topics': topics, 'lockstep_periods_s': periods,
              'start_delay_s': DISCOVERY_DELAY_S}
    if pauses:       # (an empty list parameter would be untyped)
        params['lockstep_pauses'] = pauses
    events = sorted((targets or {}).items())
    if events:
        params.update({'events_time_s': [float(t) for t, _ in events],
                       'events_topic': [msg_defs.BOOM_HEIGHT_SETPOINT.name] * len(events),
                       'events_value': [float(v) for _, v in events]})
    return params


def run_full_boom_graph(controller=None, plant=None, sensors=None, duration_s=5.0,
                        targets=None, overrides=None, wall_timeout_s=120.0, on_built=None):
    """Run the full-boom graph; controller / plant: parameter overrides (dicts; the
    controller's ``sensor_y_m`` is the plant's unless given; the plant publishes the IMUs,
    ``imus``, unless told otherwise when the controller's ``roll_sensing`` is imu); sensors:
    see :func:`sensor_configs` (``faults`` as :mod:`sprayer_sim.faults`).

    targets: {t_s: target height [m]} on ``boom/height_setpoint``; overrides: {t_s: (loop
    or 'all', 'raise' | 'lower' | 'stop' | None)} on ``boom/override``, as
    :func:`~sprayer_sim.loops.full_boom_loop.simulate_full_boom` takes them. on_built:
    optional ``f(graph, nodes)``.
    """
    controller = dict(controller or {})
    plant = dict(plant or {})
    if controller.get('roll_sensing') == 'imu':
        plant.setdefault('imus', True)
    p_cfg = merged(FULL_BOOM_PLANT_PARAMS, plant)
    count = len(p_cfg['sensor_y_m'])
    controller.setdefault('sensor_y_m', p_cfg['sensor_y_m'])
    controller.setdefault('sensor_frame_ids', default_frame_ids(count))
    c_cfg = merged(FullBoomControllerNode.declared_params(), controller)
    s_over = sensor_configs(sensors, count)
    s_cfgs = [merged(ULTRASONIC_PARAMS, s) for s in s_over]
    with SimGraph() as graph:
        rec = graph.record([msg_defs.FULL_BOOM_CYLINDERS, msg_defs.FULL_BOOM_VALVE_COMMANDS])
        ctrl = graph.add(FullBoomControllerNode, params=controller)
        steps = []
        ctrl.step_observers.append(
            lambda r: steps.append((ctrl.get_clock().now().nanoseconds, r,
                                    [s.cylinder_ref_m for s in r.steps],
                                    ctrl.controller.target_m)))
        plant_node = graph.add(FullBoomPlantNode, params=plant)
        samples = []
        plant_node.step_observers.append(
            lambda t, p: samples.append((t, p.nozzle_heights_m.copy(), p.cylinders_m)))
        sensor_nodes, sensor_recs = [], []
        for i, s in enumerate(s_over):
            ns = msg_defs.boom_sensor_namespace(i)
            sensor_nodes.append(graph.add(UltrasonicSensorNode, params=s, namespace=ns))
            sensor_recs.append(graph.record([msg_defs.BOOM_HEIGHT], namespace=ns))
        clock = graph.add(SimClockNode, sim_time=False,
                          params=full_boom_clock_params(c_cfg, p_cfg, s_cfgs, duration_s,
                                                        targets))
        if overrides:
            pub = msg_defs.publisher(clock, msg_defs.BOOM_OVERRIDE)
            pending = sorted((to_ns(t), o) for t, o in overrides.items())

            def publish_overrides(t_ns):
                while pending and pending[0][0] <= t_ns:
                    pub.publish(override_message(t_ns, *pending.pop(0)[1]))
                    pub.wait_for_all_acked(Duration(seconds=1.0))
            clock.before_tick.append(publish_overrides)
        if on_built:
            on_built(graph, {'controller': ctrl, 'plant': plant_node, 'sensors': sensor_nodes,
                             'clock': clock, 'recorder': rec})
        wall = graph.run_clock(clock, wall_timeout_s)
        readings = [[(s / 1e9, m.header.frame_id, m.range)
                     for s, m in r.messages[msg_defs.BOOM_HEIGHT.name]] for r in sensor_recs]
        topics = tuple(r.resolve_topic_name(msg_defs.BOOM_HEIGHT.name) for r in sensor_recs)
        p = list(zip(*samples))
        trace = FullBoomTrace(
            plant={'t_s': np.array(p[0]) / 1e9, 'nozzle_m': np.array(p[1]),
                   'cylinders_m': np.array(p[2])},
            control={'t_s': np.array([t for t, _, _, _ in steps]) / 1e9,
                     'voltages_v': np.array([r.voltages_v for _, r, _, _ in steps]),
                     'modes': np.array([[s.mode for s in r.steps] for _, r, _, _ in steps]),
                     'errors_m': np.array([r.mode_errors_m for _, r, _, _ in steps]),
                     'refs_m': np.array([refs for _, _, refs, _ in steps]),
                     'valid': np.array([r.valid for _, r, _, _ in steps]),
                     'target_m': np.array([t for _, _, _, t in steps])})
        return FullBoomGraphRun(trace, wall, clock.now_ns / 1e9, clock.ticks, clock.missed,
                                topics, readings)
