"""Run a node graph in one process on simulated time, for tests, demos and notebooks.

:class:`SimGraph` gives the graph its own rclpy context on an isolated DDS domain with
localhost-only discovery, one single-threaded executor, and a :class:`Recorder` that keeps
every message of the topics asked for. Nodes talk over real DDS topics, exactly as when
started one per process with ``ros2 run``.
"""

import itertools
import os
import time

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile

import msg_defs

_domain_counter = itertools.count()


def pick_domain_id():
    """A DDS domain id in 1..101 that differs between processes and between graphs."""
    return (os.getpid() * 7 + next(_domain_counter)) % 101 + 1


class Recorder(Node):
    """Subscribes to topics of the contract and keeps ``(stamp_ns, msg)`` per topic name.

    The stamp is ``header.stamp`` when the message has one, else the receive time on the
    node's (simulated) clock.
    """

    def __init__(self, topics, name='recorder', **kwargs):
        super().__init__(name, **kwargs)
        self.messages = {}
        for topic in topics:
            self.messages[topic.name] = []
            qos = QoSProfile(history=topic.qos.history, depth=10000,
                             reliability=topic.qos.reliability, durability=topic.qos.durability)
            self.create_subscription(topic.msg_type, topic.name,
                                     lambda msg, n=topic.name: self._on(n, msg), qos)

    def _on(self, name, msg):
        stamp = msg_defs.stamp_ns(msg) if hasattr(msg, 'header') else \
            self.get_clock().now().nanoseconds
        self.messages[name].append((stamp, msg))


class SimGraph:
    """A node graph in a private context. Use as a context manager.

    domain_id: DDS domain (default :func:`pick_domain_id`); discovery is limited to
    localhost unless ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is already set. executor: 'events'
    (rclpy's EventsExecutor, 3-4x faster here) or 'single' (SingleThreadedExecutor, what
    ``rclpy.spin`` uses); both run the graph to the same result.
    """

    EXECUTORS = {'events': EventsExecutor, 'single': SingleThreadedExecutor}

    def __init__(self, domain_id=None, executor='events'):
        if executor not in self.EXECUTORS:
            raise ValueError(f'executor must be one of {sorted(self.EXECUTORS)}')
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        self.domain_id = pick_domain_id() if domain_id is None else domain_id
        self.context = Context()
        rclpy.init(context=self.context, domain_id=self.domain_id)
        self.executor = self.EXECUTORS[executor](context=self.context)
        self.nodes = []

    def add(self, node_cls, *, sim_time=True, params=None, **kwargs):
        """Build ``node_cls(context=..., parameter_overrides=...)`` and spin it with the rest.

        params: {name: value} parameter overrides; sim_time sets ``use_sim_time``.
        """
        overrides = [Parameter('use_sim_time', value=sim_time)]
        for name, value in (params or {}).items():
            if isinstance(value, tuple):
                value = list(value)
            if isinstance(value, list) and not value:
                raise ValueError(f'{name}: an empty list has no ROS parameter type; leave it '
                                 'out to keep an empty default')
            overrides.append(Parameter(name, value=value))
        node = node_cls(context=self.context, parameter_overrides=overrides, **kwargs)
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def record(self, topics, name='recorder', namespace=''):
        """Add a :class:`Recorder` node ``name`` for ``topics`` (msg_defs Topics, under
        ``namespace``); return it."""
        return self.add(Recorder, topics=topics, name=name, namespace=namespace)

    def spin_until(self, condition, timeout_s):
        """Spin until ``condition()`` is true; raise TimeoutError after ``timeout_s`` wall s."""
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                raise TimeoutError(f'graph condition not reached within {timeout_s} s')
            self.executor.spin_once(timeout_sec=0.05)

    def run_clock(self, clock, timeout_s, settle_s=0.1):
        """Spin until the sim_clock node ``clock`` starts, then until it is done, then
        ``settle_s`` more wall seconds so the last tick's messages arrive; return the wall
        time from the first tick to the last [s]."""
        self.spin_until(lambda: clock.now_ns > 0, timeout_s)
        t0 = time.monotonic()
        self.spin_until(lambda: clock.done, timeout_s)
        wall = time.monotonic() - t0
        end = time.monotonic() + settle_s
        self.spin_until(lambda: time.monotonic() > end, settle_s + 5.0)
        return wall

    def close(self):
        """Destroy every node and shut the context down."""
        for node in self.nodes:
            self.executor.remove_node(node)
            node.destroy_node()
        self.nodes = []
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
