"""``field_pass``: the vehicle of a simulated field pass as a ROS 2 node.

Every ``sample_time_s`` it publishes the pass's odometry on ``vehicle/odom`` (position,
heading and forward speed, from ``map_frame_id`` to ``vehicle_frame_id``) and the section
states on ``sections/state`` (commanded ahead of the pass's schedule by the valves' latency
and the lines' refill, :class:`~sprayer_sim.scenarios.field_pass.LeadSchedule`), stamped
now, from the standard pass (:func:`~sprayer_sim.scenarios.field_pass.standard_pass`) of
the sprayer file ``sprayer`` at ``rate_lha``. With ``prescription_out`` it also writes the pass's
prescription zones there as GeoJSON at start-up, for the rate controller's
``prescription_file``.
"""


from rclpy.node import Node

import msg_defs
from sprayer_control.common.health import Health, OK
from sprayer_control.common.params import ParamSpec
from sprayer_control.rate.prescription import PrescriptionMap
from sprayer_control.ros.failed_start import destroy_on_failed_start
from sprayer_control.ros import diagnostics
from sprayer_control.ros.parameters import declare_specs, diagnostics_period_s
from sprayer_control.ros.runner import run
from sprayer_sim.plants.sprayer import load_sprayer
from sprayer_sim.scenarios.field_pass import LeadSchedule, standard_pass

FIELD_PASS_PARAMS = (
    ParamSpec('sprayer', 'seed_rig', 'Sprayer file whose boom and nozzles the pass is built '
              'for: a shipped name or a YAML path.', read_only=True),
    ParamSpec('rate_lha', 200.0, 'Target rate of the pass [l/ha].', lo=1.0, hi=1e5,
              read_only=True),
    ParamSpec('zone_rate_lha', 150.0, 'Rate of the pass\'s prescription zone [l/ha].', lo=0.0,
              hi=1e5, read_only=True),
    ParamSpec('prescription_out', '', 'Write the prescription zones to this GeoJSON file at '
              'start-up (empty: do not).', read_only=True),
    ParamSpec('map_frame_id', 'map', 'The odometry\'s header.frame_id: the frame of the pose '
              '(and of the prescription zones).', read_only=True),
    ParamSpec('vehicle_frame_id', 'base_link', 'The odometry\'s child_frame_id: the vehicle '
              '(its twist is in this frame).', read_only=True),
)


class FieldPassNode(Node):
    """The field-pass vehicle node; ``kwargs`` go to :class:`rclpy.node.Node`."""

    NODE_NAME = 'field_pass'

    @destroy_on_failed_start
    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        values = declare_specs(self, FIELD_PASS_PARAMS)
        spec = load_sprayer(values['sprayer'])
        self.scenario = standard_pass(spec.layout, spec.nozzle, values['rate_lha'],
                                      values['zone_rate_lha'])
        # The sections commanded ahead of the nozzles' schedule by latency and refill.
        self.commands = LeadSchedule(spec, self.scenario, values['rate_lha'])
        if values['prescription_out']:
            PrescriptionMap.from_zones(self.scenario.zone_polygons(),
                                       default_rate_lha=values['rate_lha']).to_geojson(
                values['prescription_out'])
        self._odom_pub = msg_defs.publisher(self, msg_defs.VEHICLE_ODOMETRY)
        self._sections_pub = msg_defs.publisher(self, msg_defs.SECTION_STATES)
        self._diag_pub = msg_defs.publisher(self, msg_defs.DIAGNOSTICS)
        self.create_timer(spec.sample_time_s, self._on_timer)
        self.create_timer(diagnostics_period_s(self), self._publish_diagnostics)
        self._t_s = 0.0
        self._frames = (values['map_frame_id'], values['vehicle_frame_id'])

    def _on_timer(self):
        now = self.get_clock().now()
        t = now.nanoseconds * 1e-9
        self._t_s = t
        self._odom_pub.publish(msg_defs.odometry_msg(
            now.to_msg(), self._frames, *self.scenario.pose(t), self.scenario.speed_ms(t)))
        self._sections_pub.publish(msg_defs.section_states_msg(now.to_msg(),
                                                               self.commands.states_at(t)))

    def _publish_diagnostics(self):
        t = self._t_s
        values = {'t_s': t, 'speed_kmh': float(self.scenario.speed_kmh(t)),
                  'duration_s': self.scenario.duration_s}
        message = 'pass finished' if t >= self.scenario.duration_s else 'driving the pass'
        diagnostics.publish(self, self._diag_pub, msg_defs.FIELD_PASS_DIAGNOSTIC,
                            Health(OK, message, values), self.get_clock().now().to_msg())


def main(args=None):
    """Entry point of ``ros2 run sprayer_control field_pass``."""
    return run(FieldPassNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
