"""Bad input both loops' nodes survive alike: wrong-type parameters, clock pauses and jumps."""

import math

import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock

import msg_defs
from sprayer_control.nodes.boom_controller import BoomControllerNode
from sprayer_control.nodes.flow_controller import FlowControllerNode
from sprayer_sim.harness.graph import SimGraph
from sprayer_sim.nodes.flow_plant import FlowPlantNode


# --- setpoints and parameters -----------------------------------------------------------

@pytest.mark.parametrize('node_cls, name, value', [
    (FlowControllerNode, 'lambda', 'one'), (FlowControllerNode, 'nu', 2.5),
    (FlowControllerNode, 'solver', 3), (FlowControllerNode, 't_filter', 'x'),
    (BoomControllerNode, 'kp', 'fast'), (BoomControllerNode, 'anti_windup', 1.0)])
def test_a_parameter_of_the_wrong_type_is_rejected_with_a_reason(node_cls, name, value):
    with SimGraph() as graph:
        node = graph.add(node_cls, sim_time=False)
        before = node.get_parameter(name).value
        result, = node.set_parameters([Parameter(name, value=value)])
        assert not result.successful and result.reason
        assert node.get_parameter(name).value == before


# --- the clock --------------------------------------------------------------------------

class _Clock(Node):
    def __init__(self, **kwargs):
        super().__init__('fake_clock', **kwargs)
        self.pub = msg_defs.publisher(self, msg_defs.CLOCK)

    def send(self, t_s):
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(int(round(t_s * 1e9)), 10 ** 9)
        self.pub.publish(msg)


def test_clock_pauses_and_jumps_are_survived():
    with SimGraph() as graph:
        rec = graph.record([msg_defs.FLOW_VALVE_COMMAND, msg_defs.BOOM_VALVE_COMMAND])
        graph.add(FlowControllerNode)
        graph.add(FlowPlantNode)
        graph.add(BoomControllerNode)
        clock = graph.add(_Clock, sim_time=False)
        graph.spin_until(lambda: clock.count_subscribers(msg_defs.CLOCK.name) >= 4, 10.0)
        # Steady, a pause, a jump forward of 1000 s, a jump back of 500 s, steady again.
        times = [0.1 * k for k in range(1, 60)] + [5.9] * 20 + \
            [1005.9 + 0.1 * k for k in range(30)] + [505.0 + 0.1 * k for k in range(30)]
        for t in times:
            clock.send(t)
            graph.spin_until(lambda: True, 1.0)
            for _ in range(3):
                graph.executor.spin_once(timeout_sec=0.005)
        flow = [m for _, m in rec.messages[msg_defs.FLOW_VALVE_COMMAND.name]]
        boom = [m for _, m in rec.messages[msg_defs.BOOM_VALVE_COMMAND.name]]
        # No burst of catch-up commands: at most one per clock message the nodes saw.
        assert 0 < len(flow) <= len(times) and 0 < len(boom) <= len(times)
        for m in flow + boom:
            assert math.isfinite(m.effort[0])
        assert max(abs(m.effort[0]) for m in flow) <= 1.0
