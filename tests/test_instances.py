"""Several instances: two sprayers (two flow loops, two booms) side by side in one graph,
under namespaces, on one lock-step clock; neither sees the other's data, and each names its
frames under its own frame_prefix (REP 105 with several robots)."""

import numpy as np

import msg_defs
from sprayer_control.nodes.boom_controller import BoomControllerNode
from sprayer_control.nodes.flow_controller import FlowControllerNode
from sprayer_sim.harness.graph import SimGraph
from sprayer_sim.nodes.boom_plant import BoomPlantNode
from sprayer_sim.nodes.flow_plant import FlowPlantNode
from sprayer_sim.nodes.sim_clock import SimClockNode
from sprayer_sim.nodes.ultrasonic_sensor import UltrasonicSensorNode

#: Each sprayer's flow [l/min] and boom height [m] setpoints.
SPRAYERS = {'left': (15.0, 0.8), 'right': (25.0, 1.3)}
LOCKSTEP = ((msg_defs.FLOW_MEASURED, 0.3), (msg_defs.FLOW_VALVE_COMMAND, 0.3),
            (msg_defs.BOOM_CYLINDER, 0.01), (msg_defs.BOOM_TRUE_HEIGHT, 0.01),
            (msg_defs.BOOM_HEIGHT, 0.02), (msg_defs.BOOM_VALVE_COMMAND, 0.01))


def test_two_sprayers_side_by_side_see_only_their_own_data():
    with SimGraph() as graph:
        nodes, recorders = {}, {}
        for ns in SPRAYERS:
            recorders[ns] = graph.record([msg_defs.FLOW_MEASURED, msg_defs.BOOM_TRUE_HEIGHT,
                                          msg_defs.BOOM_HEIGHT, msg_defs.DIAGNOSTICS],
                                         namespace=ns)
            nodes[ns] = {cls: graph.add(cls, namespace=ns) for cls in (
                FlowControllerNode, FlowPlantNode, BoomPlantNode)}
            # The nodes with frame ids, each sprayer's under its prefix (what the launch
            # files' frame_prefix:=auto gives a namespace).
            nodes[ns].update({cls: graph.add(cls, namespace=ns,
                                             params={'frame_prefix': f'{ns}/'})
                              for cls in (BoomControllerNode, UltrasonicSensorNode)})
        events = [(0.0, f'{ns}/{msg_defs.FLOW_SETPOINT.name}', flow / msg_defs.LPM_PER_M3S)
                  for ns, (flow, _) in SPRAYERS.items()] + \
            [(0.0, f'{ns}/{msg_defs.BOOM_HEIGHT_SETPOINT.name}', height)
             for ns, (_, height) in SPRAYERS.items()]
        clock = graph.add(SimClockNode, sim_time=False, params={
            'step_s': 0.01, 'duration_s': 6.0, 'start_delay_s': 0.1,
            'lockstep_topics': [f'{ns}/{t.name}' for ns in SPRAYERS for t, _ in LOCKSTEP],
            'lockstep_periods_s': [p for _ in SPRAYERS for _, p in LOCKSTEP],
            'events_time_s': [e[0] for e in events], 'events_topic': [e[1] for e in events],
            'events_value': [e[2] for e in events]})
        graph.run_clock(clock, 120.0)
        assert clock.missed == 0
        for ns, (flow, height) in SPRAYERS.items():
            flow_node = nodes[ns][FlowControllerNode]
            boom_node = nodes[ns][BoomControllerNode]
            # Each controller holds its own setpoints ...
            assert flow_node.supervisor.setpoint_lpm == flow
            assert boom_node.controller.setpoint_m == height
            # ... and its boom goes to its own height (the other is 0.5 m away).
            heights = [msg_defs.joint_value(msg_defs.BOOM_TRUE_HEIGHT, m, 'position')
                       for _, m in recorders[ns].messages[msg_defs.BOOM_TRUE_HEIGHT.name]]
            assert abs(np.mean(heights[-100:]) - height) < 0.05
            # The flow each controller used is its own plant's reading, not the other's.
            own = {msg_defs.stamp_ns(m): msg_defs.joint_value(msg_defs.FLOW_MEASURED, m,
                                                              'velocity')
                   for _, m in recorders[ns].messages[msg_defs.FLOW_MEASURED.name]}
            used = flow_node.supervisor.last.step.flow_lpm
            stamp = flow_node.supervisor.last.measurement_stamp_ns
            assert used == own[stamp] * msg_defs.LPM_PER_M3S
            # Health under the instance's names.
            names = {(s.name, s.hardware_id) for _, m in
                     recorders[ns].messages[msg_defs.DIAGNOSTICS.name] for s in m.status}
            assert (msg_defs.FLOW_CONTROLLER_DIAGNOSTIC.status_name(f'/{ns}/flow_controller'),
                    f'{ns}/{msg_defs.FLOW_CONTROLLER_DIAGNOSTIC.hardware_id}') in names
            # Each sensor's Range frame under its sprayer's prefix, which is the frame its
            # controller took its heights from (it reached its height on them, above).
            frames = {m.header.frame_id for _, m in
                      recorders[ns].messages[msg_defs.BOOM_HEIGHT.name]}
            assert frames == {f'{ns}/boom_height_sensor'}
            assert boom_node.supervisor.heights.rules.sources == (f'{ns}/boom_height_sensor',)
        left, right = (nodes[ns][FlowControllerNode].supervisor.last.step.flow_lpm
                       for ns in SPRAYERS)
        assert left < right               # 15 and 25 l/min asked: different flows by 6 s
