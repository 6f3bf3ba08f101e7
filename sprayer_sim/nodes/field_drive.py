"""``field_drive``: the vehicle driving a whole field's plan as a ROS 2 node.

The field (``field_file``: ``demo`` or a boundary file the farm-file readers take, as
``sprayer-field-run --field``) is planned for the boom of the sprayer file ``sprayer``
(:func:`~sprayer_sim.scenarios.field_plan.plan_field`: headland laps, passes, turns) and
driven at ``speed_kmh`` (:class:`~sprayer_sim.scenarios.field_plan.FieldDrive`). Every
``period_s`` (the section controller's default period) it publishes the odometry on
``vehicle/odom`` (position, heading and forward speed, from ``map_frame_id`` to
``vehicle_frame_id``), stamped now; at the end of the path it stands (speed 0). With
``master_switch`` it is also the operator's master switch: on ``sections/override`` every
section off while the boom will be on a master-off piece (a transit across the field, a
headland lap's corner loop, a detour round an obstacle: ``MASTER_OFF_KINDS``) and
automatic elsewhere, sent at the start and on each change, for the section controller's
step after: ``period_s`` ahead, plus the ROS-free field run's look-ahead (its
:func:`~sprayer_sim.loops.field_run.master_off` with
:func:`~sprayer_sim.loops.field_run.spray_latencies_s`: the closing valves' latency for
off, the opening valves' and their lines' refill at ``rate_lha`` for on), off when all of
that step's period lies on the piece. The section
controller switches the sections from the pose; nothing here decides them otherwise. With
``guidance`` the path it drives is published once at the start on ``field/guidance``
(latched), the guidance line of a machine with autosteer.
"""


from rclpy.node import Node

import msg_defs
from sprayer_control.common.health import Health, OK
from sprayer_control.common.params import defaults, ParamSpec
from sprayer_control.rate.section_control import OVERLAP_PCT, SECTION_CONTROL_PARAMS, ValveModel
from sprayer_control.ros.failed_start import destroy_on_failed_start
from sprayer_control.ros import diagnostics
from sprayer_control.ros.parameters import declare_specs, diagnostics_period_s
from sprayer_control.ros.runner import run
from sprayer_sim.loops.field_run import master_off, spray_latencies_s
from sprayer_sim.plants.sprayer import load_sprayer
from sprayer_sim.scenarios.field_plan import FieldDrive, plan_for

FIELD_DRIVE_PARAMS = (
    ParamSpec('sprayer', 'seed_rig', 'Sprayer file whose boom the field is planned for: a '
              'shipped name (seed_rig, field_24m) or a YAML path.', read_only=True),
    ParamSpec('field_file', 'demo', "The field: 'demo' (the shipped one) or a boundary file "
              '(GeoJSON in local metres or WGS 84, shapefile, ISO-XML task data), as '
              'sprayer-field-run --field.', read_only=True),
    ParamSpec('speed_kmh', 12.0, 'Driving speed throughout, turns included [km/h].', lo=0.1,
              hi=60.0, read_only=True),
    ParamSpec('master_switch', True, 'Switch every section off on sections/override across '
              'the transits, the corner loops and the detours (automatic elsewhere).',
              read_only=True),
    ParamSpec('rate_lha', 200.0, 'The rate the master switch\'s look-ahead is taken at: an '
              'opening looked ahead by the section valves\' latency and the refill of their '
              'lines at the flow a nozzle passes at this rate and speed_kmh, as the section '
              'controller\'s [l/ha].', lo=1.0, hi=2000.0, read_only=True),
    ParamSpec('overlap_pct', OVERLAP_PCT, 'The section controller\'s overlap_pct the '
              'passes\' direction is chosen for (the plan that leaves the least overlap under '
              'its rule) [%].', lo=0.0, hi=100.0, read_only=True),
    ParamSpec('guidance', True, 'Publish the planned path on field/guidance (latched) at '
              'the start: the vehicle steers along it, as with autosteer.', read_only=True),
    ParamSpec('map_frame_id', 'map', 'The odometry\'s header.frame_id: the field\'s local '
              'frame.', read_only=True),
    ParamSpec('vehicle_frame_id', 'base_link', 'The odometry\'s child_frame_id: the vehicle '
              '(its twist is in this frame).', read_only=True),
    ParamSpec('period_s', defaults(SECTION_CONTROL_PARAMS)['sample_time_s'], 'Odometry and '
              'master switch period: the section controller\'s steps (its default '
              'sample_time_s) [s].', lo=1e-3, hi=10.0, read_only=True),
)


