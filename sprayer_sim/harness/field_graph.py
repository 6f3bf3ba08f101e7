"""The whole field as a node graph on simulated time: field_drive, section_controller,
rate_controller, sprayer_plant and sim_clock.

:func:`field_graph_params` gives every node's parameters for a field, a sprayer and a
speed; ``launch/field_sim.launch.py`` starts the executables with them and
:func:`run_field_graph` runs the same graph in one process (a
:class:`~sprayer_sim.harness.graph.SimGraph`) and returns what it published, so a test can
hold the nodes against the ROS-free core (:mod:`sprayer_sim.loops.field_run`).

The field is read as ``sprayer-field-run --field`` reads it (a WGS 84 file projected
around its centre); its boundary and prescription are written in that local frame as
GeoJSON into a working folder, for the section controller's ``boundary_file`` and the rate
controller's ``prescription_file``, so every node works in one frame.
"""

from dataclasses import dataclass
import json
import math
import os
import tempfile

import numpy as np
import shapely

import msg_defs
from sprayer_sim.loops.field_run import FIELD_RESOLUTION_M, SECTION_PERIOD_S, spray_latencies_s
from sprayer_sim.loops.rate_loop import sprayer_config
from sprayer_sim.nodes.field_drive import field_drive
from sprayer_sim.nodes.sim_clock import DISCOVERY_DELAY_S
from sprayer_sim.plants.sprayer import load_sprayer

#: The nodes of the graph, in the order they are started (the clock last).
FIELD_NODES = ('field_drive', 'section_controller', 'rate_controller', 'sprayer_plant',
               'sim_clock')
#: Per lock-step topic, the graph's nodes that read it (the sim clock aside): the clock
#: starts once each is connected, so no controller begins without the pose or the
#: sections it runs on (in separate processes discovery can take seconds), and then waits
#: DISCOVERY_DELAY_S (the in-process run waits for its own match check instead): without
#: it, field_drive matched the two controllers 0.9 s of wall time after the clock started,
#: and the controllers ran the first 14 s of simulated time without a pose.
CONSUMERS = {msg_defs.FLOW_MEASURED.name: 1,          # rate_controller
             msg_defs.FLOW_VALVE_COMMAND.name: 1,     # sprayer_plant
             msg_defs.VEHICLE_ODOMETRY.name: 2,       # section_controller, rate_controller
             msg_defs.SECTION_STATES.name: 2}         # rate_controller, sprayer_plant


def _ros_value(value):
    return list(value) if isinstance(value, tuple) else value


def field_graph_params(field_file='demo', sprayer='seed_rig', speed_kmh=12.0, work_dir='.',
                       rate_lha=200.0, duration_s=0.0, section_period_s=SECTION_PERIOD_S):
    """{node name: {parameter: value}} of the field graph (:data:`FIELD_NODES`) on
    ``field_file`` ('demo' or a boundary file) with ``sprayer`` at ``speed_kmh`` [km/h],
    ``rate_lha`` [l/ha] where the field has no prescription; the local boundary and
    prescription GeoJSON are written into ``work_dir``. ``duration_s`` [s]: the simulated
    span, 0 for the whole path. ``section_period_s`` [s]: the section controller's and
    field_drive's period (the nodes' default, as the ROS-free field run's; the sprayer's
    sample time must be a multiple of it). Every node but the clock on ``use_sim_time``."""
    spec = load_sprayer(sprayer)
    drive, boundary, prescription = field_drive(field_file, spec, speed_kmh)
    os.makedirs(work_dir, exist_ok=True)
    boundary_file = os.path.join(work_dir, 'field_boundary.geojson')
    with open(boundary_file, 'w', encoding='utf-8') as f:
        json.dump({'type': 'FeatureCollection', 'features': [
            {'type': 'Feature', 'properties': {},
             'geometry': shapely.geometry.mapping(boundary)}]}, f)
    rate = sprayer_config(spec, rate_lha)
    if prescription is not None:
        rate['prescription_file'] = os.path.join(work_dir, 'field_prescription.geojson')
        prescription.to_geojson(rate['prescription_file'])
    ts = spec.sample_time_s
    # The ROS-free field run's look-ahead: an open is looked ahead by its valve's latency and
    # the refill of its line, so the dry strip lies over the covered side of the edge.
    latencies = spray_latencies_s(spec, rate_lha, speed_kmh)
    sections = {
        'section_nozzles': rate['section_nozzles'], 'nozzle_spacing_m': spec.layout.spacing_m,
        'sample_time_s': float(section_period_s), 'boundary_file': boundary_file,
        'coverage_resolution_m': FIELD_RESOLUTION_M,
        'section_open_latency_s': latencies[0], 'section_close_latency_s': latencies[1],
        # Far enough for the GPC's horizon after the valves' latency.
        'plan_horizon_s': (rate['n2'] + 1) * ts + max(latencies)}
    # The section controller and field_drive (its pose and master switch) step every
    # section period, the rate loop and the plant every sample time, a multiple of it.
    section_period_s = float(section_period_s)
    if abs(ts / section_period_s - round(ts / section_period_s)) > 1e-9:
        raise ValueError(f'{sprayer}: sample time {ts:g} s is no multiple of the section '
                         f'period {section_period_s:g} s')
    periods = {msg_defs.FLOW_MEASURED.name: ts, msg_defs.FLOW_VALVE_COMMAND.name: ts,
               msg_defs.VEHICLE_ODOMETRY.name: section_period_s,
               msg_defs.SECTION_STATES.name: section_period_s}
    span = drive.duration_s if not duration_s else min(float(duration_s), drive.duration_s)
    # The last tick on the path: past its end the vehicle stands, a speed step the
    # controllers would refuse.
    span = math.floor(span / ts + 1e-9) * ts
    params = {
        'field_drive': {'sprayer': sprayer, 'field_file': field_file,
                        'speed_kmh': float(speed_kmh), 'rate_lha': float(rate_lha),
                        'period_s': section_period_s},
        'section_controller': sections,
        'rate_controller': rate,
        'sprayer_plant': {'sprayer': sprayer, 'initial_sections_open': False,
                          'initial_flow_lpm': rate_lha * speed_kmh * spec.layout.width_m
                          / 600.0},
        'sim_clock': {'use_sim_time': False, 'step_s': section_period_s,
                      'duration_s': float(span),
                      'start_delay_s': DISCOVERY_DELAY_S,
                      'lockstep_topics': list(periods),
                      'lockstep_periods_s': list(periods.values()),
                      'lockstep_subscribers': [float(CONSUMERS[t]) for t in periods]},
    }
    for name in FIELD_NODES[:-1]:
        params[name]['use_sim_time'] = True
    return {name: {k: _ros_value(v) for k, v in p.items()} for name, p in params.items()}


