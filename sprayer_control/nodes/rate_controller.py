"""``rate_controller``: the application rate in l/ha on the flow GPC, as a ROS 2 node.

Subscribes the ground speed (``vehicle/twist`` or ``vehicle/odom``, parameter
``speed_source``; ``vehicle/fallback_twist`` with ``fallback_speed``), ``sections/state``,
``flow/measured``, ``flow/pressure``, ``rate/target``, with the feedforward on the valve's
sensor ``valve/position``, ``sections/plan`` (the section controller's switches ahead, for
the preview), and the console's ``tank/fill``, ``rate/bump`` and ``rate/manual``;
publishes ``flow/valve_command`` every ``sample_time_s``, ``console/counters`` and its
health on ``/diagnostics`` every second (the nozzle-window, off-rate, pressure-gate, speed,
pose and section messages, the tank, manual mode and blocked nozzles, and every refusal
counted by input and reason). A twist is used only from ``vehicle_frame_id``, an
odometry's pose only from ``map_frame_id`` to ``vehicle_frame_id`` (its ``header.frame_id``
and ``child_frame_id``). With ``pose_source`` gnss the pose is ``gnss/fix`` with
``gnss/heading`` or ``gnss/velocity`` (``heading_source``), in the field's local frame;
``vehicle/odom`` then gives no pose. The policy is the ROS-free
:class:`~sprayer_control.rate.supervisor.RateSupervisor` with its
:class:`~sprayer_control.rate.console.Console`; parameters:
:data:`~sprayer_control.rate.supervisor.RATE_LOOP_PARAMS`.
"""

import math

import msg_defs
from sprayer_control.common.conditioning import refusal_text
from sprayer_control.rate.console import M2_PER_HA
from sprayer_control.rate.section_control import SwitchPlan
from sprayer_control.rate.supervisor import RATE_LOOP_PARAMS, RateSupervisor
from sprayer_control.ros.failed_start import destroy_on_failed_start
from sprayer_control.ros import inputs
from sprayer_control.ros.controller_node import ControllerNode
from sprayer_control.ros.parameters import diagnostics_period_s
from sprayer_control.ros.runner import run


def switch_plan_of(msg):
    """The preview's :class:`~sprayer_control.rate.section_control.SwitchPlan` of a
    ``sections/plan`` message; ValueError when it is malformed."""
    return SwitchPlan(*msg_defs.section_plan(msg))


