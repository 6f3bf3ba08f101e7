"""``flow_controller``: the spray-liquid flow loop (constrained GPC or PSF law) as a ROS 2 node.

Subscribes ``flow/setpoint``, ``flow/measured`` and ``flow/pressure`` (for the excitation
test's pressure envelope), publishes ``flow/valve_command`` every ``sample_time_s`` on its
timer and its health on ``/diagnostics`` every second, and serves the excitation test's
start and abort (std_srvs/Trigger, ``msg_defs.SERVICES``). The node converts messages and
parameters; the policy (conditioning, staleness, alarm, health, the excitation test) is the
ROS-free :class:`~sprayer_control.flow.supervisor.FlowSupervisor`. Parameters: see
:data:`~sprayer_control.flow.supervisor.FLOW_SUPERVISOR_PARAMS`; an invalid update is
rejected with the reason and the running controller is left as it was.
"""

import msg_defs
from sprayer_control.common.conditioning import refusal_text
from sprayer_control.flow.supervisor import FLOW_SUPERVISOR_PARAMS, FlowSupervisor
from sprayer_control.ros.failed_start import destroy_on_failed_start
from sprayer_control.ros import inputs
from sprayer_control.ros.controller_node import ControllerNode
from sprayer_control.ros.runner import run


class FlowControllerNode(ControllerNode):
    """The flow GPC node; ``kwargs`` go to :class:`rclpy.node.Node`."""

    NODE_NAME = 'flow_controller'
    SPECS = FLOW_SUPERVISOR_PARAMS
    SUPERVISOR = FlowSupervisor
    DIAGNOSTIC = msg_defs.FLOW_CONTROLLER_DIAGNOSTIC
    COMMAND = msg_defs.FLOW_VALVE_COMMAND

    @destroy_on_failed_start
    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        self.subscribe(msg_defs.FLOW_MEASURED, self._on_measurement)
        self.subscribe(msg_defs.FLOW_SETPOINT, self._on_setpoint)
        self.subscribe(msg_defs.FLOW_PRESSURE, self._on_pressure)
        msg_defs.service(self, msg_defs.FLOW_EXCITATION_START, self._on_excitation_start)
        msg_defs.service(self, msg_defs.FLOW_EXCITATION_ABORT, self._on_excitation_abort)

    @property
    def rejected_messages(self):
        """Measurements, setpoints and pressures refused so far."""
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

    def _on_pressure(self, msg):
        p = msg.fluid_pressure * msg_defs.BAR_PER_PA
        reason = self.supervisor.on_pressure(self._now_ns(), msg_defs.stamp_ns(msg), p)
        if reason is not None:
            self._warn.warn(refusal_text(self.supervisor.pressure.rules, reason, p))

    def _on_excitation_start(self, request, response):
        with self._lock:
            if self.supervisor is None or self.lifecycle_state != 'active':
                response.success = False
                response.message = f'not controlling ({self.lifecycle_state}): no test'
            else:
                try:
                    response.message = self.supervisor.start_excitation(self._now_ns())
                    response.success = True
                except ValueError as exc:
                    response.success, response.message = False, f'not started: {exc}'
        self.get_logger().info(response.message)
        return response

    def _on_excitation_abort(self, request, response):
        with self._lock:
            running = self.supervisor is not None and self.supervisor.abort_excitation()
        response.success = running
        response.message = ('excitation test aborted: the valve holds at the next control '
                            'instant, then regulation resumes' if running else
                            'no excitation test is running')
        self.get_logger().info(response.message)
        return response

    def command(self, record, stamp):
        return msg_defs.joint_state(self.COMMAND, stamp, effort=record.step.duty_pct / 100.0)

    def hold(self, stamp):
        return msg_defs.joint_state(self.COMMAND, stamp, effort=0.0)      # the plunger holds


def main(args=None):
    """Entry point of ``ros2 run sprayer_control flow_controller``."""
    return run(FlowControllerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
