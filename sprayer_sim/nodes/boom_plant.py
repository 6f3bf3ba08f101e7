"""``boom_plant``: the simulated cylinder, flexible boom and field crossing as a ROS 2 node.

Subscribes ``boom/valve_command``; every ``sample_time_s`` it advances the plant to now
with the newest command stamped strictly before now (0 V until one arrives), the base
motion of the field profile sampled at every internal step, and publishes the cylinder
position on ``boom/cylinder`` and the true sensor height on ``boom/true_height``. With no
command for ``command_timeout_s`` (a control failure) the lift cylinder's load-holding
valve locks it until commands return. ``faults`` injects the faults of
:data:`sprayer_sim.faults.KINDS` ['boom_plant'].
"""

import math

from rclpy.node import Node

import msg_defs
from sprayer_control.common.conditioning import Conditioner, SignalRules
from sprayer_control.common.health import ERROR, Health, OK, ThrottledWarning, WARN
from sprayer_control.ros.failed_start import destroy_on_failed_start
from sprayer_control.ros import diagnostics, inputs
from sprayer_control.ros.parameters import declare_specs, diagnostics_period_s
from sprayer_control.ros.runner import run
from sprayer_sim.faults import actuator_command, FaultSchedule
from sprayer_sim.loops.boom_loop import BoomPlantStepper
from sprayer_sim.plants.boom import BOOM_PLANT_PARAMS, boom_rig_from_config


class BoomPlantNode(Node):
    """The boom plant simulator node; ``kwargs`` go to :class:`rclpy.node.Node`."""

    NODE_NAME = 'boom_plant'

    @destroy_on_failed_start
    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        self._warn = ThrottledWarning(self.get_logger())
        values = declare_specs(self, BOOM_PLANT_PARAMS)
        self.plant, self.motion = boom_rig_from_config(values)
        self._stepper = BoomPlantStepper(self.plant, self.motion, values['sample_time_s'])
        # Any finite voltage [V] with any stamp: the valve saturates it, the watchdog ages it.
        self._commands = Conditioner(SignalRules('valve command', 'V', max_skew_s=math.inf))
        self._command_timeout_ns = int(values['command_timeout_s'] * 1e9)
        self.faults = FaultSchedule(values['faults'], 'boom_plant')
        self._active = {}
        self.lock_events = 0
        self._voltage_v = 0.0
        self._t0_ns = None
        self._prev = None
        self._min_height = math.inf
        msg_defs.subscription(self, msg_defs.BOOM_VALVE_COMMAND, self._on_command)
        self._cylinder_pub = msg_defs.publisher(self, msg_defs.BOOM_CYLINDER)
        self._true_pub = msg_defs.publisher(self, msg_defs.BOOM_TRUE_HEIGHT)
        self._diag_pub = msg_defs.publisher(self, msg_defs.DIAGNOSTICS)
        self.create_timer(values['sample_time_s'], self._on_timer)
        self.create_timer(diagnostics_period_s(self), self._publish_diagnostics)

    @property
    def rejected_messages(self):
        """Valve commands refused so far."""
        return self._commands.rejected_total()

    def _on_command(self, msg):
        inputs.offer_joint(msg_defs.BOOM_VALVE_COMMAND, msg, 'effort',
                           self.get_clock().now().nanoseconds, self._commands.offer,
                           self._commands.refuse, self._warn)

    def _on_timer(self):
        now = self.get_clock().now()
        t_ns = now.nanoseconds
        if self._t0_ns is None:
            # The field crossing starts when the node starts (t = 0 on simulated time).
            self._t0_ns = t_ns - self._stepper.period_ns
        newest = self._commands.latest(t_ns)
        if newest is not None:
            self._voltage_v = newest.value
        # Control failure: commands stopped coming. The load-holding valve locks the
        # cylinder; it stays locked until a command stamped after the lock arrives.
        fresh = newest is not None and t_ns - newest.stamp_ns <= self._command_timeout_ns
        if not fresh and newest is not None and not self.plant.locked:
            self.plant.locked = True
            self._locked_at = t_ns
            self.lock_events += 1
        elif self.plant.locked and fresh and newest.stamp_ns > self._locked_at:
            self.plant.locked = False
        self._active = self.faults.active(t_ns * 1e-9 - self._t0_ns * 1e-9)
        voltage = actuator_command(self._voltage_v, self._active)
        cyl, height, _ = self._stepper.advance(t_ns - self._t0_ns, voltage)
        self._min_height = min(self._min_height, height)
        speed = 0.0
        if self._prev is not None and t_ns > self._prev[0]:
            speed = (cyl - self._prev[1]) / ((t_ns - self._prev[0]) * 1e-9)
        self._prev = (t_ns, cyl)
        stamp = now.to_msg()
        if 'stale' not in self._active:
            self._cylinder_pub.publish(msg_defs.joint_state(
                msg_defs.BOOM_CYLINDER, stamp, position=cyl, velocity=speed))
        self._true_pub.publish(msg_defs.joint_state(
            msg_defs.BOOM_TRUE_HEIGHT, stamp, position=height))

    def _publish_diagnostics(self):
        p = self.plant
        level, message = OK, 'simulating'
        if p.height_m <= 0.0 or self._min_height <= 0.0:
            level, message = ERROR, 'the boom has touched the ground'
        elif p.locked:
            level, message = ERROR, 'no valve command: cylinder locked'
        elif self._active:
            level = WARN
            message = 'injected faults: ' + ', '.join(str(f) for f in self._active.values())
        elif abs(p.voltage_v) >= p.valve_limit_v:
            level, message = WARN, 'servo-valve input saturated'
        values = {'locked': p.locked, 'lock_events': self.lock_events,
                  'active_faults': ' '.join(str(f) for f in self._active.values()),
                  'height_m': p.height_m, 'min_height_m': self._min_height,
                  'cylinder_m': p.cylinder_m, 'valve_v': p.voltage_v,
                  'rejected_messages': self.rejected_messages}
        diagnostics.publish(self, self._diag_pub, msg_defs.BOOM_PLANT_DIAGNOSTIC,
                            Health(level, message, values), self.get_clock().now().to_msg())


def main(args=None):
    """Entry point of ``ros2 run sprayer_control boom_plant``."""
    return run(BoomPlantNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
