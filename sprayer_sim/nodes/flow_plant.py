"""``flow_plant``: the simulated valve, boom piping and flowmeter as a ROS 2 node.

Subscribes ``flow/valve_command``; every ``sample_time_s`` it advances the plant with the
newest command stamped strictly before now (the timing rule of ``msg_defs``: the duty held
over the last period; 0 until a command arrives, and 0 again, the valve driver's watchdog,
when none came for ``command_timeout_s``), then publishes the flowmeter reading on
``flow/measured`` and the true flow on ``flow/true``, both stamped now. The ``faults``
parameter injects the faults of :data:`sprayer_sim.faults.KINDS` ['flow_plant'].
"""


import numpy as np
from rclpy.node import Node

import msg_defs
from sprayer_control.common.health import Health, OK, ThrottledWarning, WARN
from sprayer_control.ros.failed_start import destroy_on_failed_start
from sprayer_control.ros import diagnostics, inputs
from sprayer_control.ros.parameters import declare_specs, diagnostics_period_s
from sprayer_control.ros.runner import run
from sprayer_sim.faults import actuator_command, FaultSchedule
from sprayer_sim.plants.flow import FLOW_PLANT_PARAMS, faulty_reading, flow_rig_from_config
from sprayer_sim.plants.valve_driver import ValveDriver


class FlowPlantNode(Node):
    """The flow plant simulator node; ``kwargs`` go to :class:`rclpy.node.Node`."""

    NODE_NAME = 'flow_plant'

    MAX_CATCH_UP = 100

    @destroy_on_failed_start
    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        self._warn = ThrottledWarning(self.get_logger())
        values = declare_specs(self, FLOW_PLANT_PARAMS)
        self.plant, self.meter = flow_rig_from_config(values)
        self._ts = values['sample_time_s']
        self.faults = FaultSchedule(values['faults'], 'flow_plant')
        self._fault_rng = np.random.default_rng(values['flowmeter_seed'] + 1)
        self._t0_ns = self.get_clock().now().nanoseconds
        self._active = {}
        self.driver = ValveDriver(values['command_timeout_s'])
        self._last_ns = None
        self._volume_m3 = 0.0
        self._last_reading = None
        self._out_of_range = 0

        msg_defs.subscription(self, msg_defs.FLOW_VALVE_COMMAND, self._on_command)
        self._measured_pub = msg_defs.publisher(self, msg_defs.FLOW_MEASURED)
        self._true_pub = msg_defs.publisher(self, msg_defs.FLOW_TRUE)
        self._diag_pub = msg_defs.publisher(self, msg_defs.DIAGNOSTICS)
        self.create_timer(self._ts, self._on_timer)
        self.create_timer(diagnostics_period_s(self), self._publish_diagnostics)

    @property
    def rejected_messages(self):
        """Valve commands refused so far."""
        return self.driver.commands.rejected_total()

    def _on_command(self, msg):
        inputs.offer_joint(msg_defs.FLOW_VALVE_COMMAND, msg, 'effort',
                           self.get_clock().now().nanoseconds, self.driver.commands.offer,
                           self.driver.commands.refuse, self._warn, scale=100.0)

    def _on_timer(self):
        now = self.get_clock().now()
        t_ns = now.nanoseconds
        duty_pct = self.driver.duty_at(t_ns)
        self._active = self.faults.active((t_ns - self._t0_ns) / 1e9)
        duty = actuator_command(duty_pct, self._active)
        # Physics does not skip: a late timer (lost tick, wall-time hiccup) advances the
        # plant by every sample period that has passed, at most MAX_CATCH_UP.
        periods = 1
        if self._last_ns is not None and t_ns > self._last_ns:
            periods = min(max(1, round((t_ns - self._last_ns) / (self._ts * 1e9))),
                          self.MAX_CATCH_UP)
        self._last_ns = t_ns
        for _ in range(periods):
            flow = self.plant.step(duty)
        reading = self.meter.measure(flow)
        self._last_reading = reading
        self._out_of_range += reading.status != 'ok'
        self._volume_m3 += reading.flow_lpm / msg_defs.LPM_PER_M3S * self._ts * periods
        stamp = now.to_msg()
        value = faulty_reading(reading.flow_lpm, self._active, self._fault_rng)
        if value is not None:
            self._measured_pub.publish(msg_defs.joint_state(
                msg_defs.FLOW_MEASURED, stamp, position=self._volume_m3,
                velocity=value / msg_defs.LPM_PER_M3S))
        self._true_pub.publish(msg_defs.joint_state(
            msg_defs.FLOW_TRUE, stamp, velocity=flow / msg_defs.LPM_PER_M3S))

    def _publish_diagnostics(self):
        reading = self._last_reading
        level, message = OK, 'simulating'
        if reading is not None and reading.status != 'ok':
            level, message = WARN, f'flowmeter {reading.status}'
        if self._active:
            level = WARN
            message = 'injected faults: ' + ', '.join(str(f) for f in self._active.values())
        values = {
            'active_faults': ' '.join(str(f) for f in self._active.values()),
            'watchdog_trips': self.driver.watchdog_trips,
            'last_watchdog_trip_s': ('never' if self.driver.last_trip_ns is None else
                                     f'{self.driver.last_trip_ns * 1e-9:.3f}'),
            'flow_true_lpm': self.plant.flow_lpm,
            'flow_measured_lpm': reading.flow_lpm if reading else float('nan'),
            'flowmeter_status': reading.status if reading else 'no sample yet',
            'samples_out_of_range': self._out_of_range,
            'duty_applied_pct': self.driver.duty_pct,
            'volume_m3': self._volume_m3,
            'rejected_messages': self.rejected_messages,
        }
        diagnostics.publish(self, self._diag_pub, msg_defs.FLOW_PLANT_DIAGNOSTIC,
                            Health(level, message, values), self.get_clock().now().to_msg())


def main(args=None):
    """Entry point of ``ros2 run sprayer_control flow_plant``."""
    return run(FlowPlantNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
