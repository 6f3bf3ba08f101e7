"""The sprayer_plant node publishes the valve's position sensor where the sprayer has one.

Each test's nodes run in a namespace of their own: the graph's DDS domain
(``pick_domain_id``, 1..101) can be another process's at the same time, another test run on
this machine, whose sprayer_plant would otherwise be counted and recorded with this one.
"""

import threading
import uuid

import pytest
from rclpy.duration import Duration
from rclpy.node import Node

import msg_defs
from sprayer_sim.harness.graph import SimGraph
from sprayer_sim.nodes.sprayer_plant import SprayerPlantNode
from sprayer_sim.plants.sprayer import load_sprayer, operating_position


def _namespace():
    """A namespace no other graph on the machine uses."""
    return 'test_' + uuid.uuid4().hex[:12]


def _run(sprayer, flow_lpm, domain_id=None, others=0):
    """The plant's messages, its count of valve position publishers (in its namespace) and
    the un-namespaced topic's, as the plant's participant sees them; ``others``: the
    sprayer_plant nodes of other graphs on the domain to see before it records on."""
    namespace = _namespace()
    with SimGraph(domain_id=domain_id) as graph:
        node = graph.add(SprayerPlantNode, sim_time=False, namespace=namespace,
                         params={'sprayer': sprayer, 'initial_flow_lpm': flow_lpm})
        rec = graph.record([msg_defs.VALVE_POSITION, msg_defs.FLOW_PRESSURE],
                           namespace=namespace)
        graph.spin_until(lambda: [n for n, _ in node.get_node_names_and_namespaces()].count(
            SprayerPlantNode.NODE_NAME) > others, 30.0)
        pressures = rec.messages[msg_defs.FLOW_PRESSURE.name]
        start = len(pressures)
        graph.spin_until(lambda: len(pressures) >= start + 3, 20.0)
        publishers = node.count_publishers(msg_defs.VALVE_POSITION.name)
        outside = node.count_publishers('/' + msg_defs.VALVE_POSITION.name)
        return rec.messages, publishers, outside


def test_the_seed_rigs_encoder_is_published():
    spec = load_sprayer('seed_rig')
    messages, publishers, _ = _run('seed_rig', 15.0)
    assert publishers == 1
    positions = messages[msg_defs.VALVE_POSITION.name]
    assert len(positions) >= 2
    # At rest where 15 l/min pass, duty 0 (no command): the plunger holds there.
    expected = operating_position(spec, 15.0) * spec.valve_travel_rad
    for _, msg in positions:
        assert msg_defs.joint_value(msg_defs.VALVE_POSITION, msg, 'position') == \
            pytest.approx(expected, rel=1e-9)


def test_a_plant_of_another_graph_on_the_same_domain_is_neither_counted_nor_recorded():
    """Another graph (another participant, as another process's) on the test's DDS domain
    with a seed rig plant of its own at 25 l/min, publishing: the test's plant is the only
    publisher it counts, and every position it records is its own, at 15 l/min."""
    spec = load_sprayer('seed_rig')
    with SimGraph() as other:
        other.add(SprayerPlantNode, sim_time=False,
                  params={'sprayer': 'seed_rig', 'initial_flow_lpm': 25.0})
        stop = threading.Event()

        def spin():
            while not stop.is_set():
                other.executor.spin_once(timeout_sec=0.05)
        spinner = threading.Thread(target=spin)
        spinner.start()
        try:
            messages, publishers, outside = _run('seed_rig', 15.0, domain_id=other.domain_id,
                                                 others=1)
        finally:
            stop.set()
            spinner.join()
    # The intruder was there (the test's participant saw it outside the namespace).
    assert outside == 1 and publishers == 1
    expected = operating_position(spec, 15.0) * spec.valve_travel_rad
    assert expected != pytest.approx(operating_position(spec, 25.0) * spec.valve_travel_rad)
    positions = messages[msg_defs.VALVE_POSITION.name]
    assert len(positions) >= 2
    for _, msg in positions:
        assert msg_defs.joint_value(msg_defs.VALVE_POSITION, msg, 'position') == \
            pytest.approx(expected, rel=1e-9)


def test_a_valve_without_a_sensor_publishes_nothing():
    assert not load_sprayer('field_24m').valve_position_sensor
    messages, publishers, _ = _run('field_24m', 96.0)
    assert publishers == 0 and messages[msg_defs.VALVE_POSITION.name] == []


class _Sections(Node):
    def __init__(self, **kwargs):
        super().__init__('sections_source', **kwargs)
        self.pub = msg_defs.publisher(self, msg_defs.SECTION_STATES)


def test_section_states_stamped_before_the_newest_are_refused_and_counted():
    """States stamped 1 s before the newest kept (a replayed bag, a second publisher) do
    not switch the valves: refused as out of order, counted on /diagnostics; a wrong
    number of entries is refused too; a newer stamp switches again."""
    namespace = _namespace()
    with SimGraph() as graph:
        node = graph.add(SprayerPlantNode, sim_time=False, namespace=namespace,
                         params={'sprayer': 'seed_rig', 'diagnostics_period_s': 0.1})
        src = graph.add(_Sections, sim_time=False, namespace=namespace)
        rec = graph.record([msg_defs.DIAGNOSTICS])
        commanded = []
        switch = node.plant.command_sections
        node.plant.command_sections = lambda states, t_s: (commanded.append((states, t_s)),
                                                           switch(states, t_s))
        graph.spin_until(lambda: node.count_publishers(msg_defs.SECTION_STATES.name) > 0, 10.0)
        now = src.get_clock().now()
        newest = (True, False, True, True)

        def send_until(states, stamp, done):
            def check():
                if not done():
                    src.pub.publish(msg_defs.section_states_msg(stamp.to_msg(), states))
                return done()
            graph.spin_until(check, 10.0)
        send_until(newest, now, lambda: commanded)
        # A message may be sent more than once (until it is seen): a repeat of the newest
        # stamp is taken again, so the valves' commands are compared as a set.
        first = {(newest, now.nanoseconds * 1e-9)}

        def refused(reason):
            # Or passed on to the valves, as before the refusal was made.
            return lambda: set(commanded) != first or node.sections.rejected.get(reason)
        older = now - Duration(seconds=1.0)
        send_until((False,) * 4, older, refused('out_of_order'))
        assert set(commanded) == first
        send_until((True,) * 3, now, refused('wrong_length'))
        assert set(commanded) == first
        assert node.rejected_sections == sum(node.sections.rejected.values()) >= 2
        later = now + Duration(seconds=0.3)
        send_until((False,) * 4, later, lambda: commanded[-1][0] == (False,) * 4)
        status = msg_defs.SPRAYER_PLANT_DIAGNOSTIC.status_name(node.get_fully_qualified_name())

        def reported():
            # The newest status, once it counts every refusal made (sent every 0.1 s).
            for _, msg in rec.messages[msg_defs.DIAGNOSTICS.name][::-1]:
                for st in msg.status:
                    if st.name == status:
                        values = {v.key: v.value for v in st.values}
                        counts = (str(node.sections.rejected['out_of_order']),
                                  str(node.rejected_sections))
                        return counts == (values.get('rejected_sections_out_of_order'),
                                          values['rejected_messages'])
        graph.spin_until(reported, 10.0)
