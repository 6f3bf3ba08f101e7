"""``full_boom_plant``: the simulated full boom (lift, roll frame, flexible wings) as a ROS 2 node.

Subscribes ``boom/valve_commands``; every ``sample_time_s`` it advances the boom to now with
the newest command stamped strictly before now (0 V until one arrives; 0 V, the cylinders
holding, while none has come for ``command_timeout_s``), the mount still over flat ground,
and publishes the four cylinders on ``boom/cylinders`` and, for each sensor i, the true
distance from the sensor to the ground on ``boom_sensor_<i+1>/boom/true_height``, which that
sensor's ``ultrasonic_sensor`` node (in namespace ``boom_sensor_<i+1>``) reads. With
``imus`` it also reads the centre frame's and the chassis' IMUs (the ROS-free
:class:`~sprayer_sim.sensors.imu.ImuRollSensor`, bias and noise) every ``imu_period_s`` and
publishes them on ``boom/frame_imu`` and ``chassis/imu``: the orientation quaternion of the
reading (the chassis stands level: its IMU reads its bias and noise), the roll rate of
successive readings, and the covariances of the model's noise (the linear acceleration is
not simulated: its covariance's element 0 is -1, REP 145).
"""

from collections import deque
import math

import numpy as np
from rclpy.node import Node

import msg_defs
from sprayer_control.common.health import ERROR, Health, OK, ThrottledWarning, WARN
from sprayer_control.ros.failed_start import destroy_on_failed_start
from sprayer_control.ros import diagnostics
from sprayer_control.ros.parameters import declare_specs, diagnostics_period_s
from sprayer_control.ros.runner import run
from sprayer_sim.plants.full_boom_rig import FULL_BOOM_PLANT_PARAMS, full_boom_from_config
from sprayer_sim.scenarios.schedule import to_ns
from sprayer_sim.sensors.imu import imus_from_config, roll_quaternion


