"""The boom-height loop as a node graph on simulated time.

boom_controller, boom_plant, ultrasonic_sensor and sim_clock in a
:class:`~sprayer_sim.harness.graph.SimGraph`; :func:`run_boom_graph` returns the same
:class:`~sprayer_sim.loops.boom_loop.BoomTrace` as the ROS-free
:func:`~sprayer_sim.loops.boom_loop.simulate_boom_loop`, assembled from the topics.
"""

from dataclasses import dataclass

import numpy as np

import msg_defs
from sprayer_control.common.params import merged
from sprayer_control.nodes.boom_controller import BoomControllerNode
from sprayer_sim.faults import lockstep_pauses
from sprayer_sim.harness.graph import SimGraph
from sprayer_sim.loops.boom_loop import BoomTrace
from sprayer_sim.nodes.boom_plant import BoomPlantNode
from sprayer_sim.nodes.sim_clock import DISCOVERY_DELAY_S, SimClockNode
from sprayer_sim.nodes.ultrasonic_sensor import UltrasonicSensorNode
from sprayer_sim.plants.boom import BOOM_PLANT_PARAMS
from sprayer_sim.sensors.ultrasonic import ULTRASONIC_PARAMS


@dataclass
class BoomGraphRun:
    """Result of :func:`run_boom_graph`: the trace, wall and simulated time [s], clock
    ticks and missed lock-step messages, and the controller's step wall times [s]."""

    trace: BoomTrace
    wall_s: float
    sim_s: float
    ticks: int
    missed: int
    compute_s: np.ndarray


def boom_clock_params(controller_cfg, plant_cfg, sensor_cfg, duration_s, setpoints=None):
    """sim_clock parameters for the boom graph (lock step on all four stamped topics)."""
    params = {
        'step_s': plant_cfg['sample_time_s'], 'duration_s': float(duration_s),
        'lockstep_topics': [msg_defs.BOOM_CYLINDER.name, msg_defs.BOOM_TRUE_HEIGHT.name,
                            msg_defs.BOOM_HEIGHT.name, msg_defs.BOOM_VALVE_COMMAND.name],
        'lockstep_periods_s': [plant_cfg['sample_time_s'], plant_cfg['sample_time_s'],
                               sensor_cfg['period_s'], controller_cfg['sample_time_s']],
        'start_delay_s': DISCOVERY_DELAY_S,
    }
    pauses = lockstep_pauses(plant_cfg['faults'], 'boom_plant', msg_defs.BOOM_CYLINDER.name) + \
        lockstep_pauses(sensor_cfg['faults'], 'ultrasonic_sensor', msg_defs.BOOM_HEIGHT.name)
    if pauses:       # (an empty list parameter would be untyped)
        params['lockstep_pauses'] = pauses
    events = sorted((setpoints or {}).items())
    if events:
        params.update({'events_time_s': [float(t) for t, _ in events],
                       'events_topic': [msg_defs.BOOM_HEIGHT_SETPOINT.name] * len(events),
                       'events_value': [float(v) for _, v in events]})
    return params


#: The topics a bag of the boom graph holds.
BOOM_BAG_TOPICS = (msg_defs.BOOM_HEIGHT_SETPOINT, msg_defs.BOOM_HEIGHT, msg_defs.BOOM_CYLINDER,
                   msg_defs.BOOM_VALVE_COMMAND, msg_defs.BOOM_TRUE_HEIGHT, msg_defs.DIAGNOSTICS)


