"""``ultrasonic_sensor``: the boom's ultrasonic height sensor as a ROS 2 node.

Subscribes ``boom/true_height``; every ``period_s`` it publishes on ``boom/height`` the
``sensor_msgs/Range`` (ULTRASOUND, REP 117 values) of a ping emitted one latency earlier
(echo round trip + processing): the reading of the newest true height stamped at or
before the ping. The stamp is the time the reading is produced (now), so that the
``msg_defs`` timing rule keeps the graph deterministic; the reading describes the ground
one latency before its stamp. ``faults`` injects the faults of
:data:`sprayer_sim.faults.KINDS` ['ultrasonic_sensor'].
"""

import math

import numpy as np

from rclpy.node import Node
from sensor_msgs.msg import Range

import msg_defs
from sprayer_control.common.conditioning import Conditioner, SignalRules
from sprayer_control.common.health import Health, OK, ThrottledWarning, WARN
from sprayer_control.ros.failed_start import destroy_on_failed_start
from sprayer_control.ros import diagnostics, inputs
from sprayer_control.ros.parameters import declare_specs, diagnostics_period_s
from sprayer_control.ros.runner import run
from sprayer_sim.faults import FaultSchedule
from sprayer_sim.scenarios.schedule import NS_PER_S, to_ns
from sprayer_sim.sensors.ultrasonic import faulty_range, ULTRASONIC_PARAMS, ultrasonic_from_config


class UltrasonicSensorNode(Node):
    """The sensor node; ``kwargs`` go to :class:`rclpy.node.Node`."""

    NODE_NAME = 'ultrasonic_sensor'

    @destroy_on_failed_start
    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        values = declare_specs(self, ULTRASONIC_PARAMS)
        self.sensor = ultrasonic_from_config(values)
        self.faults = FaultSchedule(values['faults'], 'ultrasonic_sensor')
        self._fault_rng = np.random.default_rng(values['seed'] + 1)
        self._t0_ns = self.get_clock().now().nanoseconds
        self._warn = ThrottledWarning(self.get_logger())
        self._frame_id = values['frame_id']
        # The true sensor-soil distance [m]: any finite value, any stamp (it is the plant's).
        self._truth = Conditioner(SignalRules('true height', 'm', max_skew_s=math.inf),
                                  maxlen=256)
        self.counts = {}
        msg_defs.subscription(self, msg_defs.BOOM_TRUE_HEIGHT, self._on_truth)
        self._range_pub = msg_defs.publisher(self, msg_defs.BOOM_HEIGHT)
        self._diag_pub = msg_defs.publisher(self, msg_defs.DIAGNOSTICS)
        self.create_timer(values['period_s'], self._on_timer)
        self.create_timer(diagnostics_period_s(self), self._publish_diagnostics)

    def _on_truth(self, msg):
        inputs.offer_joint(msg_defs.BOOM_TRUE_HEIGHT, msg, 'position',
                           self.get_clock().now().nanoseconds, self._truth.offer,
                           self._truth.refuse, self._warn)

    def _on_timer(self):
        t_ns = self.get_clock().now().nanoseconds
        last = self._truth.latest(t_ns)
        if last is None:
            return
        ping_ns = t_ns - to_ns(self.sensor.latency_s(last.value))
        sample = self._truth.latest(ping_ns + 1)        # stamped at or before the ping
        ping = self.sensor.ping(sample.value if sample else math.nan)
        active = self.faults.active((t_ns - self._t0_ns) * 1e-9)
        value = faulty_range(ping.range_m, active, self._fault_rng)
        status = 'fault ' + ' '.join(sorted(active)) if active else ping.status
        self.counts[status] = self.counts.get(status, 0) + 1
        if value is None:
            return
        s = self.sensor
        msg = Range(radiation_type=Range.ULTRASOUND, field_of_view=s.field_of_view_rad,
                    min_range=s.min_range_m, max_range=s.max_range_m, range=float(value),
                    variance=s.variance)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, NS_PER_S)
        msg.header.frame_id = self._frame_id
        self._range_pub.publish(msg)

    def _publish_diagnostics(self):
        total = sum(self.counts.values())
        bad = total - self.counts.get('ok', 0)
        level, message = OK, 'measuring'
        if total == 0:
            level, message = WARN, 'no true height received yet'
        elif bad:
            level, message = WARN, f'{bad} of {total} readings not valid'
        values = dict(self.counts, readings=total, rejected_messages=self._truth.rejected_total())
        diagnostics.publish(self, self._diag_pub, msg_defs.ULTRASONIC_DIAGNOSTIC,
                            Health(level, message, values), self.get_clock().now().to_msg())
        self.counts = {}


def main(args=None):
    """Entry point of ``ros2 run sprayer_control ultrasonic_sensor``."""
    return run(UltrasonicSensorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
