"""``boom_controller``: the boom-height cascade (P on the cylinder, filtered PID on the height).

Subscribes ``boom/height`` (sensor_msgs/Range), ``boom/cylinder`` and
``boom/height_setpoint``; publishes ``boom/valve_command`` every ``sample_time_s`` and its
health on ``/diagnostics``. The node converts messages and parameters; the policy (which
readings are heights, REP 117, staleness, hold and raise, health) is the ROS-free
:class:`~sprayer_control.boom.supervisor.BoomSupervisor`.
"""

import msg_defs
from sprayer_control.boom.controller import BOOM_CONTROLLER_PARAMS
from sprayer_control.boom.supervisor import BoomSupervisor
from sprayer_control.common.conditioning import refusal_text
from sprayer_control.ros.failed_start import destroy_on_failed_start
from sprayer_control.ros import inputs
from sprayer_control.ros.controller_node import ControllerNode
from sprayer_control.ros.runner import run


class BoomControllerNode(ControllerNode):
    """The boom-height controller node; ``kwargs`` go to :class:`rclpy.node.Node`."""

    NODE_NAME = 'boom_controller'
    SPECS = BOOM_CONTROLLER_PARAMS
    SUPERVISOR = BoomSupervisor
    DIAGNOSTIC = msg_defs.BOOM_CONTROLLER_DIAGNOSTIC
    COMMAND = msg_defs.BOOM_VALVE_COMMAND

    @destroy_on_failed_start
    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        self.subscribe(msg_defs.BOOM_HEIGHT, self._on_height)
        self.subscribe(msg_defs.BOOM_CYLINDER, self._on_cylinder)
        self.subscribe(msg_defs.BOOM_HEIGHT_SETPOINT, self._on_setpoint)

    @property
    def invalid_readings(self):
        """Range messages refused as heights so far."""
        return self.supervisor.heights.rejected_total()

    @property
    def rejected_messages(self):
        """Cylinder positions and setpoints refused so far."""
        s = self.supervisor
        return s.cylinder.rejected_total() + s.setpoints.rejected_total()

    def _on_height(self, msg):
        # Refused heights are only counted: a dropout or a crop gap is routine for the sensor.
        self.supervisor.on_height(self._now_ns(), msg_defs.stamp_ns(msg), msg.range,
                                  msg.min_range, msg.max_range, msg.header.frame_id,
                                  msg.radiation_type)

    def _on_cylinder(self, msg):
        s = self.supervisor
        inputs.offer_joint(msg_defs.BOOM_CYLINDER, msg, 'position', self._now_ns(),
                           s.on_cylinder, s.cylinder.refuse, self._warn)

    def _on_setpoint(self, msg):
        reason, used = self.supervisor.on_setpoint(self._now_ns(), msg.data)
        if reason is not None:
            self._warn.warn(refusal_text(self.supervisor.setpoints.rules, reason, msg.data))
        elif used != msg.data:
            self._warn.warn(f'height setpoint {msg.data} m clamped to {used} m')

    def command(self, record, stamp):
        return msg_defs.joint_state(self.COMMAND, stamp, effort=record.step.voltage_v)

    def hold(self, stamp):
        return msg_defs.joint_state(self.COMMAND, stamp, effort=0.0)      # the cylinder holds


def main(args=None):
    """Entry point of ``ros2 run sprayer_control boom_controller``."""
    return run(BoomControllerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
