"""The flow loop as a node graph on simulated time: flow_controller, flow_plant, sim_clock.

:func:`run_flow_graph` builds the graph in a :class:`~sprayer_sim.harness.graph.SimGraph`, plays a
setpoint schedule, and returns the same :class:`~sprayer_sim.loops.flow_loop.FlowTrace` as the
ROS-free :func:`~sprayer_sim.loops.flow_loop.simulate_flow_loop`, assembled from the topics and
from the controller's per-step records.
"""

from dataclasses import dataclass
import math

import msg_defs
from sprayer_control.common.params import merged
from sprayer_control.nodes.flow_controller import FlowControllerNode
from sprayer_sim.faults import lockstep_pauses
from sprayer_sim.harness.graph import SimGraph
from sprayer_sim.loops.flow_loop import trace_from_rows, trace_row
from sprayer_sim.nodes.flow_plant import FlowPlantNode
from sprayer_sim.nodes.sim_clock import DISCOVERY_DELAY_S, SimClockNode
from sprayer_sim.plants.flow import FLOW_PLANT_PARAMS
from sprayer_sim.scenarios.schedule import SEED_FLOW_DURATION_S, SEED_FLOW_SETPOINT_LPM


@dataclass
class FlowGraphRun:
    """Result of :func:`run_flow_graph`.

    trace: FlowTrace at the control instants; commands: (stamp_ns, duty_pct) of every
    published valve command; wall_s: wall time of the simulated run; sim_s: simulated time;
    ticks, missed: clock ticks and lock-step messages missed; records: the controller's
    StepRecords.
    """

    trace: object
    commands: list
    wall_s: float
    sim_s: float
    ticks: int
    missed: int
    records: list


def clock_params(controller_cfg, plant_cfg, setpoint_lpm, duration_s):
    """sim_clock parameters for the flow graph: lock-step on the measurement and command."""
    ts_c = controller_cfg['sample_time_s']
    ts_p = plant_cfg['sample_time_s']
    events = [(t, v / msg_defs.LPM_PER_M3S) for t, v in setpoint_lpm.events]
    params = {
        'step_s': min(ts_c, ts_p), 'duration_s': float(duration_s),
        'lockstep_topics': [msg_defs.FLOW_MEASURED.name, msg_defs.FLOW_VALVE_COMMAND.name],
        'lockstep_periods_s': [ts_p, ts_c], 'start_delay_s': DISCOVERY_DELAY_S,
        'events_time_s': [t for t, _ in events],
        'events_topic': [msg_defs.FLOW_SETPOINT.name] * len(events),
        'events_value': [v for _, v in events],
    }
    pauses = lockstep_pauses(plant_cfg['faults'], 'flow_plant', msg_defs.FLOW_MEASURED.name)
    if pauses:      # (an empty list parameter would be untyped)
        params['lockstep_pauses'] = pauses
    return params


#: The topics a bag of the flow graph holds.
FLOW_BAG_TOPICS = (msg_defs.FLOW_SETPOINT, msg_defs.FLOW_MEASURED, msg_defs.FLOW_VALVE_COMMAND,
                   msg_defs.FLOW_TRUE, msg_defs.DIAGNOSTICS)


def run_flow_graph(controller=None, plant=None, setpoint_lpm=SEED_FLOW_SETPOINT_LPM,
                   duration_s=SEED_FLOW_DURATION_S, wall_timeout_s=120.0, on_built=None,
                   clock_extra=None, bag=None):
    """Run the flow graph; ``controller`` / ``plant``: parameter overrides (dicts); faults
    go in ``plant['faults']`` (see :mod:`sprayer_sim.faults`).

    on_built: optional ``f(graph, nodes)`` called once the graph exists, before it runs
    (nodes: dict with 'controller', 'plant', 'clock', 'recorder'). clock_extra: sim_clock
    parameters to add or override. bag: a directory to record :data:`FLOW_BAG_TOPICS` to
    (rosbag2, MCAP storage; see :meth:`SimGraph.record`).
    """
    c_cfg = merged(FlowControllerNode.declared_params(), dict(controller or {}))
    p_cfg = merged(FLOW_PLANT_PARAMS, dict(plant or {}))
    with SimGraph() as graph:
        topics = [msg_defs.FLOW_MEASURED, msg_defs.FLOW_TRUE, msg_defs.FLOW_VALVE_COMMAND]
        if bag is not None:
            topics = list(FLOW_BAG_TOPICS)
        recorder = graph.record(topics, bag=bag)
        ctrl = graph.add(FlowControllerNode, params=dict(controller or {}))
        records = []
        ctrl.step_observers.append(records.append)
        plant_node = graph.add(FlowPlantNode, params=dict(plant or {}))
        clock = graph.add(SimClockNode, sim_time=False, params=dict(
            clock_params(c_cfg, p_cfg, setpoint_lpm, duration_s), **(clock_extra or {})))
        nodes = {'controller': ctrl, 'plant': plant_node, 'clock': clock, 'recorder': recorder}
        if on_built:
            on_built(graph, nodes)
        wall = graph.run_clock(clock, wall_timeout_s)
        msgs = recorder.messages
        true = {s: msg_defs.joint_value(msg_defs.FLOW_TRUE, m, 'velocity') * msg_defs.LPM_PER_M3S
                for s, m in msgs[msg_defs.FLOW_TRUE.name]}
        meas = {s: msg_defs.joint_value(msg_defs.FLOW_MEASURED, m, 'velocity') *
                msg_defs.LPM_PER_M3S for s, m in msgs[msg_defs.FLOW_MEASURED.name]}
        commands = [(s, msg_defs.joint_value(msg_defs.FLOW_VALVE_COMMAND, m, 'effort') * 100.0)
                    for s, m in msgs[msg_defs.FLOW_VALVE_COMMAND.name]]
        rows = [trace_row(rec.t_ns, rec.step, true.get(rec.t_ns, math.nan),
                          meas.get(rec.t_ns, math.nan), rec.compute_s) for rec in records]
        return FlowGraphRun(trace_from_rows(rows), commands, wall, clock.now_ns / 1e9,
                            clock.ticks, clock.missed, records)
