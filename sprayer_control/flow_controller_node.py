"""``flow_controller``: the spray-liquid flow loop (constrained GPC or PSF law) as a ROS 2 node.

Subscribes ``flow/setpoint`` and ``flow/measured``, publishes ``flow/valve_command`` every
``sample_time_s`` on its timer and its health on ``/diagnostics`` every second. The
``solver`` parameter picks a QP solver of the constrained GPC or one of the explicit laws
(the equivalent filtered Smith predictor with anti-windup), switchable at run time. Each
control instant t uses the newest measurement stamped strictly before t (the timing rule
of ``msg_defs``). Parameters: see
:data:`~sprayer_control.flow_controller.FLOW_CONTROLLER_PARAMS`; an invalid update is
rejected with the reason and the running controller is left as it was.
"""

from dataclasses import dataclass
import math
import time

from rclpy.node import Node

import msg_defs
from sprayer_control import diagnostics
from sprayer_control.flow_controller import FLOW_CONTROLLER_PARAMS, FlowController
from sprayer_control.node_runner import run
from sprayer_control.ros_params import declare_specs, ParamBinding


@dataclass
class ControlRecord:
    """What one control instant did, handed to :attr:`FlowControllerNode.step_observers`.

    t_ns: control instant [ns]; step: the core's FlowStep; compute_s: wall time of the
    step [s]; measurement_stamp_ns: stamp of the measurement used (None if none); fresh:
    False when that measurement had already been used.
    """

    t_ns: int
    step: object
    compute_s: float
    measurement_stamp_ns: int
    fresh: bool


class FlowControllerNode(Node):
    """The flow GPC node; ``kwargs`` go to :class:`rclpy.node.Node`."""

    def __init__(self, **kwargs):
        super().__init__('flow_controller', **kwargs)
        values = declare_specs(self, FLOW_CONTROLLER_PARAMS)
        self.controller = FlowController(values)
        self._binding = ParamBinding(self, FLOW_CONTROLLER_PARAMS, values,
                                     FlowController.prepare, self.controller.apply)
        self._samples = msg_defs.StampedBuffer()         # flow [l/min]
        self._setpoint_lpm = None
        self._last_stamp = None
        self.rejected_messages = 0
        #: Callables called with a ControlRecord after every control instant.
        self.step_observers = []
        self._window = diagnostics.StepWindow()
        self._last_step = None

        msg_defs.subscription(self, msg_defs.FLOW_MEASURED, self._on_measurement)
        msg_defs.subscription(self, msg_defs.FLOW_SETPOINT, self._on_setpoint)
        self._command_pub = msg_defs.publisher(self, msg_defs.FLOW_VALVE_COMMAND)
        self._diag_pub = msg_defs.publisher(self, msg_defs.DIAGNOSTICS)
        self.create_timer(values['sample_time_s'], self._on_timer)
        self.create_timer(1.0, self._publish_diagnostics)

    def _reject(self, what):
        self.rejected_messages += 1
        self.get_logger().warning(f'ignored {what}', throttle_duration_sec=5.0)

    def _on_measurement(self, msg):
        try:
            flow_m3s = msg_defs.joint_value(msg_defs.FLOW_MEASURED, msg, 'velocity')
        except ValueError as exc:
            self._reject(str(exc))
            return
        if not math.isfinite(flow_m3s):
            self._reject(f'non-finite flow measurement {flow_m3s}')
            return
        self._samples.add(msg_defs.stamp_ns(msg), flow_m3s * msg_defs.LPM_PER_M3S)

    def _on_setpoint(self, msg):
        value = float(msg.data)
        if not math.isfinite(value) or value < 0.0:
            self._reject(f'flow setpoint {value} m^3/s (must be finite and >= 0)')
            return
        self._setpoint_lpm = value * msg_defs.LPM_PER_M3S

    def _on_timer(self):
        now = self.get_clock().now()
        t_ns = now.nanoseconds
        sample = self._samples.latest_before(t_ns)
        stamp, flow = sample if sample else (None, None)
        fresh = stamp is not None and stamp != self._last_stamp
        t0 = time.perf_counter()
        step = self.controller.step(self._setpoint_lpm, flow)
        compute_s = time.perf_counter() - t0
        self._last_stamp = stamp
        self._command_pub.publish(msg_defs.joint_state(
            msg_defs.FLOW_VALVE_COMMAND, now.to_msg(), effort=step.duty_pct / 100.0))
        res = step.result
        self._window.add(res.qp.iterations if res else 0, compute_s,
                         res.saturated if res else False,
                         res.qp.status if res else 'none', step.mode, fresh)
        self._last_step = step
        record = ControlRecord(t_ns, step, compute_s, stamp, fresh)
        for observer in self.step_observers:
            observer(record)

    def _publish_diagnostics(self):
        summary = self._window.summary()
        step = self._last_step
        w = self._window
        level, message = diagnostics.OK, 'controlling'
        if w.steps == 0:
            level, message = diagnostics.WARN, 'no control step in the last period'
        elif w.modes.get('hold_no_measurement'):
            level, message = diagnostics.WARN, 'holding the valve: no flow measurement yet'
        elif w.modes.get('hold_no_setpoint'):
            level, message = diagnostics.WARN, 'holding the valve: no flow setpoint yet'
        elif any(k not in ('optimal', 'converged', 'explicit') for k in w.statuses):
            level, message = diagnostics.WARN, 'solver did not converge on some steps'
        elif w.stale:
            level, message = diagnostics.WARN, 'some steps reused an old measurement'
        cfg = self.controller.config
        summary.update({
            'solver': cfg['solver'] + (f' (alpha {cfg["gpad_alpha"]:g})'
                                       if cfg['solver'] == 'gpad' else ''),
            'duty_pct': self.controller.duty_pct,
            'flow_lpm': step.flow_lpm if step and step.flow_lpm is not None else float('nan'),
            'setpoint_lpm': self._setpoint_lpm if self._setpoint_lpm is not None
            else float('nan'),
            'rejected_messages': self.rejected_messages,
        })
        now = self.get_clock().now().to_msg()
        self._diag_pub.publish(diagnostics.array(now, [diagnostics.status(
            f'{self.get_name()}: flow GPC', 'flow_valve', level, message, summary)]))
        self._window.reset()


def main(args=None):
    """Entry point of ``ros2 run sprayer_control flow_controller``."""
    return run(FlowControllerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
