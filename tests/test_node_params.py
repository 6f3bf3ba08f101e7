"""The parameters every node of the package has beside its own: ``diagnostics_period_s``
(the period of its /diagnostics status) and, on a node with frame ids, ``frame_prefix``
(REP 105 with several robots: robot_state_publisher's prefix)."""

import json
import time

import pytest
import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter
import shapely

import msg_defs
from sprayer_control.common.params import frame_names, node_params, with_frame_prefix
from sprayer_control.nodes.boom_controller import BoomControllerNode
from sprayer_control.nodes.flow_controller import FlowControllerNode
from sprayer_control.nodes.full_boom_controller import FullBoomControllerNode
from sprayer_control.nodes.rate_controller import RateControllerNode
from sprayer_control.nodes.section_controller import SectionControllerNode
from sprayer_sim.harness.graph import pick_domain_id, SimGraph
from sprayer_sim.nodes.boom_plant import BoomPlantNode
from sprayer_sim.nodes.field_drive import FieldDriveNode
from sprayer_sim.nodes.field_pass import FieldPassNode
from sprayer_sim.nodes.flow_plant import FlowPlantNode
from sprayer_sim.nodes.full_boom_plant import FullBoomPlantNode
from sprayer_sim.nodes.sim_clock import SimClockNode
from sprayer_sim.nodes.sprayer_plant import SprayerPlantNode
from sprayer_sim.nodes.ultrasonic_sensor import UltrasonicSensorNode

PERIOD_S = 0.1
DEFAULT_PERIOD_S = 1.0
COUNT = 12


@pytest.fixture(scope='module')
def field_file(tmp_path_factory):
    path = tmp_path_factory.mktemp('field') / 'field.geojson'
    path.write_text(json.dumps(shapely.geometry.mapping(shapely.box(0.0, 0.0, 30.0, 20.0))))
    return str(path)


def test_every_node_reports_every_diagnostics_period_s():
    """Each node on wall time, asked for a status every 0.1 s, sends 12 in about 1.1 s (at
    the default, 1 s, they take at least 10 s); the rate controller's console counters
    follow the same period. Timed until the 12th rather than counted in a fixed window: on
    a loaded host the graph's one executor runs the timers late, never early."""
    classes = (FlowControllerNode, FlowPlantNode, BoomControllerNode, BoomPlantNode,
               UltrasonicSensorNode, FullBoomControllerNode, FullBoomPlantNode,
               SprayerPlantNode, RateControllerNode, SimClockNode)
    with SimGraph() as graph:
        rec = graph.record([msg_defs.DIAGNOSTICS, msg_defs.CONSOLE_COUNTERS])
        nodes = [graph.add(cls, sim_time=False, params={'diagnostics_period_s': PERIOD_S})
                 for cls in classes]
        wanted = [msg_defs.DIAGNOSTICS_BY_NODE[n.get_name()].status_name(
            n.get_fully_qualified_name()) for n in nodes]

        def names(first=0):
            return [s.name for _, m in rec.messages[msg_defs.DIAGNOSTICS.name][first:]
                    for s in m.status]
        graph.spin_until(lambda: set(wanted) <= set(names()), 10.0)     # all connected
        start = len(rec.messages[msg_defs.DIAGNOSTICS.name])
        counters = len(rec.messages[msg_defs.CONSOLE_COUNTERS.name])

        def counts():
            got = names(start)
            return {**{name: got.count(name) for name in wanted},
                    'counters': len(rec.messages[msg_defs.CONSOLE_COUNTERS.name]) - counters}
        t0 = time.monotonic()
        graph.spin_until(lambda: min(counts().values()) >= COUNT, 30.0, waiting_for=counts)
        elapsed = time.monotonic() - t0
        assert elapsed <= (COUNT - 1) * DEFAULT_PERIOD_S / 2, (elapsed, counts())
        for name, count in counts().items():
            assert count <= elapsed / PERIOD_S + 2, (name, count, elapsed)


@pytest.mark.parametrize('period_s', [0.0, -1.0])
def test_a_diagnostics_period_not_above_zero_stops_the_start(period_s):
    context = Context()
    rclpy.init(context=context, domain_id=pick_domain_id())
    try:
        with pytest.raises(Exception, match='diagnostics_period_s'):
            FlowPlantNode(context=context, parameter_overrides=[
                Parameter('diagnostics_period_s', value=period_s)])
    finally:
        rclpy.try_shutdown(context=context)


def _frames_used(node):
    """The frame ids ``node`` stamps its messages with or takes its inputs from."""
    if isinstance(node, UltrasonicSensorNode):
        return (node._frame_id,)
    if isinstance(node, (FieldDriveNode, FieldPassNode)):
        return node._frames
    if isinstance(node, FullBoomPlantNode):
        return tuple(imu[2] for imu in node._imus.values())
    if isinstance(node, BoomControllerNode):
        return node.supervisor.heights.rules.sources
    if isinstance(node, FullBoomControllerNode):
        return node.supervisor.config['sensor_frame_ids']
    s = node.supervisor                                      # rate and section controllers
    return s.speed.rules.sources + s.poses.rules.sources[0]


def test_frame_prefix_goes_before_every_frame_id_a_node_has(field_file):
    """Every node with frame id parameters declares frame_prefix and uses each of its
    frame ids under it; the others declare none."""
    framed = {UltrasonicSensorNode: {}, FieldDriveNode: {'field_file': field_file},
              FieldPassNode: {}, FullBoomPlantNode: {'imus': True}, BoomControllerNode: {},
              FullBoomControllerNode: {}, RateControllerNode: {},
              SectionControllerNode: {'boundary_file': field_file}}
    with SimGraph() as graph:
        for cls, params in framed.items():
            node = graph.add(cls, sim_time=False, params=dict(params, frame_prefix='left/'))
            names = [n for n in node._parameters if n.endswith(('frame_id', 'frame_ids'))]
            assert names, cls.__name__
            raw = []
            for name in names:
                value = node.get_parameter(name).value
                raw += [value] if isinstance(value, str) else list(value)
            assert set(_frames_used(node)) == {'left/' + f for f in raw}, cls.__name__
        for cls in (FlowControllerNode, FlowPlantNode, BoomPlantNode, SprayerPlantNode):
            assert not graph.add(cls, sim_time=False).has_parameter('frame_prefix')


def test_the_prefix_is_put_before_each_frame_id():
    values = {'vehicle_frame_id': 'base_link', 'sensor_frame_ids': ('a', 'b'), 'gain': 2.0}
    assert with_frame_prefix(values, 'left/') == {
        'vehicle_frame_id': 'left/base_link', 'sensor_frame_ids': ('left/a', 'left/b'),
        'gain': 2.0}
    assert with_frame_prefix(values, '') == values
    from sprayer_sim.nodes.field_drive import FIELD_DRIVE_PARAMS
    assert frame_names(FIELD_DRIVE_PARAMS) == ('map_frame_id', 'vehicle_frame_id')
    assert [s.name for s in node_params(FIELD_DRIVE_PARAMS)][-2:] == [
        'diagnostics_period_s', 'frame_prefix']