@dataclass
class FieldGraphRun:
    """Result of :func:`run_field_graph`: messages ({topic name: [(stamp_ns, msg)]} of
    :data:`RECORDED`), params (each node's, :func:`field_graph_params`), the nodes
    ({name: node}), wall_s and sim_s (wall and simulated time of the run), ticks and
    missed (clock ticks and lock-step messages missed), readers ({topic name: the graph's
    subscriptions to it, the clock's aside}, taken before the run)."""

    messages: dict
    params: dict
    nodes: dict
    wall_s: float
    sim_s: float
    ticks: int
    missed: int
    readers: dict

    def figures(self):
        """The run's figures: simulated and wall time [s], ticks, lock-step messages missed;
        the section controller's coverage (area_ha, overlap_pct, skip_pct, outside_pct of
        the field's area); section_switches commanded; the plant's nozzles_l and refill_l
        and the rate controller's counted_l and counted_ha (console)."""
        coverage = self.nodes['section_controller'].supervisor.controller.coverage.summary()
        console = self.nodes['rate_controller'].supervisor.console.values()
        volumes = self.nodes['sprayer_plant'].plant.volumes_l
        states = np.array([msg_defs.section_states(m) for _, m in
                           self.messages[msg_defs.SECTION_STATES.name]], dtype=bool)
        return {
            'sim_s': round(self.sim_s, 3), 'wall_s': round(self.wall_s, 2),
            'ticks': self.ticks, 'missed': self.missed,
            'area_ha': round(coverage['field_m2'] / 1e4, 4),
            'overlap_pct': round(coverage['overlap_pct'], 3),
            'skip_pct': round(coverage['skip_pct'], 3),
            'outside_pct': round(coverage['outside_pct'], 3),
            'section_switches': int(np.sum(np.any(np.diff(states, axis=0), axis=1))),
            'nozzles_l': round(volumes['nozzles'], 2), 'refill_l': round(volumes['refill'], 2),
            'counted_l': round(console['volume_applied_l'], 2),
            'counted_ha': round(console['area_sprayed_ha'], 4),
        }


#: The topics :func:`run_field_graph` records.
RECORDED = (msg_defs.VEHICLE_ODOMETRY, msg_defs.SECTION_STATES, msg_defs.SECTION_OVERRIDE,
            msg_defs.FLOW_TRUE, msg_defs.FLOW_MEASURED, msg_defs.CONSOLE_COUNTERS,
            msg_defs.FIELD_GUIDANCE)


def run_field_graph(field_file='demo', sprayer='seed_rig', speed_kmh=12.0, duration_s=0.0,
                    rate_lha=200.0, wall_timeout_s=300.0, section_period_s=SECTION_PERIOD_S):
    """Run the field graph (:func:`field_graph_params`, ``section_period_s`` [s] its
    section controller's period) for ``duration_s`` of simulated time (0: the whole path)
    in one process; returns :class:`FieldGraphRun` (the nodes destroyed: read their
    attributes, not their topics)."""
    from sprayer_control.nodes.rate_controller import RateControllerNode
    from sprayer_control.nodes.section_controller import SectionControllerNode
    from sprayer_sim.harness.graph import SimGraph
    from sprayer_sim.nodes.field_drive import FieldDriveNode
    from sprayer_sim.nodes.sim_clock import SimClockNode
    from sprayer_sim.nodes.sprayer_plant import SprayerPlantNode
    classes = {'field_drive': FieldDriveNode, 'section_controller': SectionControllerNode,
               'rate_controller': RateControllerNode, 'sprayer_plant': SprayerPlantNode,
               'sim_clock': SimClockNode}
    with tempfile.TemporaryDirectory() as tmp, SimGraph() as graph:
        params = field_graph_params(field_file, sprayer, speed_kmh, tmp, rate_lha, duration_s,
                                    section_period_s)
        recorder = graph.record(list(RECORDED))
        nodes = {}
        for name in FIELD_NODES:
            p = dict(params[name])
            nodes[name] = graph.add(classes[name], sim_time=p.pop('use_sim_time'), params=p)
        readers = {}
        for name in FIELD_NODES[:-1]:
            for sub in nodes[name].subscriptions:
                topic = sub.topic_name.lstrip('/')
                readers[topic] = readers.get(topic, 0) + 1
        clock = nodes['sim_clock']
        wall = graph.run_clock(clock, wall_timeout_s)
        return FieldGraphRun(recorder.messages, params, nodes, wall, clock.now_ns / 1e9,
                             clock.ticks, clock.missed, readers)
