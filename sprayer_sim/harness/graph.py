"""Run a node graph in one process on simulated time, for tests, demos and notebooks.

:class:`SimGraph` gives the graph its own rclpy context on an isolated DDS domain with
localhost-only discovery, one single-threaded executor, and a :class:`Recorder` that keeps
every message of the topics asked for, and writes them to a rosbag2 bag (MCAP storage) when
asked (:mod:`~sprayer_sim.harness.bag`). Nodes talk over real DDS topics, exactly as when
started one per process with ``ros2 run``.
"""

from collections import Counter
import itertools
import os
import time

import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor, TimeoutException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile

from sprayer_control.ros.failed_start import destroy_on_failed_start
from sprayer_sim.harness.bag import BagWriter, parameter_file, PARAMETERS_KEY, stamp_of, START_KEY

_domain_counter = itertools.count()


def pick_domain_id(first=1, last=101):
    """A DDS domain id in first..last that differs between processes and between graphs.

    ``SPRAYER_DOMAIN_SHARE`` 'k/n' (0 <= k < n) narrows it to every n-th id from first + k:
    the test suite's parallel workers each get their own share (tests/conftest.py), and
    the processes they start inherit it, so that graphs of two workers never meet.
    """
    share = os.environ.get('SPRAYER_DOMAIN_SHARE', '0/1')
    try:
        k, n = map(int, share.split('/'))
    except ValueError:
        k = n = -1
    ids = range(first + k, last + 1, n) if 0 <= k < n else range(0)
    if not ids:
        raise ValueError(f"SPRAYER_DOMAIN_SHARE {share!r}: not a share 'k/n' (0 <= k < n) "
                         f'with an id in {first}..{last}')
    return ids[(os.getpid() * 7 + next(_domain_counter)) % len(ids)]


class Recorder(Node):
    """Subscribes to topics of the contract and keeps ``(stamp_ns, msg)`` per topic name.

    The stamp is ``header.stamp`` when the message has one, else the receive time on the
    node's (simulated) clock. bag: a :class:`~sprayer_sim.harness.bag.BagWriter` that also
    gets every message, logged at that stamp, on the topic's fully qualified name.
    """

    @destroy_on_failed_start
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

    def spin_until(self, condition, timeout_s, waiting_for=None):
        """Spin until ``condition()`` is true; raise TimeoutError after ``timeout_s`` wall s.

        waiting_for: optional ``f()`` -> text, what is still missing, for the error.
        """
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                missing = f': {waiting_for()}' if waiting_for is not None else ''
                raise TimeoutError(f'graph condition not reached within {timeout_s} s{missing}')
            self.executor.spin_once(timeout_sec=0.05)

    def unmatched(self):
        """The graph's publishers and subscriptions that DDS has not yet matched with every
        subscription or publisher of the graph on their topic: a list of
        ``'<node> <publisher|subscription> <topic>: <matched>/<expected>'``."""
        pubs, subs = Counter(), Counter()
        for node in self.nodes:
            pubs.update(p.topic_name for p in node.publishers)
            subs.update(s.topic_name for s in node.subscriptions)
        out = []
        for node in self.nodes:
            for kind, entities, count, others in (
                    ('publisher', node.publishers, 'get_subscription_count', subs),
                    ('subscription', node.subscriptions, 'get_publisher_count', pubs)):
                for entity in entities:
                    expected = others[entity.topic_name]
                    matched = getattr(entity, count)() if expected else 0
                    if matched < expected:
                        out.append(f'{node.get_fully_qualified_name()} {kind} '
                                   f'{entity.topic_name}: {matched}/{expected}')
        return out

    def matched(self):
        """True once every publisher and subscription of the graph is matched with all of
        the graph's on its topic (:meth:`unmatched` is empty): discovery is done, and a
        message published now reaches every node that takes it."""
        return not self.unmatched()

    def settle(self, timeout_s=10.0):
        """Spin until every message the graph's nodes have published is delivered and its
        callback has run, and the callbacks that ran published nothing more; raise
        TimeoutError after ``timeout_s`` wall s.

        Each round waits until every reliable publisher's messages are acknowledged by its
        subscriptions (then they are in the subscriptions' queues), then runs the
        executor until it has nothing ready; the graph is settled after two rounds in a
        row in which no callback ran (the events executor registers new entities, and
        queues expired timers, behind what is already queued: one more round sees them).
        """
        deadline = time.monotonic() + timeout_s
        idle = 0
        while idle < 2:
            for node in self.nodes:
                for pub in node.publishers:
                    left = max(deadline - time.monotonic(), 0.0)
                    if not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                        raise TimeoutError(
                            f'settling: {node.get_fully_qualified_name()}\'s messages on '
                            f'{pub.topic_name} not acknowledged within {timeout_s} s')
            idle = 0 if self._run_ready(deadline, timeout_s) else idle + 1

    def _run_ready(self, deadline, timeout_s):
        """Run the callbacks ready now, and those they make ready, until none is; return
        how many ran."""
        ran = 0
        if isinstance(self.executor, SingleThreadedExecutor):
            while True:
                try:
                    handler, _, _ = self.executor.wait_for_ready_callbacks(0.0)
                except TimeoutException:
                    return ran
                handler()
                handler.result()                # raise what the callback raised
                ran += 1
                self._check_deadline(deadline, timeout_s)
        # The events executor runs its queue in order, one callback per spin_once: a task
        # queued now runs after every callback queued before it.
        marker = self.executor.create_task(lambda: None)
        while not marker.done():
            self.executor.spin_once(timeout_sec=max(deadline - time.monotonic(), 0.0))
            ran += 1
            self._check_deadline(deadline, timeout_s)
        return ran - 1

    @staticmethod
    def _check_deadline(deadline, timeout_s):
        if time.monotonic() > deadline:
            raise TimeoutError(f'settling: the graph\'s callbacks still running after '
                               f'{timeout_s} s')

    def run_clock(self, clock, timeout_s):
        """Run the sim_clock node ``clock``: hold t = 0 until the graph is :meth:`matched`
        (not for the clock's ``start_delay_s``, meant for discovery across processes), spin
        until the clock is done, then until the graph has :meth:`settle`-d (the last tick's
        messages are in); return the wall time from the first tick to the last [s].

        timeout_s: wall-time bound of each of the three waits.
        """
        clock.discovered = self.matched
        self.spin_until(self.matched, timeout_s, waiting_for=lambda: '; '.join(self.unmatched()))
        self.spin_until(lambda: clock.now_ns > 0, timeout_s)
        t0 = time.monotonic()
        self.spin_until(lambda: clock.done, timeout_s)
        wall = time.monotonic() - t0
        self.settle(timeout_s)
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
