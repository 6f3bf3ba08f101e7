"""A probe process for one host of a multi-host test: records topics, publishes setpoints.

Run inside a host's namespace (``ip netns exec``); on SIGTERM or SIGINT it writes what it
saw as JSON to ``--out`` and exits. Every sample is ``[receive_ns, stamp_ns, value...]``
(the receive time on this host's wall clock, which the namespaces share); /diagnostics
statuses are ``[receive_ns, stamp_ns, name, level, message, {key: value}]``. It prints
``ready`` once every ``--ready`` topic has delivered a message, and ``done`` once the
``--done`` topic has delivered one stamped at or after the given time, and ``matched``
once every recorded topic has a publisher.

    python -m tests_multihost.probe --record flow/measured,/diagnostics \\
        --publish flow/setpoint=2.5e-4 --ready flow/measured --out probe.json
"""

import argparse
import json
import signal
import sys
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions

import msg_defs


def _joint(topic, field, scale=1.0):
    return lambda msg: [msg_defs.joint_value(topic, msg, f) * scale for f in field]


#: What is kept of each topic's message: SI values, flows in l/min and duties in %.
VALUES = {
    msg_defs.FLOW_MEASURED.name: _joint(msg_defs.FLOW_MEASURED, ['velocity'],
                                        msg_defs.LPM_PER_M3S),
    msg_defs.FLOW_TRUE.name: _joint(msg_defs.FLOW_TRUE, ['velocity'], msg_defs.LPM_PER_M3S),
    msg_defs.FLOW_VALVE_COMMAND.name: _joint(msg_defs.FLOW_VALVE_COMMAND, ['effort'], 100.0),
    msg_defs.BOOM_CYLINDER.name: _joint(msg_defs.BOOM_CYLINDER, ['position', 'velocity']),
    msg_defs.BOOM_VALVE_COMMAND.name: _joint(msg_defs.BOOM_VALVE_COMMAND, ['effort']),
    msg_defs.BOOM_TRUE_HEIGHT.name: _joint(msg_defs.BOOM_TRUE_HEIGHT, ['position']),
    msg_defs.BOOM_HEIGHT.name: lambda msg: [msg.range],
}


class Probe(Node):
    """Records ``record`` (msg_defs topic names) and publishes ``publish`` ({name: value})
    every ``republish_s`` once a subscriber is matched."""

    def __init__(self, name, record, publish, republish_s=0.5):
        super().__init__(name)
        self.samples = {}
        for topic in map(msg_defs.by_name, record):
            self.samples[topic.name] = []
            # The contract's QoS with a deep queue: a busy probe loses nothing it was sent.
            qos = QoSProfile(history=topic.qos.history, depth=1000,
                             reliability=topic.qos.reliability, durability=topic.qos.durability)
            self.create_subscription(topic.msg_type, topic.name,
                                     lambda msg, t=topic: self._on(t, msg), qos)
        self._pubs = [(msg_defs.publisher(self, msg_defs.by_name(n)), msg_defs.by_name(n), v)
                      for n, v in publish.items()]
        self.published = {t.name: [] for _, t, _ in self._pubs}
        self.create_timer(republish_s, self._publish)

    def _on(self, topic, msg):
        now = time.time_ns()
        if topic is msg_defs.DIAGNOSTICS:
            for s in msg.status:
                self.samples[topic.name].append(
                    [now, msg_defs.stamp_ns(msg), s.name, s.level[0], s.message,
                     {kv.key: kv.value for kv in s.values}])
            return
        self.samples[topic.name].append([now, msg_defs.stamp_ns(msg), *VALUES[topic.name](msg)])

    def _publish(self):
        for pub, topic, value in self._pubs:
            if pub.get_subscription_count() > 0:
                pub.publish(topic.msg_type(data=float(value)))
                self.published[topic.name].append(time.time_ns())


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--name', default='probe')
    parser.add_argument('--record', default='', help='topics to record, comma-separated')
    parser.add_argument('--publish', default='', help='topic=value,... (SI) to publish')
    parser.add_argument('--ready', default='', help='topics that must deliver before ready')
    parser.add_argument('--done', default='', help='topic@stamp_s: say done when it came')
    parser.add_argument('--out', required=True, help='JSON file written on SIGTERM/SIGINT')
    args = parser.parse_args(argv)
    record = [t for t in args.record.split(',') if t]
    publish = dict(item.split('=') for item in args.publish.split(',') if item)
    ready = [msg_defs.by_name(t).name for t in args.ready.split(',') if t]
    done_topic, done_ns = None, None
    if args.done:
        name, stamp_s = args.done.split('@')
        done_topic, done_ns = msg_defs.by_name(name).name, int(round(float(stamp_s) * 1e9))

    stop = []
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda signum, frame: stop.append(signum))
    probe = Probe(args.name, record, publish)
    executor = SingleThreadedExecutor()
    executor.add_node(probe)
    said_ready = said_done = said_matched = False
    try:
        while not stop:
            executor.spin_once(timeout_sec=0.05)
            if not said_matched and all(probe.count_publishers(t) for t in record):
                print('matched', flush=True)
                said_matched = True
            if not said_ready and all(probe.samples[t] for t in ready):
                print('ready', flush=True)
                said_ready = True
            if done_topic and not said_done and probe.samples[done_topic] and \
                    probe.samples[done_topic][-1][1] >= done_ns:
                print('done', flush=True)
                said_done = True
    finally:
        with open(args.out, 'w') as f:
            json.dump({'samples': probe.samples, 'published': probe.published}, f)
        executor.shutdown()
        probe.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