def run_boom_graph(controller=None, plant=None, sensor=None, duration_s=10.0, setpoints=None,
                   wall_timeout_s=300.0, on_built=None, clock_extra=None,
                   controller_fails_at_s=None, bag=None):
    """Run the boom graph; controller / plant / sensor: parameter overrides (dicts); faults
    go in ``plant['faults']`` and ``sensor['faults']`` (see :mod:`sprayer_sim.faults`).

    setpoints: {t_s: height_m} scenario events. on_built: optional ``f(graph, nodes)``.
    clock_extra: sim_clock parameters to add or override. controller_fails_at_s: a control
    failure: the controller stops commanding after that control instant. bag: a directory
    to record :data:`BOOM_BAG_TOPICS` to (rosbag2, MCAP storage; see
    :meth:`SimGraph.record`).
    """
    c_cfg = merged(BoomControllerNode.declared_params(), dict(controller or {}))
    p_cfg = merged(BOOM_PLANT_PARAMS, dict(plant or {}))
    s_cfg = merged(ULTRASONIC_PARAMS, dict(sensor or {}))
    with SimGraph() as graph:
        topics = [msg_defs.BOOM_TRUE_HEIGHT, msg_defs.BOOM_CYLINDER, msg_defs.BOOM_HEIGHT]
        if bag is not None:
            topics = list(BOOM_BAG_TOPICS)
        rec = graph.record(topics, bag=bag)
        ctrl = graph.add(BoomControllerNode, params=dict(controller or {}))
        steps = []
        ctrl.step_observers.append(lambda r: steps.append((r.t_ns, r.step, r.compute_s)))
        clock_extra = dict(clock_extra or {})
        if controller_fails_at_s is not None:
            fail_ns = int(round(controller_fails_at_s * 1e9))

            def fail(record):
                if record.t_ns >= fail_ns:
                    next(iter(ctrl.timers)).cancel()       # the control timer
            ctrl.step_observers.append(fail)
            clock_extra['lockstep_pauses'] = clock_extra.get('lockstep_pauses', []) + [
                f'{msg_defs.BOOM_VALVE_COMMAND.name}@{controller_fails_at_s + 1e-3:g}-1e9']
        plant_node = graph.add(BoomPlantNode, params=dict(plant or {}))
        sensor_node = graph.add(UltrasonicSensorNode, params=dict(sensor or {}))
        # The target on its topic from t = 0 (the controller's own, unless the scenario
        # gives one), so that a bag holds what the loop ran to.
        setpoints = {0.0: c_cfg['height_setpoint_m'],
                     **{float(t): v for t, v in (setpoints or {}).items()}}
        params = boom_clock_params(c_cfg, p_cfg, s_cfg, duration_s, setpoints)
        if 'lockstep_pauses' in clock_extra and 'lockstep_pauses' in params:
            clock_extra['lockstep_pauses'] += params['lockstep_pauses']
        clock = graph.add(SimClockNode, sim_time=False, params=dict(params, **clock_extra))
        if on_built:
            on_built(graph, {'controller': ctrl, 'plant': plant_node, 'sensor': sensor_node,
                             'clock': clock, 'recorder': rec})
        wall = graph.run_clock(clock, wall_timeout_s)
        m = rec.messages
        height = {s: msg_defs.joint_value(msg_defs.BOOM_TRUE_HEIGHT, x, 'position')
                  for s, x in m[msg_defs.BOOM_TRUE_HEIGHT.name]}
        # The plant's cylinder samples (a test may publish others on the topic).
        cyl = {s: msg_defs.joint_value(msg_defs.BOOM_CYLINDER, x, 'position')
               for s, x in m[msg_defs.BOOM_CYLINDER.name] if s in height}
        stamps = sorted(height)
        heave, _, ground = (np.broadcast_to(v, (len(stamps),)) for v in
                            plant_node.motion.at(np.array(stamps) / 1e9))
        h = np.array([height[s] for s in stamps])
        trace = BoomTrace(
            plant={'t_s': np.array(stamps) / 1e9, 'height_m': h,
                   'cylinder_m': np.array([cyl.get(s, np.nan) for s in stamps]),
                   'ground_m': ground.copy(),
                   # The sensor height less the vehicle's motion and the ground: the boom's.
                   'tip_m': h - plant_node.plant.height0_m - heave + ground},
            control={'t_s': np.array([t for t, _, _ in steps]) / 1e9,
                     'voltage_v': np.array([s.voltage_v for _, s, _ in steps]),
                     'setpoint_m': np.array([s.setpoint_m for _, s, _ in steps]),
                     'saturated': np.array([s.saturated for _, s, _ in steps], bool),
                     'mode': [s.mode for _, s, _ in steps],
                     'height_m': np.array([np.nan if s.height_m is None else s.height_m
                                           for _, s, _ in steps]),
                     'cylinder_ref_m': np.array([s.cylinder_ref_m for _, s, _ in steps])},
            readings=[(s / 1e9, x.range) for s, x in m[msg_defs.BOOM_HEIGHT.name]])
        return BoomGraphRun(trace, wall, clock.now_ns / 1e9, clock.ticks, clock.missed,
                            np.array([dt for _, _, dt in steps]))
