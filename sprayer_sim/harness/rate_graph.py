"""The field pass as a node graph on simulated time: rate_controller, sprayer_plant,
field_pass and sim_clock.

:func:`run_rate_graph` builds the graph in a :class:`~sprayer_sim.harness.graph.SimGraph`,
drives the standard pass of a sprayer and returns the controller's per-step records with
the valve commands and the true flow, so a test can hold it against the ROS-free
:func:`~sprayer_sim.loops.rate_loop.run_field_pass` and ``make bench`` can time it.
"""

from dataclasses import dataclass
import os
import tempfile

import msg_defs
from sprayer_sim.harness.graph import SimGraph
from sprayer_sim.loops.rate_loop import sprayer_config
from sprayer_control.nodes.rate_controller import RateControllerNode
from sprayer_sim.nodes.field_pass import FieldPassNode
from sprayer_sim.nodes.sim_clock import SimClockNode
from sprayer_sim.nodes.sprayer_plant import SprayerPlantNode
from sprayer_sim.plants.sprayer import load_sprayer
from sprayer_sim.scenarios.field_pass import standard_pass


@dataclass
class RateGraphRun:
    """Result of :func:`run_rate_graph`: records (the controller's RateSteps), commands
    ((stamp_ns, duty_pct) of every valve command), true_lpm ({stamp_ns: nozzle flow}), wall_s
    and sim_s (wall and simulated time of the run), ticks and missed (clock ticks and
    lock-step messages missed)."""

    records: list
    commands: list
    true_lpm: dict
    wall_s: float
    sim_s: float
    ticks: int
    missed: int


def run_rate_graph(sprayer='seed_rig', rate_lha=200.0, zone_rate_lha=150.0, duration_s=None,
                   controller=None, wall_timeout_s=300.0, initial_flow_lpm=None):
    """Run the pass of ``sprayer`` through the nodes; ``controller``: rate_controller
    parameter overrides; ``duration_s``: the simulated span (default the whole pass)."""
    spec = load_sprayer(sprayer)
    fp = standard_pass(spec.layout, spec.nozzle, rate_lha, zone_rate_lha)
    duration_s = fp.duration_s if duration_s is None else duration_s
    ts = spec.sample_time_s
    with tempfile.TemporaryDirectory() as tmp, SimGraph() as graph:
        zones = os.path.join(tmp, 'zones.geojson')
        recorder = graph.record([msg_defs.FLOW_VALVE_COMMAND, msg_defs.FLOW_TRUE])
        graph.add(FieldPassNode, params={'sprayer': sprayer, 'rate_lha': rate_lha,
                                         'zone_rate_lha': zone_rate_lha,
                                         'prescription_out': zones})
        params = sprayer_config(spec, rate_lha, prescription_file=zones)
        params.update(controller or {})
        ctrl = graph.add(RateControllerNode, params=params)
        records = []
        ctrl.step_observers.append(records.append)
        graph.add(SprayerPlantNode, params={
            'sprayer': sprayer, 'initial_sections_open': False,
            'initial_flow_lpm': (rate_lha * 8.0 * spec.layout.width_m / 600.0
                                 if initial_flow_lpm is None else initial_flow_lpm)})
        clock = graph.add(SimClockNode, sim_time=False, params={
            'step_s': ts, 'duration_s': float(duration_s), 'start_delay_s': 0.1,
            'lockstep_topics': [msg_defs.FLOW_MEASURED.name, msg_defs.FLOW_VALVE_COMMAND.name,
                                msg_defs.VEHICLE_ODOMETRY.name],
            'lockstep_periods_s': [ts, ts, ts]})
        wall = graph.run_clock(clock, wall_timeout_s)
        msgs = recorder.messages
        commands = [(s, msg_defs.joint_value(msg_defs.FLOW_VALVE_COMMAND, m, 'effort') * 100.0)
                    for s, m in msgs[msg_defs.FLOW_VALVE_COMMAND.name]]
        true = {s: msg_defs.joint_value(msg_defs.FLOW_TRUE, m, 'velocity') * msg_defs.LPM_PER_M3S
                for s, m in msgs[msg_defs.FLOW_TRUE.name]}
        return RateGraphRun(records, commands, true, wall, clock.now_ns / 1e9, clock.ticks,
                            clock.missed)
