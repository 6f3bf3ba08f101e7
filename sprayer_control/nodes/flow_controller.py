"""``flow_controller``: the spray-liquid flow loop (constrained GPC or PSF law) as a ROS 2 node.

Subscribes ``flow/setpoint`` and ``flow/measured``, publishes ``flow/valve_command`` every
``sample_time_s`` on its timer and its health on ``/diagnostics`` every second. The node
converts messages and parameters; the policy (conditioning, staleness, alarm, health) is
the ROS-free :class:`~sprayer_control.flow.supervisor.FlowSupervisor`. Parameters: see
:data:`~sprayer_control.flow.controller.FLOW_CONTROLLER_PARAMS`; an invalid update is
rejected with the reason and the running controller is left as it was.
"""

import msg_defs
from sprayer_control.common.conditioning import refusal_text
from sprayer_control.flow.controller import FLOW_CONTROLLER_PARAMS
from sprayer_control.flow.supervisor import FlowSupervisor
from sprayer_control.ros import inputs
from sprayer_control.ros.controller_node import ControllerNode
from sprayer_control.ros.runner import run


class FlowControllerNode(ControllerNode):
    """The flow GPC node; ``kwargs`` go to :class:`rclpy.node.Node`."""

    NODE_NAME = 'flow_controller'
    SPECS = FLOW_CONTROLLER_PARAMS
    SUPERVISOR = FlowSupervisor
    DIAGNOSTIC = msg_defs.FLOW_CONTROLLER_DIAGNOSTIC
    COMMAND = msg_defs.FLOW_VALVE_COMMAND

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        self.subscribe(msg_defs.FLOW_MEASURED, self._on_measurement)
        self.subscribe(msg_defs.FLOW_SETPOINT, self._on_setpoint)

    @property
    def rejected_messages(self):
        """Measurements and setpoints refused so far."""
        return self.supervisor.rejected_total()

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

    def command(self, record, stamp):
        return msg_defs.joint_state(self.COMMAND, stamp, effort=record.step.duty_pct / 100.0)

    def hold(self, stamp):
        return msg_defs.joint_state(self.COMMAND, stamp, effort=0.0)      # the plunger holds


def main(args=None):
    """Entry point of ``ros2 run sprayer_control flow_controller``."""
    return run(FlowControllerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
