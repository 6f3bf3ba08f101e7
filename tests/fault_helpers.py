"""Helpers the flow and boom fault tests share: diagnostics, an injector, a message flood."""

import math
import os

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState, Range

import msg_defs
from sprayer_sim.harness.graph import SimGraph


def statuses(recorder, name):
    return [s for _, m in recorder.messages[msg_defs.DIAGNOSTICS.name] for s in m.status
            if s.name == name]


def with_diagnostics(hook_store):
    def hook(graph, nodes):
        hook_store['diag'] = graph.record([msg_defs.DIAGNOSTICS], name='diag_recorder')
        hook_store.update(nodes)
    return hook


class _Injector(Node):
    """Publishes hand-made messages on the contract's topics."""

    def __init__(self, **kwargs):
        super().__init__('injector', **kwargs)
        self.pubs = {t.name: msg_defs.publisher(self, t) for t in msg_defs.TOPICS
                     if t.name != msg_defs.CLOCK.name}


class _Flood(Node):
    """Publishes ``per_tick`` random-field messages on a measurement topic every ``period``
    (drawn from a pool of 200, restamped: building 60 000 messages would dominate)."""

    def __init__(self, topic, per_tick=10, period=0.01, **kwargs):
        super().__init__('flood', **kwargs)
        self.topic, self.per_tick = topic, per_tick
        self.rng = np.random.default_rng(1)
        self.pool = [self._message(None) for _ in range(200)]
        self.pub = msg_defs.publisher(self, topic)
        self.sent = 0
        self.create_timer(period, self._on_timer)

    def _value(self):
        return float(self.rng.choice([math.nan, math.inf, -math.inf, 1e308, -1.0, 0.3,
                                      self.rng.normal(), 2.5e-4]))

    def _message(self, stamp):
        if self.topic.msg_type is Range:
            msg = Range(range=self._value(), min_range=abs(self._value()) % 5,
                        max_range=abs(self._value()) % 5)
        else:
            names = [msg_defs.FLOW_MEASURED.joint, msg_defs.BOOM_CYLINDER.joint, 'x']
            msg = JointState(
                name=[names[int(i)] for i in self.rng.integers(0, 3, self.rng.integers(0, 3))],
                position=[self._value() for _ in range(int(self.rng.integers(0, 3)))],
                velocity=[self._value() for _ in range(int(self.rng.integers(0, 3)))])
        return msg

    def _on_timer(self):
        stamp = self.get_clock().now().to_msg()
        for _ in range(self.per_tick):
            msg = self.pool[self.sent % len(self.pool)]
            msg.header.stamp = stamp
            self.pub.publish(msg)
            self.sent += 1


def _resident_bytes():
    """The process's resident set size, bytes (Linux). Not tracemalloc: tracing every
    allocation triples the flood's run time."""
    with open('/proc/self/statm') as f:
        return int(f.read().split()[1]) * os.sysconf('SC_PAGE_SIZE')


def _flooded_graph(controller_cls, plant_cls, lockstep, flood_topic, duration_s, extra=(),
                   step_s=0.01, per_tick=10):
    from sprayer_sim.nodes.sim_clock import SimClockNode
    marks, steps = [], []
    with SimGraph() as graph:
        ctrl = graph.add(controller_cls)
        graph.add(plant_cls)
        for cls in extra:
            graph.add(cls)
        flood = graph.add(_Flood, topic=flood_topic, per_tick=per_tick, period=step_s)
        clock = graph.add(SimClockNode, sim_time=False, params={
            'step_s': step_s, 'duration_s': duration_s, 'start_delay_s': 0.1,
            'lockstep_topics': [t for t, _ in lockstep],
            'lockstep_periods_s': [p for _, p in lockstep]})

        def observer(*args):
            t_ns = args[0] if isinstance(args[0], int) else args[0].t_ns
            steps.append(t_ns)
            if t_ns in (int(duration_s / 4 * 1e9), int(duration_s * 1e9)):
                marks.append(_resident_bytes())
        ctrl.step_observers.append(observer)
        graph.run_clock(clock, 300.0)
        return flood.sent, steps, marks, ctrl
