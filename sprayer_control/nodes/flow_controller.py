"""``flow_controller``: the spray-liquid flow loop (constrained GPC or PSF law) as a ROS 2 node.

Subscribes ``flow/setpoint`` and ``flow/measured``, publishes ``flow/valve_command`` every
``sample_time_s`` on its timer and its health on ``/diagnostics`` every second. The node
converts messages and parameters; the policy (conditioning, staleness, alarm, health) is
the ROS-free :class:`~sprayer_control.flow.supervisor.FlowSupervisor`. Parameters: see
:data:`~sprayer_control.flow.controller.FLOW_CONTROLLER_PARAMS`; an invalid update is
rejected with the reason and the running controller is left as it was.
"""

from rclpy.node import Node

import msg_defs
from sprayer_control.common.conditioning import refusal_text
from sprayer_control.common.health import ThrottledWarning
from sprayer_control.flow.controller import FLOW_CONTROLLER_PARAMS
from sprayer_control.flow.supervisor import FlowSupervisor
from sprayer_control.ros import diagnostics, inputs
from sprayer_control.ros.parameters import declare_specs, ParamBinding
from sprayer_control.ros.runner import run


class FlowControllerNode(Node):
    """The flow GPC node; ``kwargs`` go to :class:`rclpy.node.Node`."""

    def __init__(self, **kwargs):
        super().__init__('flow_controller', **kwargs)
        self._warn = ThrottledWarning(self.get_logger())
        values = declare_specs(self, FLOW_CONTROLLER_PARAMS)
        self.supervisor = FlowSupervisor(values, self.get_clock().now().nanoseconds)
        self.controller = self.supervisor.controller
        self._binding = ParamBinding(self, FLOW_CONTROLLER_PARAMS, values,
                                     FlowSupervisor.prepare, self.supervisor.apply)
        #: Callables called with a StepRecord after every control instant.
        self.step_observers = []
        msg_defs.subscription(self, msg_defs.FLOW_MEASURED, self._on_measurement)
        msg_defs.subscription(self, msg_defs.FLOW_SETPOINT, self._on_setpoint)
        self._command_pub = msg_defs.publisher(self, msg_defs.FLOW_VALVE_COMMAND)
        self._diag_pub = msg_defs.publisher(self, msg_defs.DIAGNOSTICS)
        self.create_timer(values['sample_time_s'], self._on_timer)
        self.create_timer(1.0, self._publish_diagnostics)

    @property
    def rejected_messages(self):
        """Measurements and setpoints refused so far."""
        return self.supervisor.rejected_total()

    def _now_ns(self):
        return self.get_clock().now().nanoseconds

    def _on_measurement(self, msg):
        s = self.supervisor
        inputs.offer_joint(msg_defs.FLOW_MEASURED, msg, 'velocity', self._now_ns(),
                           s.on_measurement, s.measurement.refuse, self._warn,
                           scale=msg_defs.LPM_PER_M3S)

    def _on_setpoint(self, msg):
        value = msg.data * msg_defs.LPM_PER_M3S
        reason = self.supervisor.on_setpoint(self._now_ns(), value)
        if reason is not None:
            self._warn.warn(refusal_text(self.supervisor.setpoints.rules, reason, value))

    def _on_timer(self):
        now = self.get_clock().now()
        record = self.supervisor.control(now.nanoseconds)
        self._command_pub.publish(msg_defs.joint_state(
            msg_defs.FLOW_VALVE_COMMAND, now.to_msg(), effort=record.step.duty_pct / 100.0))
        for observer in self.step_observers:
            observer(record)

    def _publish_diagnostics(self):
        now = self.get_clock().now()
        health = self.supervisor.health(now.nanoseconds)
        self._diag_pub.publish(diagnostics.array(now.to_msg(), [diagnostics.status(
            msg_defs.FLOW_CONTROLLER_DIAGNOSTIC.status_name(self.get_fully_qualified_name()),
            msg_defs.FLOW_CONTROLLER_DIAGNOSTIC.hardware_id, health)]))


def main(args=None):
    """Entry point of ``ros2 run sprayer_control flow_controller``."""
    return run(FlowControllerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
