"""``sprayer_plant``: the simulated liquid circuit (pump, regulating valve, section valves,
nozzles, flowmeter, pressure sensor) as a ROS 2 node.

Subscribes ``flow/valve_command`` and ``sections/state``; every ``sample_time_s`` it advances
the plant with the newest command stamped strictly before now (0 until one arrives, and 0
again, the valve driver's watchdog, when none came for ``command_timeout_s``), switches the
section valves the newest section states ask for (after their latency; states stamped
before the newest kept are refused and counted, as the controllers' inputs are), and
publishes the flowmeter on ``flow/measured``, the boom pressure on ``flow/pressure``, the
true nozzle flow on ``flow/true`` and, when the sprayer's valve has a position sensor
(``valve.position_sensor``), its reading on ``valve/position``, all stamped now. The
circuit is :class:`~sprayer_sim.plants.sprayer.SprayerPlant` of the sprayer file
``sprayer``.
"""

import math

from rclpy.node import Node
from sensor_msgs.msg import FluidPressure

import msg_defs
from sprayer_control.common.conditioning import Conditioner, refusal_text, SignalRules
from sprayer_control.common.health import Health, OK, ThrottledWarning, WARN
from sprayer_control.common.params import ParamSpec
from sprayer_control.ros.failed_start import destroy_on_failed_start
from sprayer_control.ros import diagnostics, inputs
from sprayer_control.ros.parameters import declare_specs, diagnostics_period_s
from sprayer_control.ros.runner import run
from sprayer_sim.plants.sprayer import load_sprayer, SprayerPlant
from sprayer_sim.plants.valve_driver import ValveDriver

SPRAYER_PLANT_PARAMS = (
    ParamSpec('sprayer', 'seed_rig', 'Sprayer file: a shipped name (seed_rig, field_24m) or a '
              'YAML path.', read_only=True),
    ParamSpec('initial_flow_lpm', 0.0, 'Nozzle flow the valve starts at, every section open '
              '[l/min]; 0 for a closed valve.', lo=0.0, hi=1e4, read_only=True),
    ParamSpec('initial_sections_open', True, 'The section valves start open (else closed, '
              'until sections/state opens them).', read_only=True),
    ParamSpec('flowmeter_noise_std_lpm', 0.0, 'Flowmeter white-noise standard deviation '
              '[l/min].', lo=0.0, hi=1e3, read_only=True),
    ParamSpec('flowmeter_seed', 0, 'Seed of the flowmeter noise.', lo=0, hi=2**31 - 1,
              read_only=True),
    ParamSpec('command_timeout_s', 1.0, 'Valve-driver watchdog: with no command for this long '
              'the H-bridge stops (duty 0: the plunger holds) [s].', lo=1e-3, hi=3600.0,
              read_only=True),
)


