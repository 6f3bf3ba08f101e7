"""``boom_controller``: the boom-height cascade (P on the cylinder, filtered PID on the height).

Subscribes ``boom/height`` (sensor_msgs/Range), ``boom/cylinder`` and
``boom/height_setpoint``; publishes ``boom/valve_command`` every ``sample_time_s`` and its
health on ``/diagnostics``. Each control instant uses the newest valid height reading and
cylinder sample stamped strictly before it (the ``msg_defs`` timing rule). A Range is a
height only when ``min_range <= range <= max_range`` (REP 117): -Inf, +Inf, NaN and
out-of-range values are counted and never used; neither are readings stamped in the
future. The controller holds, then raises the boom, when the height is stale (see
:mod:`sprayer_control.boom.controller`), and stops the valve when the cylinder is.
"""

import math
import time

from rclpy.node import Node

import msg_defs
from sprayer_control.boom.controller import BOOM_CONTROLLER_PARAMS, BoomController
from sprayer_control.ros import diagnostics
from sprayer_control.ros.parameters import declare_specs, ParamBinding
from sprayer_control.ros.runner import run


class BoomControllerNode(Node):
    """The boom-height controller node; ``kwargs`` go to :class:`rclpy.node.Node`."""

    #: Readings stamped further than this in the future are discarded [ns].
    SKEW_NS = 500_000_000
    #: Cylinder positions beyond ±this are implausible [m].
    MAX_CYLINDER_M = 10.0

    def __init__(self, **kwargs):
        super().__init__('boom_controller', **kwargs)
        self._warn = diagnostics.ThrottledWarning(self.get_logger())
        values = declare_specs(self, BOOM_CONTROLLER_PARAMS)
        self.controller = BoomController(values)
        self._binding = ParamBinding(self, BOOM_CONTROLLER_PARAMS, values,
                                     BoomController.prepare, self.controller.apply)
        self._heights = msg_defs.StampedBuffer()      # valid heights [m]
        self._cylinder = msg_defs.StampedBuffer()     # cylinder position [m]
        self._start_ns = self.get_clock().now().nanoseconds
        self._had_cylinder = False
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

    def _from_the_future(self, msg):
        return msg_defs.stamp_ns(msg) > self.get_clock().now().nanoseconds + self.SKEW_NS

    def _on_height(self, msg):
        r = msg.range
        if not (math.isfinite(r) and msg.min_range <= r <= msg.max_range) or \
                self._from_the_future(msg):
            self.invalid_readings += 1
            return
        self._heights.add(msg_defs.stamp_ns(msg), float(r))

    def _on_cylinder(self, msg):
        try:
            x = msg_defs.joint_value(msg_defs.BOOM_CYLINDER, msg, 'position')
        except ValueError as exc:
            self.rejected_messages += 1
            self._warn.warn(f'ignored cylinder message: {exc}')
            return
        if math.isfinite(x) and abs(x) < self.MAX_CYLINDER_M and not self._from_the_future(msg):
            self._cylinder.add(msg_defs.stamp_ns(msg), x)
            self._had_cylinder = True
        else:
            self.rejected_messages += 1

    def _on_setpoint(self, msg):
        try:
            used = self.controller.set_setpoint(float(msg.data))
        except ValueError as exc:
            self.rejected_messages += 1
            self._warn.warn(f'ignored height setpoint: {exc}')
            return
        if used != msg.data:
            self._warn.warn(f'height setpoint {msg.data} m clamped to {used} m')

    def _on_timer(self):
        now = self.get_clock().now()
        t_ns = now.nanoseconds
        h = self._heights.latest_before(t_ns)
        c = self._cylinder.latest_before(t_ns)
        tuning = self.controller.tuning
        if c is not None and t_ns - c[0] > tuning.cylinder_timeout_s * 1e9:
            c = None
        age = (t_ns - (h[0] if h else self._start_ns)) / 1e9     # as simulate_boom_loop
        t0 = time.perf_counter()
        step = self.controller.step(h[1] if h else None, c[1] if c else None, age)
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
        elif w.modes.get('fault_raise'):
            level, message = diagnostics.ERROR, 'height lost: raising the boom'
        elif w.modes.get('stop_no_cylinder') and self._had_cylinder:
            level, message = diagnostics.ERROR, 'valve stopped: no cylinder position'
        elif w.modes.get('stop_no_cylinder'):
            level, message = diagnostics.WARN, 'valve stopped: no cylinder position yet'
        elif w.modes.get('hold_no_height'):
            level, message = diagnostics.WARN, 'holding: no valid height reading'
        elif self.controller.not_tracking:
            level, message = diagnostics.WARN, 'not tracking the height setpoint'
        elif w.saturated:
            level, message = diagnostics.WARN, 'servo-valve command saturated'
        summary.update({
            'setpoint_m': self.controller.setpoint_m,
            'height_m': step.height_m if step and step.height_m is not None else float('nan'),
            'cylinder_ref_m': self.controller.cylinder_ref_m,
            'valve_v': self.controller.voltage_v,
            'not_tracking': self.controller.not_tracking,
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
