"""``flow_controller``: the spray-liquid flow loop (constrained GPC or PSF law) as a ROS 2 node.

Subscribes ``flow/setpoint`` and ``flow/measured``, publishes ``flow/valve_command`` every
``sample_time_s`` on its timer and its health on ``/diagnostics`` every second. The
``solver`` parameter picks a QP solver of the constrained GPC or one of the explicit laws
(the equivalent filtered Smith predictor with anti-windup), switchable at run time. Each
control instant t uses the newest measurement stamped strictly before t (the timing rule
of ``msg_defs``). Parameters: see
:data:`~sprayer_control.flow.controller.FLOW_CONTROLLER_PARAMS`; an invalid update is
rejected with the reason and the running controller is left as it was.
"""

from dataclasses import dataclass
import math
import time

from rclpy.node import Node

import msg_defs
from sprayer_control.flow.controller import (FLOW_CONTROLLER_PARAMS, FlowController,
                                             OffRateAlarm)
from sprayer_control.ros import diagnostics
from sprayer_control.ros.parameters import declare_specs, ParamBinding
from sprayer_control.ros.runner import run


@dataclass
class ControlRecord:
    """What one control instant did, handed to :attr:`FlowControllerNode.step_observers`.

    t_ns: control instant [ns]; step: the core's FlowStep; compute_s: wall time of the
    step [s]; measurement_stamp_ns: stamp of the measurement used (None if none); fresh:
    False when that measurement had already been used; alarm: the off-rate alarm's state.
    """

    t_ns: int
    step: object
    compute_s: float
    measurement_stamp_ns: int
    fresh: bool
    alarm: bool = False


class FlowControllerNode(Node):
    """The flow GPC node; ``kwargs`` go to :class:`rclpy.node.Node`."""

    def __init__(self, **kwargs):
        super().__init__('flow_controller', **kwargs)
        self._warn = diagnostics.ThrottledWarning(self.get_logger())
        values = declare_specs(self, FLOW_CONTROLLER_PARAMS)
        self.controller = FlowController(values)
        self._binding = ParamBinding(self, FLOW_CONTROLLER_PARAMS, values,
                                     FlowController.prepare, self.controller.apply)
        self._samples = msg_defs.StampedBuffer()         # flow [l/min]
        self._setpoint_lpm = None
        self._last_stamp = None
        self._start_ns = self.get_clock().now().nanoseconds
        self._alarm = OffRateAlarm()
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
        self._warn.warn(f'ignored {what}')

    def _on_measurement(self, msg):
        try:
            flow_m3s = msg_defs.joint_value(msg_defs.FLOW_MEASURED, msg, 'velocity')
        except ValueError as exc:
            self._reject(str(exc))
            return
        flow = flow_m3s * msg_defs.LPM_PER_M3S
        cfg = self.controller.config
        if not (math.isfinite(flow) and 0.0 <= flow <= cfg['max_flow_lpm']):
            self._reject(f'implausible flow measurement {flow} l/min')
            return
        stamp = msg_defs.stamp_ns(msg)
        if stamp > self.get_clock().now().nanoseconds + cfg['max_stamp_skew_s'] * 1e9:
            self._reject(f'flow measurement stamped {stamp * 1e-9:.3f} s, in the future')
            return
        # Samples stamped in the far past are simply older than the timeout: stale.
        self._samples.add(stamp, flow)

    def _on_setpoint(self, msg):
        value = float(msg.data)
        if not math.isfinite(value) or value < 0.0:
            self._reject(f'flow setpoint {value} m^3/s (must be finite and >= 0)')
            return
        self._setpoint_lpm = value * msg_defs.LPM_PER_M3S

    def measurement_timeout_ns(self):
        """The staleness limit in use [ns]."""
        cfg = self.controller.config
        timeout = cfg['measurement_timeout_s'] or 2.0 * cfg['sample_time_s']
        return int(timeout * 1e9)

    def _on_timer(self):
        now = self.get_clock().now()
        t_ns = now.nanoseconds
        timeout = self.measurement_timeout_ns()
        sample = self._samples.latest_before(t_ns)
        if sample is not None and t_ns - sample[0] > timeout:
            sample = None
        stamp, flow = sample if sample else (None, None)
        # No fresh sample within the timeout is a fault, but not before the first one had
        # the time to arrive.
        stale = sample is None and (self._last_stamp is not None or
                                    t_ns - self._start_ns > timeout)
        fresh = stamp is not None and stamp != self._last_stamp
        t0 = time.perf_counter()
        step = self.controller.step(self._setpoint_lpm, flow if fresh else None, stale=stale)
        compute_s = time.perf_counter() - t0
        cfg = self.controller.config
        self._alarm.pct, self._alarm.delay_s = cfg['off_rate_pct'], cfg['off_rate_delay_s']
        self._alarm.update(t_ns * 1e-9, step.setpoint_lpm, step.flow_lpm, stale)
        if stamp is not None:
            self._last_stamp = stamp
        self._command_pub.publish(msg_defs.joint_state(
            msg_defs.FLOW_VALVE_COMMAND, now.to_msg(), effort=step.duty_pct / 100.0))
        res = step.result
        self._window.add(res.qp.iterations if res else 0, compute_s,
                         res.saturated if res else False,
                         res.qp.status if res else step.mode, step.mode, fresh)
        self._last_step = step
        record = ControlRecord(t_ns, step, compute_s, stamp, fresh, self._alarm.active)
        for observer in self.step_observers:
            observer(record)

    def _publish_diagnostics(self):
        summary = self._window.summary()
        step = self._last_step
        w = self._window
        t_s = self.get_clock().now().nanoseconds * 1e-9
        solver_ok = ('optimal', 'converged', 'explicit')
        level, message = diagnostics.OK, 'controlling'
        if w.steps == 0:
            level, message = diagnostics.WARN, 'no control step in the last period'
        elif w.modes.get('fault_stale_measurement'):
            level, message = diagnostics.ERROR, 'flow measurement stale: valve held (duty 0)'
        elif w.modes.get('hold_no_measurement'):
            level, message = diagnostics.WARN, 'holding the valve: no flow measurement yet'
        elif w.modes.get('hold_no_setpoint'):
            level, message = diagnostics.WARN, 'holding the valve: no flow setpoint yet'
        elif self._alarm.active:
            level = diagnostics.WARN
            message = (f'off-rate: not tracking the setpoint for '
                       f'{self._alarm.off_for_s(t_s):.1f} s')
        elif w.saturated == w.steps:
            level, message = diagnostics.WARN, 'valve command saturated'
        elif any(k not in solver_ok + tuple(w.modes) for k in w.statuses):
            level, message = diagnostics.WARN, 'solver did not converge on some steps'
        elif w.stale:
            level, message = diagnostics.WARN, 'some steps reused an old measurement'
        summary['off_rate_alarm'] = self._alarm.active
        summary['off_rate_for_s'] = self._alarm.off_for_s(t_s)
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
