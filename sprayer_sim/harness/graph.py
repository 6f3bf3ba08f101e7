"""Run a node graph in one process on simulated time, for tests, demos and notebooks.

:class:`SimGraph` gives the graph its own rclpy context on an isolated DDS domain with
localhost-only discovery, one single-threaded executor, and a :class:`Recorder` that keeps
every message of the topics asked for, and writes them to a rosbag2 bag (MCAP storage) when
asked (:mod:`~sprayer_sim.harness.bag`). Nodes talk over real DDS topics, exactly as when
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

from sprayer_sim.harness.bag import BagWriter, parameter_file, PARAMETERS_KEY, stamp_of, START_KEY

_domain_counter = itertools.count()


def pick_domain_id():
    """A DDS domain id in 1..101 that differs between processes and between graphs."""
    return (os.getpid() * 7 + next(_domain_counter)) % 101 + 1


class Recorder(Node):
    """Subscribes to topics of the contract and keeps ``(stamp_ns, msg)`` per topic name.

    The stamp is ``header.stamp`` when the message has one, else the receive time on the
    node's (simulated) clock. bag: a :class:`~sprayer_sim.harness.bag.BagWriter` that also
    gets every message, logged at that stamp, on the topic's fully qualified name.
    """

    def __init__(self, topics, name='recorder', bag=None, **kwargs):
        super().__init__(name, **kwargs)
        self.messages = {}
        self.bag = bag
        self.start_ns = self.get_clock().now().nanoseconds
        for topic in topics:
            self.messages[topic.name] = []
            qos = QoSProfile(history=topic.qos.history, depth=10000,
                             reliability=topic.qos.reliability, durability=topic.qos.durability)
            full = self.resolve_topic_name(topic.name)
            if bag is not None:
                bag.add_topic(full, topic.msg_type, topic.qos)
            self.create_subscription(topic.msg_type, topic.name,
                                     lambda msg, n=topic.name, f=full: self._on(n, f, msg), qos)

    def _on(self, name, full, msg):
        stamp = stamp_of(msg, self.get_clock().now().nanoseconds)
        self.messages[name].append((stamp, msg))
        if self.bag is not None:
            self.bag.write(full, stamp, msg)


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
        self._bags = []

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

    def record(self, topics, name='recorder', namespace='', bag=None):
        """Add a :class:`Recorder` node ``name`` for ``topics`` (msg_defs Topics, under
        ``namespace``); return it.

        bag: a directory (that must not exist) to record them to as a rosbag2 bag with MCAP
        storage; it is closed with the graph, with every node's parameters at that time and
        the recorder's start in its metadata (``custom_data``).
        """
        writer = BagWriter(bag) if bag is not None else None
        if writer is not None:
            self._bags.append(writer)
        try:
            recorder = self.add(Recorder, topics=topics, name=name, namespace=namespace,
                                bag=writer)
        except Exception:
            if writer is not None:
                writer.close()
                self._bags.remove(writer)
            raise
        if writer is not None:
            writer.set_custom(START_KEY, recorder.start_ns)
        return recorder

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
        """Close the bags, destroy every node and shut the context down."""
        for writer in self._bags:
            try:
                writer.set_custom(PARAMETERS_KEY, parameter_file(self.nodes))
            finally:
                writer.close()
        self._bags = []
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