class SprayerPlantNode(Node):
    """The sprayer plant simulator node; ``kwargs`` go to :class:`rclpy.node.Node`."""

    NODE_NAME = 'sprayer_plant'

    @destroy_on_failed_start
    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        self._warn = ThrottledWarning(self.get_logger())
        values = declare_specs(self, SPRAYER_PLANT_PARAMS)
        spec = load_sprayer(values['sprayer'])
        self.plant = SprayerPlant.from_spec(spec, values['flowmeter_noise_std_lpm'],
                                            values['flowmeter_seed'])
        if values['initial_flow_lpm'] > 0.0:
            self.plant.set_operating_point(values['initial_flow_lpm'])
        self.count = spec.layout.count
        if not values['initial_sections_open']:
            # Closed before the start, the meter settled so (the sprayer has stood so).
            self.plant = SprayerPlant(spec, values['flowmeter_noise_std_lpm'],
                                      values['flowmeter_seed'],
                                      position0=self.plant.valve_position,
                                      sections_open=(False,) * self.count)
        self._ts = spec.sample_time_s
        self.driver = ValveDriver(values['command_timeout_s'])
        self._volume_m3 = 0.0
        #: The section states kept, in stamp order (any stamp ahead: the states say when
        #: they apply); refusals counted by reason.
        self.sections = Conditioner(SignalRules(
            'section states', '1 (open) / 0 (closed)', lo=0.0, hi=1.0, max_skew_s=math.inf,
            length=self.count))
        msg_defs.subscription(self, msg_defs.FLOW_VALVE_COMMAND, self._on_command)
        msg_defs.subscription(self, msg_defs.SECTION_STATES, self._on_sections)
        self._measured_pub = msg_defs.publisher(self, msg_defs.FLOW_MEASURED)
        self._pressure_pub = msg_defs.publisher(self, msg_defs.FLOW_PRESSURE)
        self._true_pub = msg_defs.publisher(self, msg_defs.FLOW_TRUE)
        self._position_pub = (msg_defs.publisher(self, msg_defs.VALVE_POSITION)
                              if spec.valve_position_sensor else None)
        self._diag_pub = msg_defs.publisher(self, msg_defs.DIAGNOSTICS)
        self.create_timer(self._ts, self._on_timer)
        self.create_timer(diagnostics_period_s(self), self._publish_diagnostics)

    def _on_command(self, msg):
        inputs.offer_joint(msg_defs.FLOW_VALVE_COMMAND, msg, 'effort',
                           self.get_clock().now().nanoseconds, self.driver.commands.offer,
                           self.driver.commands.refuse, self._warn, scale=100.0)

    @property
    def rejected_sections(self):
        """Section-state messages refused so far."""
        return self.sections.rejected_total()

    def _on_sections(self, msg):
        try:
            states = msg_defs.section_states(msg)
        except ValueError as exc:
            self.sections.refuse('malformed')
            self._warn.warn(f'ignored {msg_defs.SECTION_STATES.name}: {exc}')
            return
        stamp_ns = msg_defs.stamp_ns(msg)
        reason = self.sections.offer(self.get_clock().now().nanoseconds, stamp_ns,
                                     tuple(float(s) for s in states))
        if reason is not None:
            self._warn.warn(refusal_text(self.sections.rules, reason, states))
            return
        self.plant.command_sections(states, stamp_ns * 1e-9)

    def _on_timer(self):
        now = self.get_clock().now()
        t_ns = now.nanoseconds
        sample = self.plant.step(self.driver.duty_at(t_ns))
        self._volume_m3 += sample.meter_lpm / msg_defs.LPM_PER_M3S * self._ts
        stamp = now.to_msg()
        self._measured_pub.publish(msg_defs.joint_state(
            msg_defs.FLOW_MEASURED, stamp, position=self._volume_m3,
            velocity=sample.meter_lpm / msg_defs.LPM_PER_M3S))
        pressure = FluidPressure()
        pressure.header.stamp = stamp
        pressure.fluid_pressure = sample.boom_pressure_bar / msg_defs.BAR_PER_PA
        self._pressure_pub.publish(pressure)
        self._true_pub.publish(msg_defs.joint_state(
            msg_defs.FLOW_TRUE, stamp, velocity=sample.nozzle_flow_lpm / msg_defs.LPM_PER_M3S))
        if self._position_pub is not None:
            self._position_pub.publish(msg_defs.joint_state(
                msg_defs.VALVE_POSITION, stamp, position=sample.valve_position_rad))

    def _publish_diagnostics(self):
        s = self.plant.sample
        level, message = OK, 'simulating'
        if s.meter_status != 'ok':
            level, message = WARN, f'flowmeter {s.meter_status}'
        values = {
            'nozzle_flow_lpm': s.nozzle_flow_lpm, 'flow_measured_lpm': s.meter_lpm,
            'boom_pressure_bar': s.boom_pressure_bar, 'valve_position': s.valve_position,
            'sections_open': ''.join('1' if on else '0' for on in s.section_states),
            'duty_applied_pct': self.driver.duty_pct,
            'watchdog_trips': self.driver.watchdog_trips,
            'rejected_messages': self.driver.commands.rejected_total() + self.rejected_sections,
            **self.sections.counts('rejected_sections_'),
        }
        diagnostics.publish(self, self._diag_pub, msg_defs.SPRAYER_PLANT_DIAGNOSTIC,
                            Health(level, message, values), self.get_clock().now().to_msg())


def main(args=None):
    """Entry point of ``ros2 run sprayer_control sprayer_plant``."""
    return run(SprayerPlantNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
