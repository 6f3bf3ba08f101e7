"""A node whose start fails (a bad parameter) destroys itself before the error leaves its
constructor: left to the garbage collector, the half-built node is finalised after its
context's shutdown, where Fast DDS can hang for ever destroying the participant."""

import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter

from sprayer_control.nodes.boom_controller import BoomControllerNode
from sprayer_control.nodes.flow_controller import FlowControllerNode
from sprayer_control.nodes.full_boom_controller import FullBoomControllerNode
from sprayer_control.nodes.rate_controller import RateControllerNode
from sprayer_control.nodes.section_controller import SectionControllerNode
from sprayer_sim.harness.graph import pick_domain_id
from sprayer_sim.nodes.boom_plant import BoomPlantNode
from sprayer_sim.nodes.field_drive import FieldDriveNode
from sprayer_sim.nodes.field_pass import FieldPassNode
from sprayer_sim.nodes.flow_plant import FlowPlantNode
from sprayer_sim.nodes.full_boom_plant import FullBoomPlantNode
from sprayer_sim.nodes.sim_clock import SimClockNode
from sprayer_sim.nodes.sprayer_plant import SprayerPlantNode
from sprayer_sim.nodes.ultrasonic_sensor import UltrasonicSensorNode

NODE_CLASSES = (FlowControllerNode, BoomControllerNode, FullBoomControllerNode,
                RateControllerNode, SectionControllerNode, FlowPlantNode, BoomPlantNode,
                FullBoomPlantNode, SprayerPlantNode, UltrasonicSensorNode, SimClockNode,
                FieldDriveNode, FieldPassNode)


@pytest.fixture()
def probe():
    """A node in a private context, to list the nodes that context still has."""
    context = Context()
    rclpy.init(context=context, domain_id=pick_domain_id())
    node = Node('probe', context=context)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


@pytest.mark.parametrize('bad', [
    Parameter('diagnostics_period_s', value=0.0),        # refused by the package's own code
    Parameter('use_sim_time', value='yes'),              # refused inside rclpy's Node.__init__
], ids=['package', 'rclpy'])
@pytest.mark.parametrize('node_cls', NODE_CLASSES, ids=lambda cls: cls.__name__)
def test_a_node_whose_start_fails_is_destroyed_before_the_error_leaves(probe, node_cls, bad):
    with pytest.raises(Exception) as refused:
        node_cls(context=probe.context, parameter_overrides=[bad])
    # The error (kept alive here as pytest keeps a failed test's) holds the half-built node.
    assert refused.traceback
    assert probe.get_node_names() == ['probe'], refused.value


@pytest.mark.parametrize('node_cls', [cls for cls in NODE_CLASSES if hasattr(cls, 'SUPERVISOR')],
                         ids=lambda cls: cls.__name__)
def test_a_destroyed_controller_node_leaves_the_graph_at_once(probe, node_cls):
    """Not when the collector finalises it: a managed node's state machine holds its handle."""
    node = node_cls(context=probe.context, parameter_overrides=[
        Parameter('autostart', value=False)])
    assert 'probe' in probe.get_node_names() and len(probe.get_node_names()) == 2
    node.destroy_node()
    assert probe.get_node_names() == ['probe']
