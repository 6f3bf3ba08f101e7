"""SimGraph's waits: the start on the graph's discovery, the end on its last messages."""

import pytest
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64

import msg_defs
from sprayer_sim.harness.graph import pick_domain_id, SimGraph
from sprayer_sim.nodes.sim_clock import SimClockNode

IN, OUT = msg_defs.FLOW_SETPOINT, msg_defs.BOOM_HEIGHT_SETPOINT
DEPTH = QoSProfile(depth=1000)          # reliable, volatile: no message of a burst dropped


class _Relay(Node):
    """Publishes on OUT every value it takes on IN, plus 1000."""

    def __init__(self, **kwargs):
        super().__init__('relay', **kwargs)
        self.pub = self.create_publisher(Float64, OUT.name, DEPTH)
        self.create_subscription(Float64, IN.name,
                                 lambda m: self.pub.publish(Float64(data=m.data + 1000.0)), DEPTH)


class _Source(Node):
    def __init__(self, reliability=ReliabilityPolicy.RELIABLE, **kwargs):
        super().__init__('source', **kwargs)
        self.pub = self.create_publisher(Float64, IN.name,
                                         QoSProfile(depth=1000, reliability=reliability))


@pytest.mark.parametrize('executor', sorted(SimGraph.EXECUTORS))
def test_settling_runs_every_callback_due_and_what_their_messages_cause(executor):
    """A burst published at once, relayed by a second node: once settled, the recorder has
    every relayed value, in order (no wall time waited for: settling waits on the graph)."""
    with SimGraph(executor=executor) as graph:
        rec = graph.record([OUT])
        graph.add(_Relay, sim_time=False)
        source = graph.add(_Source, sim_time=False)
        graph.spin_until(graph.matched, 10.0, waiting_for=lambda: graph.unmatched())
        for k in range(200):
            source.pub.publish(Float64(data=float(k)))
        graph.settle(10.0)
        assert [m.data for _, m in rec.messages[OUT.name]] == [k + 1000.0 for k in range(200)]


def test_a_graph_that_never_matches_fails_naming_the_endpoint():
    """A best-effort publisher never matches a reliable subscription: the clock is held at
    t = 0 and the run fails within its bound, saying which endpoint waits."""
    with SimGraph() as graph:
        graph.add(_Relay, sim_time=False)
        graph.add(_Source, sim_time=False, reliability=ReliabilityPolicy.BEST_EFFORT)
        clock = graph.add(SimClockNode, sim_time=False, params={'duration_s': 0.05})
        with pytest.raises(TimeoutError, match=f'/relay subscription /{IN.name}: 0/1'):
            graph.run_clock(clock, 0.5)
        assert clock.now_ns == 0


def test_the_clock_starts_when_its_harness_says_the_graph_is_matched():
    """With ``discovered`` set, start_delay_s (here 1 h) is not waited for; t stays 0 while
    discovered() is false."""
    matched = []
    with SimGraph() as graph:
        clock = graph.add(SimClockNode, sim_time=False,
                          params={'start_delay_s': 3600.0, 'duration_s': 0.05})
        clock.discovered = lambda: bool(matched)
        for _ in range(10):                                  # the 20 ms pump runs meanwhile
            graph.executor.spin_once(timeout_sec=0.02)
        assert clock.now_ns == 0
        matched.append(True)
        graph.spin_until(lambda: clock.done, 10.0)


class _Producer(Node):
    def __init__(self, **kwargs):
        super().__init__('producer', **kwargs)
        self.pub = msg_defs.publisher(self, msg_defs.FLOW_MEASURED)


class _Consumer(Node):
    def __init__(self, **kwargs):
        super().__init__('consumer', **kwargs)
        msg_defs.subscription(self, msg_defs.FLOW_MEASURED, lambda msg: None)


def test_the_clock_waits_for_the_consumers_lockstep_subscribers_asks_for():
    """A producer alone is not enough when the topic's reader is asked for: t stays 0 (and
    the clock waiting) until a second subscription besides the clock's own is there; a
    list of the wrong length or a fraction is refused."""
    topic = msg_defs.FLOW_MEASURED.name
    params = {'start_delay_s': 0.0, 'lockstep_topics': [topic], 'lockstep_periods_s': [0.01],
              'lockstep_subscribers': [1.0]}
    with SimGraph() as graph:
        clock = graph.add(SimClockNode, sim_time=False, params=params)
        graph.add(_Producer, sim_time=False)
        graph.spin_until(lambda: clock.count_publishers(topic) > 0, 10.0)
        for _ in range(15):                                  # the 20 ms pump runs meanwhile
            graph.executor.spin_once(timeout_sec=0.02)
        assert clock._state == 'waiting'
        graph.add(_Consumer, sim_time=False)
        graph.spin_until(lambda: clock._state == 'running', 10.0)
    for bad in ([1.0, 1.0], [0.5]):
        with SimGraph() as graph, pytest.raises(ValueError, match='lockstep_subscribers'):
            graph.add(SimClockNode, sim_time=False,
                      params=dict(params, lockstep_subscribers=bad))


def test_each_share_of_the_domain_ids_is_its_own_and_a_bad_share_is_named(monkeypatch):
    """Two pytest-xdist workers ('0/2', '1/2') never pick the same id; a share with no id
    in the range, or not a share, is refused with its name (not a ZeroDivisionError)."""
    picked = {}
    for share in ('0/2', '1/2'):
        monkeypatch.setenv('SPRAYER_DOMAIN_SHARE', share)
        picked[share] = {pick_domain_id(150, 199) for _ in range(200)}
    assert picked['0/2'] and picked['1/2'] and not picked['0/2'] & picked['1/2']
    assert all(150 <= d <= 199 for ids in picked.values() for d in ids)
    for bad in ('64/64', '2/64x', '-1/2'):
        monkeypatch.setenv('SPRAYER_DOMAIN_SHARE', bad)
        with pytest.raises(ValueError, match='SPRAYER_DOMAIN_SHARE'):
            pick_domain_id(150, 199)
    monkeypatch.setenv('SPRAYER_DOMAIN_SHARE', '60/64')
    with pytest.raises(ValueError, match='SPRAYER_DOMAIN_SHARE'):
        pick_domain_id(150, 199)