def field_drive(field_file, spec, speed_kmh, overlap_pct=OVERLAP_PCT):
    """The :class:`FieldDrive` over ``field_file`` ('demo' or a file) for the sprayer
    ``spec`` at ``speed_kmh`` [km/h], the passes' direction chosen for the sections'
    ``overlap_pct`` [%] (:func:`~sprayer_sim.scenarios.field_plan.plan_for`), and the
    field's boundary polygon [m] and prescription (or None) in the local frame the drive
    is in."""
    from sprayer_sim.demos.field_run import load_field
    boundary, prescription, _ = load_field(field_file)
    layout = spec.layout
    return (FieldDrive(plan_for(boundary, layout, overlap_pct), speed_kmh, layout.count),
            boundary, prescription)


class FieldDriveNode(Node):
    """The field-drive vehicle node; ``kwargs`` go to :class:`rclpy.node.Node`."""

    NODE_NAME = 'field_drive'

    @destroy_on_failed_start
    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        values = declare_specs(self, FIELD_DRIVE_PARAMS)
        spec = load_sprayer(values['sprayer'])
        self.drive, _, _ = field_drive(values['field_file'], spec, values['speed_kmh'],
                                       values['overlap_pct'])
        #: The master switch's look-ahead of an opening (True) and a closing (False) [s].
        self.lookahead_s = dict(zip((True, False), spray_latencies_s(
            spec, values['rate_lha'], values['speed_kmh'])))
        #: The valves as the master switch has them, switched a look-ahead after the
        #: section controller's step that carries each change; closed at the start, as the
        #: section controller's.
        self._valves = ValveModel((False,), self.lookahead_s[True], self.lookahead_s[False])
        self._master = values['master_switch']
        self._period_s = values['period_s']
        #: The master switch sent last: True on (automatic), False off, None not yet sent.
        self.master_on = None
        self._odom_pub = msg_defs.publisher(self, msg_defs.VEHICLE_ODOMETRY)
        self._override_pub = msg_defs.publisher(self, msg_defs.SECTION_OVERRIDE)
        self._diag_pub = msg_defs.publisher(self, msg_defs.DIAGNOSTICS)
        self.create_timer(self._period_s, self._on_timer)
        self.create_timer(diagnostics_period_s(self), self._publish_diagnostics)
        self._t_s = 0.0
        self._frames = (values['map_frame_id'], values['vehicle_frame_id'])
        if values['guidance']:
            self._guidance_pub = msg_defs.publisher(self, msg_defs.FIELD_GUIDANCE)
            self._guidance_pub.publish(msg_defs.guidance_path_msg(
                self.get_clock().now().to_msg(), self._frames[0], self.drive.path_xy))

    def _on_timer(self):
        now = self.get_clock().now()
        t = now.nanoseconds * 1e-9
        self._t_s = t
        d = self.drive
        if self._master:
            # For the section controller's next step (a period on), by the ROS-free field
            # run's rule: the valves close within a period's travel after a master-off piece
            # begins and open within one before it ends (the sprayed side), looked ahead by
            # the switch they make next (a pending one keeps its look-ahead, so the next
            # step does not undo it with a shorter one).
            step_s = t + self._period_s
            on = not master_off(d, step_s, self.lookahead_s, self._valves.switch(t)[0],
                                self._period_s)
            if on != self.master_on:
                self.master_on = on
                self._valves.command((on,), step_s)
                self._override_pub.publish(msg_defs.section_override_msg(
                    now.to_msg(), {None: None if on else False}))
        self._odom_pub.publish(msg_defs.odometry_msg(
            now.to_msg(), self._frames, *d.pose(t), d.v_m_s if t < d.duration_s else 0.0))

    def _publish_diagnostics(self):
        t, d = self._t_s, self.drive
        values = {'t_s': t, 'duration_s': d.duration_s, 'path_m': d.length_m,
                  'speed_kmh': d.speed if t < d.duration_s else 0.0,
                  'master_switch': {None: 'not sent', True: 'auto', False: 'off'}[
                      self.master_on]}
        message = 'field finished' if t >= d.duration_s else 'driving the field'
        diagnostics.publish(self, self._diag_pub, msg_defs.FIELD_DRIVE_DIAGNOSTIC,
                            Health(OK, message, values), self.get_clock().now().to_msg())


def main(args=None):
    """Entry point of ``ros2 run sprayer_control field_drive``."""
    return run(FieldDriveNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
