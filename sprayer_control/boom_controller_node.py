"""``boom_controller``: the boom-height cascade (P on the cylinder, filtered PID on the height).

Subscribes ``boom/height`` (sensor_msgs/Range), ``boom/cylinder`` and
``boom/height_setpoint``; publishes ``boom/valve_command`` every ``sample_time_s`` and its
health on ``/diagnostics``. Each control instant uses the newest valid height reading and
cylinder sample stamped strictly before it (the ``msg_defs`` timing rule). A Range is a
height only when ``min_range <= range <= max_range`` (REP 117): -Inf, +Inf, NaN and
out-of-range values are counted and never used.
"""

import math
import time

from rclpy.node import Node

import msg_defs
from sprayer_control import diagnostics
from sprayer_control.boom_controller import BOOM_CONTROLLER_PARAMS, BoomController
from sprayer_control.node_runner import run
from sprayer_control.ros_params import declare_specs, ParamBinding


class BoomControllerNode(Node):
    """The boom-height controller node; ``kwargs`` go to :class:`rclpy.node.Node`."""

    def __init__(self, **kwargs):
        super().__init__('boom_controller', **kwargs)
        values = declare_specs(self, BOOM_CONTROLLER_PARAMS)
        self.controller = BoomController(values)
        self._binding = ParamBinding(self, BOOM_CONTROLLER_PARAMS, values,
                                     BoomController.prepare, self.controller.apply)
        self._heights = msg_defs.StampedBuffer()      # valid heights [m]
        self._cylinder = msg_defs.StampedBuffer()     # cylinder position [m]
        self.invalid_readings = 0
        self.rejected_messages = 0
        #: Callables called with (t_ns, BoomStep, compute_s) after every control instant.
        self.step_observers = []
        self._window = diagnostics.StepWindow()
        self._last_step = None
        msg_defs.subscription(self, msg_defs.BOOM_HEIGHT, self._on_height)
        msg_defs.subscription(self, msg_defs.BOOM_CYLINDER, self._on_cylinder)
        msg_defs.subscription(self, msg_defs.BOOM_HEIGHT_SETPOINT, self._on_setpoint)
        self._command_pub = msg_defs.publisher(self, msg_defs.BOOM_VALVE_COMMAND)
        self._diag_pub = msg_defs.publisher(self, msg_defs.DIAGNOSTICS)
        self.create_timer(values['sample_time_s'], self._on_timer)
        self.create_timer(1.0, self._publish_diagnostics)

    def _on_height(self, msg):
        r = msg.range
        if not (math.isfinite(r) and msg.min_range <= r <= msg.max_range):
            self.invalid_readings += 1
            return
        self._heights.add(msg_defs.stamp_ns(msg), float(r))

    def _on_cylinder(self, msg):
        try:
            x = msg_defs.joint_value(msg_defs.BOOM_CYLINDER, msg, 'position')
        except ValueError as exc:
            self.rejected_messages += 1
            self.get_logger().warning(f'ignored cylinder message: {exc}',
                                      throttle_duration_sec=5.0)
            return
        if math.isfinite(x):
            self._cylinder.add(msg_defs.stamp_ns(msg), x)
        else:
            self.rejected_messages += 1

    def _on_setpoint(self, msg):
        try:
            used = self.controller.set_setpoint(float(msg.data))
        except ValueError as exc:
            self.rejected_messages += 1
            self.get_logger().warning(f'ignored height setpoint: {exc}',
                                      throttle_duration_sec=5.0)
            return
        if used != msg.data:
            self.get_logger().warning(f'height setpoint {msg.data} m clamped to {used} m',
                                      throttle_duration_sec=5.0)

    def _on_timer(self):
        now = self.get_clock().now()
        t_ns = now.nanoseconds
        h = self._heights.latest_before(t_ns)
        c = self._cylinder.latest_before(t_ns)
        t0 = time.perf_counter()
        step = self.controller.step(h[1] if h else None, c[1] if c else None)
        compute_s = time.perf_counter() - t0
        self._command_pub.publish(msg_defs.joint_state(
            msg_defs.BOOM_VALVE_COMMAND, now.to_msg(), effort=step.voltage_v))
        self._window.add(0, compute_s, step.saturated, 'explicit', step.mode, True)
        self._last_step = step
        for observer in self.step_observers:
            observer(t_ns, step, compute_s)

    def _publish_diagnostics(self):
        w = self._window
        summary = w.summary()
        for key in ('iterations_mean', 'iterations_max', 'solver_status',
                    'steps_without_new_measurement'):
            summary.pop(key)
        step = self._last_step
        level, message = diagnostics.OK, 'controlling'
        if w.steps == 0:
            level, message = diagnostics.WARN, 'no control step in the last period'
        elif w.modes.get('stop_no_cylinder'):
            level, message = diagnostics.WARN, 'valve stopped: no cylinder position yet'
        elif w.modes.get('hold_no_height'):
            level, message = diagnostics.WARN, 'holding: no valid height reading yet'
        elif w.saturated:
            level, message = diagnostics.WARN, 'servo-valve command saturated'
        summary.update({
            'setpoint_m': self.controller.setpoint_m,
            'height_m': step.height_m if step and step.height_m is not None else float('nan'),
            'cylinder_ref_m': self.controller.cylinder_ref_m,
            'valve_v': self.controller.voltage_v,
            'invalid_readings': self.invalid_readings,
            'rejected_messages': self.rejected_messages,
        })
        self._diag_pub.publish(diagnostics.array(self.get_clock().now().to_msg(), [
            diagnostics.status(f'{self.get_name()}: boom height', 'boom_servo_valve', level,
                               message, summary)]))
        w.reset()


def main(args=None):
    """Entry point of ``ros2 run sprayer_control boom_controller``."""
    return run(BoomControllerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