class RateControllerNode(ControllerNode):
    """The rate controller node; ``kwargs`` go to :class:`rclpy.node.Node`."""

    NODE_NAME = 'rate_controller'
    SPECS = RATE_LOOP_PARAMS
    SUPERVISOR = RateSupervisor
    DIAGNOSTIC = msg_defs.RATE_CONTROLLER_DIAGNOSTIC
    COMMAND = msg_defs.FLOW_VALVE_COMMAND

    @destroy_on_failed_start
    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        values = self._binding.values
        source = values['speed_source']
        if source == 'twist':
            self.subscribe(msg_defs.VEHICLE_TWIST, self._on_twist)
        self._pose_from_odometry = values['pose_source'] == 'odometry'
        if source == 'odometry' or (values['prescription_file'] and self._pose_from_odometry):
            self.subscribe(msg_defs.VEHICLE_ODOMETRY, self._on_odometry)
        if not self._pose_from_odometry:
            self.subscribe(msg_defs.GNSS_FIX, self._on_fix)
            if values['heading_source'] == 'dual_antenna':
                self.subscribe(msg_defs.GNSS_HEADING, self._on_heading)
            else:
                self.subscribe(msg_defs.GNSS_VELOCITY, self._on_gnss_velocity)
        if values['fallback_speed']:
            self.subscribe(msg_defs.FALLBACK_SPEED, self._on_fallback)
        self.subscribe(msg_defs.SECTION_STATES, self._on_sections)
        self.subscribe(msg_defs.FLOW_MEASURED, self._on_flow)
        self.subscribe(msg_defs.FLOW_PRESSURE, self._on_pressure)
        self.subscribe(msg_defs.RATE_TARGET, self._on_rate)
        self.subscribe(msg_defs.TANK_FILL, self._on_fill)
        self.subscribe(msg_defs.RATE_BUMP, self._on_bump)
        self.subscribe(msg_defs.RATE_MANUAL, self._on_manual)
        self.subscribe(msg_defs.SECTION_PLAN, self._on_section_plan)
        if values['feedforward'] and values['valve_position_source'] == 'sensor':
            self.subscribe(msg_defs.VALVE_POSITION, self._on_position)
        self._speed_from_odometry = source == 'odometry'
        self._counters_pub = msg_defs.publisher(self, msg_defs.CONSOLE_COUNTERS)
        self.create_timer(diagnostics_period_s(self), self._publish_counters)

    def _design(self):
        # The counters, bump and mode belong to the machine: a new design keeps them.
        old = self.supervisor.console if self.supervisor is not None else \
            getattr(self, '_console', None)
        super()._design()
        with self._lock:
            if old is not None:
                self.supervisor.console.take_over(old)
            self._console = self.supervisor.console

    @property
    def rejected_messages(self):
        """Inputs refused so far."""
        s = self.supervisor
        return s.flow.rejected_total() + sum(
            c.rejected_total() for c in (s.speed, s.fallback, s.sections, s.pressure, s.rates,
                                         s.poses) + ((s.gnss.fixes, s.gnss.headings)
                                                     if s.gnss is not None else ()))

    def _refused(self, conditioner, reason, value, source=None):
        if reason is not None:
            self._warn.warn(refusal_text(conditioner.rules, reason, value, source))

    def _on_twist(self, msg):
        v, frame = msg.twist.linear.x, msg.header.frame_id
        self._refused(self.supervisor.speed, self.supervisor.on_speed(
            self._now_ns(), msg_defs.stamp_ns(msg), v, frame_id=frame), v, frame)

    def _on_fallback(self, msg):
        v, frame = msg.twist.linear.x, msg.header.frame_id
        self._refused(self.supervisor.fallback, self.supervisor.on_speed(
            self._now_ns(), msg_defs.stamp_ns(msg), v, fallback=True, frame_id=frame), v, frame)

    def _on_odometry(self, msg):
        s, p = self.supervisor, msg.pose.pose
        frames = (msg.header.frame_id, msg.child_frame_id)
        pose = (p.position.x, p.position.y, msg_defs.yaw_of(p.orientation))
        if self._pose_from_odometry:
            self._refused(s.poses, s.on_pose(self._now_ns(), msg_defs.stamp_ns(msg), *pose,
                                             *frames), pose, frames)
        if self._speed_from_odometry:
            # The twist of an Odometry is in its child frame.
            v = msg.twist.twist.linear.x
            self._refused(s.speed, s.on_speed(self._now_ns(), msg_defs.stamp_ns(msg), v,
                                              frame_id=msg.child_frame_id), v, frames[1])

    def _on_fix(self, msg):
        s = self.supervisor
        fix = (msg.latitude, msg.longitude)
        reason = s.on_fix(self._now_ns(), msg_defs.stamp_ns(msg), msg.status.status, *fix,
                          tuple(msg.position_covariance), msg.position_covariance_type)
        # A jump is the boom pose's rule; every other refusal is the fix's.
        self._refused(s.poses if reason == 'rate' else s.gnss.fixes, reason, fix)

    def _on_heading(self, msg):
        # The quaternion's yaw is from true east, counter-clockwise: true north clockwise is
        # its complement.
        heading = math.pi / 2.0 - msg_defs.yaw_of(msg.quaternion)
        s = self.supervisor
        self._refused(s.gnss.headings, s.on_heading(self._now_ns(), msg_defs.stamp_ns(msg),
                                                    heading), heading)

    def _on_gnss_velocity(self, msg):
        v = (msg.twist.linear.x, msg.twist.linear.y)
        s = self.supervisor
        self._refused(s.gnss.headings, s.on_gnss_velocity(self._now_ns(),
                                                          msg_defs.stamp_ns(msg), *v), v)

    def _on_sections(self, msg):
        s = self.supervisor
        try:
            states = msg_defs.section_states(msg)
        except ValueError as exc:
            s.sections.refuse('malformed')
            self._warn.warn(f'ignored {msg_defs.SECTION_STATES.name}: {exc}')
            return
        self._refused(s.sections, s.on_sections(self._now_ns(), msg_defs.stamp_ns(msg), states),
                      states)

    def _on_flow(self, msg):
        s = self.supervisor
        inputs.offer_joint(msg_defs.FLOW_MEASURED, msg, 'velocity', self._now_ns(), s.on_flow,
                           s.flow.measurement.refuse, self._warn, scale=msg_defs.LPM_PER_M3S)

    def _on_position(self, msg):
        s = self.supervisor
        inputs.offer_joint(msg_defs.VALVE_POSITION, msg, 'position', self._now_ns(),
                           s.on_position, s.position.refuse, self._warn)

    def _on_pressure(self, msg):
        p = msg.fluid_pressure * msg_defs.BAR_PER_PA
        self._refused(self.supervisor.pressure, self.supervisor.on_pressure(
            self._now_ns(), msg_defs.stamp_ns(msg), p), p)

    def _on_rate(self, msg):
        rate = msg.data * msg_defs.LHA_PER_M
        self._refused(self.supervisor.rates, self.supervisor.on_target_rate(self._now_ns(), rate),
                      rate)

    def _on_fill(self, msg):
        try:
            self.supervisor.console.counters.fill(msg.data * 1e3)        # m^3 to l
        except ValueError as exc:
            self._warn.warn(f'ignored {msg_defs.TANK_FILL.name}: {exc}')

    def _on_bump(self, msg):
        self.supervisor.console.bump.command(msg.data)

    def _on_manual(self, msg):
        try:
            self.supervisor.console.manual.command(self._now_ns(), msg.data)
        except ValueError as exc:
            self._warn.warn(f'ignored {msg_defs.RATE_MANUAL.name}: {exc}')

    def _publish_counters(self):
        with self._lock:
            if self.supervisor is None:
                return
            v = self.supervisor.console.values()
        m3, m2 = 1e-3, M2_PER_HA              # m^3 per l, m^2 per ha
        tank = v['tank_l'] * m3 if not math.isnan(v['tank_l']) else math.nan
        self._counters_pub.publish(msg_defs.joint_states(
            msg_defs.CONSOLE_COUNTERS, self.get_clock().now().to_msg(),
            position=(tank, v['volume_applied_l'] * m3, v['area_sprayed_ha'] * m2,
                      v['area_left_ha'] * m2)))

    def _on_section_plan(self, msg):
        # The section controller's switches ahead, for the preview (section_control.py).
        try:
            plan = switch_plan_of(msg)
            self.supervisor.rate.layout.check_states(plan.states)
        except ValueError as exc:
            self._warn.warn(f'ignored {msg_defs.SECTION_PLAN.name}: {exc}')
            return
        self.supervisor.plan = plan

    def command(self, record, stamp):
        return msg_defs.joint_state(self.COMMAND, stamp, effort=record.duty_pct / 100.0)

    def hold(self, stamp):
        return msg_defs.joint_state(self.COMMAND, stamp, effort=0.0)      # the plunger holds


def main(args=None):
    """Entry point of ``ros2 run sprayer_control rate_controller``."""
    return run(RateControllerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
