"""``full_boom_controller``: the full boom's height controller (lift, roll, wings, 1-6 sensors).

Subscribes every height sensor of its configuration, sensor i (0-based, in the order of
``sensor_y_m``) on ``boom_sensor_<i+1>/boom/height`` (sensor_msgs/Range, its own frame id
``sensor_frame_ids[i]``), the four cylinders on ``boom/cylinders``, the target on
``boom/height_setpoint``, the operator's override on ``boom/override`` and, with
``roll_sensing`` imu, the centre frame's and the chassis' IMUs on ``boom/frame_imu`` and
``chassis/imu`` (sensor_msgs/Imu: the roll of the orientation); publishes the
four valve voltages on ``boom/valve_commands`` every ``sample_time_s`` (one JointState, one
entry per cylinder) and its health on ``/diagnostics``. Names are relative: under a
namespace the whole graph moves with it. The node converts messages; the policy is the
ROS-free :class:`~sprayer_control.boom.full_supervisor.FullBoomSupervisor`.
"""

import msg_defs
from sprayer_control.boom.full_controller import LOOPS, roll_of_quaternion
from sprayer_control.boom.full_supervisor import FULL_BOOM_SUPERVISOR_PARAMS, FullBoomSupervisor
from sprayer_control.common.conditioning import REASONS, refusal_text
from sprayer_control.ros.failed_start import destroy_on_failed_start
from sprayer_control.ros.controller_node import ControllerNode
from sprayer_control.ros.runner import run

#: Cylinder entry name -> controller loop.
_LOOP_OF_JOINT = dict(zip(msg_defs.CYLINDER_JOINTS, LOOPS))


class FullBoomControllerNode(ControllerNode):
    """The full-boom controller node; ``kwargs`` go to :class:`rclpy.node.Node`."""

    NODE_NAME = 'full_boom_controller'
    SPECS = FULL_BOOM_SUPERVISOR_PARAMS
    SUPERVISOR = FullBoomSupervisor
    DIAGNOSTIC = msg_defs.FULL_BOOM_CONTROLLER_DIAGNOSTIC
    COMMAND = msg_defs.FULL_BOOM_VALVE_COMMANDS

    @destroy_on_failed_start
    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        count = len(self._binding.values['sensor_y_m'])
        #: The height topic of each sensor, as subscribed (relative names).
        self.sensor_topics = tuple(msg_defs.boom_sensor_topic(i, msg_defs.BOOM_HEIGHT)
                                   for i in range(count))
        for i, name in enumerate(self.sensor_topics):
            self.subscribe(msg_defs.BOOM_HEIGHT, lambda msg, i=i: self._on_height(i, msg), name)
        self.subscribe(msg_defs.FULL_BOOM_CYLINDERS, self._on_cylinders)
        self.subscribe(msg_defs.BOOM_HEIGHT_SETPOINT, self._on_setpoint)
        self.subscribe(msg_defs.BOOM_OVERRIDE, self._on_override)
        if self._binding.values['roll_sensing'] == 'imu':
            for body, topic in (('frame', msg_defs.BOOM_FRAME_IMU),
                                ('chassis', msg_defs.CHASSIS_IMU)):
                self.subscribe(topic, lambda msg, body=body: self._on_imu(body, msg))

    def _on_imu(self, body, msg):
        q = msg.orientation
        self.supervisor.controller.on_imu(body, self._now_ns(), msg_defs.stamp_ns(msg),
                                          roll_of_quaternion(q.x, q.y, q.z, q.w))

    def _on_height(self, index, msg):
        # Refused readings are only counted: a dropout or a crop gap is routine for a sensor.
        self.supervisor.on_reading(index, self._now_ns(), msg_defs.stamp_ns(msg), msg.range,
                                   msg.min_range, msg.max_range, msg.header.frame_id,
                                   msg.radiation_type)

    def _on_cylinders(self, msg):
        topic = msg_defs.FULL_BOOM_CYLINDERS
        try:
            values = msg_defs.named_values(topic, msg, 'position')
        except ValueError as exc:
            for cond in self.supervisor.controller.cylinders:
                cond.refuse('malformed')
            self._warn.warn(f'ignored {topic.name}: {exc}')
            return
        positions = [values.get(j) for j in topic.joints]
        reasons = self.supervisor.on_cylinders(self._now_ns(), msg_defs.stamp_ns(msg), positions)
        for joint, reason in zip(topic.joints, reasons):
            if reason is not None:
                self._warn.warn(f'ignored {topic.name} {joint}: {REASONS.get(reason, reason)}')

    def _on_setpoint(self, msg):
        reason, used = self.supervisor.on_setpoint(self._now_ns(), msg.data)
        if reason is not None:
            self._warn.warn(refusal_text(self.supervisor.setpoints.rules, reason, msg.data))
        elif used != msg.data:
            self._warn.warn(f'height setpoint {msg.data} m clamped to {used} m')

    def _on_override(self, msg):
        topic = msg_defs.BOOM_OVERRIDE
        try:
            values = msg_defs.named_values(topic, msg, 'velocity')
        except ValueError as exc:
            self.supervisor.refuse_override(str(exc))       # on /diagnostics too
            self._warn.warn(f'ignored {topic.name}: {exc}')
            return
        try:
            self.supervisor.on_override({_LOOP_OF_JOINT[j]: v for j, v in values.items()})
        except ValueError as exc:                # counted by the supervisor
            self._warn.warn(f'ignored {topic.name}: {exc}')
            return
        self.get_logger().info(f'operator override: {values}')

    def command(self, record, stamp):
        return msg_defs.joint_states(self.COMMAND, stamp, effort=record.voltages_v)

    def hold(self, stamp):
        return msg_defs.joint_states(self.COMMAND, stamp, effort=[0.0] * len(LOOPS))


def main(args=None):
    """Entry point of ``ros2 run sprayer_control full_boom_controller``."""
    return run(FullBoomControllerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