class FullBoomPlantNode(Node):
    """The full-boom simulator node; ``kwargs`` go to :class:`rclpy.node.Node`.

    ``step_observers``: callables called with the plant after every sample (in-process
    harnesses read its nozzle heights there).
    """

    NODE_NAME = 'full_boom_plant'

    @destroy_on_failed_start
    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        self._warn = ThrottledWarning(self.get_logger())
        values = declare_specs(self, FULL_BOOM_PLANT_PARAMS)
        self.plant = full_boom_from_config(values)
        self._imus = {}
        if values['imus']:
            imu_ns = to_ns(values['imu_period_s'])
            if imu_ns % to_ns(values['sample_time_s']):
                raise ValueError('imu_period_s must be a multiple of sample_time_s')
            imus = imus_from_config(values)
            for body, topic in (('frame', msg_defs.BOOM_FRAME_IMU),
                                ('chassis', msg_defs.CHASSIS_IMU)):
                # (sensor, publisher, frame id, its period [ns], its last reading [rad])
                self._imus[body] = [imus[body], msg_defs.publisher(self, topic),
                                    values[f'{body}_imu_frame_id'], imu_ns, None]
        self._period_ns = to_ns(values['sample_time_s'])
        self._timeout_ns = to_ns(values['command_timeout_s'])
        # (stamp_ns, voltages) of the commands since the one in use: any finite voltages
        # with any stamp (the valves saturate them, the watchdog ages them).
        self._commands = deque(maxlen=64)
        self.rejected_messages = 0
        self.step_observers = []
        self.watchdog_events = 0
        self._timed_out = False
        self._volts = np.zeros(len(msg_defs.VALVE_JOINTS))
        self._command_ns = None
        self._last_ns = None
        self._prev = None
        self._min_height = math.inf
        msg_defs.subscription(self, msg_defs.FULL_BOOM_VALVE_COMMANDS, self._on_command)
        self._cylinder_pub = msg_defs.publisher(self, msg_defs.FULL_BOOM_CYLINDERS)
        truth = msg_defs.BOOM_TRUE_HEIGHT
        self._true_pubs = [msg_defs.publisher(self, truth, msg_defs.boom_sensor_topic(i, truth))
                           for i in range(self.plant.sensor_y_m.size)]
        self._diag_pub = msg_defs.publisher(self, msg_defs.DIAGNOSTICS)
        self.create_timer(values['sample_time_s'], self._on_timer)
        self.create_timer(diagnostics_period_s(self), self._publish_diagnostics)

    def _on_command(self, msg):
        topic = msg_defs.FULL_BOOM_VALVE_COMMANDS
        try:
            values = msg_defs.named_values(topic, msg, 'effort')
            if set(values) != set(topic.joints):
                raise ValueError(f'needs every valve {list(topic.joints)}, got {list(values)}')
            volts = [values[j] for j in topic.joints]
            if not all(math.isfinite(v) for v in volts):
                raise ValueError(f'voltages must be finite, got {volts}')
        except ValueError as exc:
            self.rejected_messages += 1
            self._warn.warn(f'ignored {topic.name}: {exc}')
            return
        self._commands.append((msg_defs.stamp_ns(msg), volts))

    def _on_timer(self):
        now = self.get_clock().now()
        t_ns = now.nanoseconds
        if self._last_ns is None:
            self._last_ns = t_ns - self._period_ns
        # The newest command stamped strictly before now (the msg_defs timing rule).
        due = [c for c in self._commands if c[0] < t_ns]
        if due:
            newest = max(due, key=lambda c: c[0])
            self._command_ns, self._volts = newest[0], np.array(newest[1])
            self._commands = deque((c for c in self._commands if c[0] > newest[0]),
                                   maxlen=self._commands.maxlen)
        heard = self._command_ns is not None
        fresh = heard and t_ns - self._command_ns <= self._timeout_ns
        if heard and not fresh and not self._timed_out:
            self.watchdog_events += 1
        self._timed_out = heard and not fresh
        volts = self._volts if fresh else np.zeros_like(self._volts)
        # The plant's step is the sample: one step per sample (a late tick takes several).
        steps = max(1, round((t_ns - self._last_ns) / self._period_ns))
        for _ in range(steps):
            self.plant.step(volts)
        self._last_ns = t_ns
        p = self.plant
        self._min_height = min(self._min_height, float(p.nozzle_heights_m.min()))
        cyl = p.cylinders_m
        speed = np.zeros_like(cyl)
        if self._prev is not None and t_ns > self._prev[0]:
            speed = (cyl - self._prev[1]) / ((t_ns - self._prev[0]) * 1e-9)
        self._prev = (t_ns, cyl)
        stamp = now.to_msg()
        self._cylinder_pub.publish(msg_defs.joint_states(
            msg_defs.FULL_BOOM_CYLINDERS, stamp, position=cyl, velocity=speed))
        for pub, d in zip(self._true_pubs, p.sensor_distances_m()):
            pub.publish(msg_defs.joint_state(msg_defs.BOOM_TRUE_HEIGHT, stamp, position=d))
        for body, imu in self._imus.items():
            if t_ns % imu[3] == 0:
                truth = p.roll_rad if body == 'frame' else 0.0     # the mount stands level
                imu[1].publish(self._imu_msg(imu, imu[0].read(truth), stamp))
        for observer in self.step_observers:
            observer(t_ns, p)

    @staticmethod
    def _imu_msg(imu, reading, stamp):
        sensor, _, frame_id, period_ns, last = imu
        msg = msg_defs.BOOM_FRAME_IMU.msg_type()
        msg.header.stamp, msg.header.frame_id = stamp, frame_id
        msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = \
            roll_quaternion(reading)
        # Only the roll is modelled: pitch and yaw read 0 with the same noise.
        var = sensor.noise_std_rad ** 2
        msg.orientation_covariance = [var, 0.0, 0.0, 0.0, var, 0.0, 0.0, 0.0, var]
        period_s = period_ns * 1e-9
        if last is not None:
            msg.angular_velocity.x = (reading - last) / period_s
        msg.angular_velocity_covariance = [0.0] * 9
        for i in (0, 4, 8):     # the difference of two readings' noise over the period
            msg.angular_velocity_covariance[i] = 2.0 * var / period_s ** 2
        msg.linear_acceleration_covariance = [-1.0] + [0.0] * 8
        imu[4] = reading
        return msg

    def _publish_diagnostics(self):
        p = self.plant
        level, message = OK, 'simulating'
        if self._min_height <= 0.0:
            level, message = ERROR, 'a nozzle has touched the ground'
        elif self._timed_out:
            level, message = ERROR, 'no valve command: the cylinders hold'
        elif np.any(np.abs(self._volts) >= p.valve_limit_v):
            level, message = WARN, 'a servo-valve input is saturated'
        values = {'min_nozzle_height_m': self._min_height,
                  'lowest_nozzle_m': float(p.nozzle_heights_m.min()),
                  'roll_rad': p.roll_rad, 'watchdog_events': self.watchdog_events,
                  'rejected_messages': self.rejected_messages}
        for joint, x, v in zip(msg_defs.CYLINDER_JOINTS, p.cylinders_m, self._volts):
            values[f'{joint}_m'] = float(x)
            values[f'{joint}_valve_v'] = float(v)
        diagnostics.publish(self, self._diag_pub, msg_defs.FULL_BOOM_PLANT_DIAGNOSTIC,
                            Health(level, message, values), self.get_clock().now().to_msg())


def main(args=None):
    """Entry point of ``ros2 run sprayer_control full_boom_plant``."""
    return run(FullBoomPlantNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
