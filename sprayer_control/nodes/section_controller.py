"""``section_controller``: automatic section control from the pose, the boundary and the coverage.

Subscribes ``vehicle/odom`` (pose from ``map_frame_id`` to ``vehicle_frame_id`` and forward
speed), ``sections/override`` (the operator's on / off / automatic, per section or for
all) and, if anyone publishes it, ``field/guidance`` (the planned path the vehicle follows:
the strips ahead are read along it while the vehicle is on it); publishes
``sections/state`` (the valve commands, each switch issued its valve's latency ahead) and
``sections/plan`` (the switches ahead, for the rate controller's preview) every
``sample_time_s``, and its health on ``/diagnostics``. The coverage map is restored
from ``coverage_file`` at start-up and saved there periodically and when the node stops.
Deactivated or shut down, it commands every section closed once. The policy is the ROS-free
:class:`~sprayer_control.rate.section_control.SectionSupervisor`; parameters:
:data:`~sprayer_control.rate.section_control.SECTION_CONTROL_PARAMS`.
"""

import msg_defs
from sprayer_control.common.conditioning import refusal_text
from sprayer_control.rate.section_control import SECTION_CONTROL_PARAMS, SectionSupervisor
from sprayer_control.ros.failed_start import destroy_on_failed_start
from sprayer_control.ros.controller_node import ControllerNode
from sprayer_control.ros.runner import run


def plan_message(step):
    """The ``sections/plan`` message of a :class:`~sprayer_control.rate.section_control.
    SectionStep`."""
    plan = step.plan
    return msg_defs.section_plan_msg(plan.t0_s, plan.states, plan.switches)


class SectionControllerNode(ControllerNode):
    """The section controller node; ``kwargs`` go to :class:`rclpy.node.Node`."""

    NODE_NAME = 'section_controller'
    SPECS = SECTION_CONTROL_PARAMS
    SUPERVISOR = SectionSupervisor
    DIAGNOSTIC = msg_defs.SECTION_CONTROLLER_DIAGNOSTIC
    COMMAND = msg_defs.SECTION_STATES

    @destroy_on_failed_start
    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        self.subscribe(msg_defs.VEHICLE_ODOMETRY, self._on_odometry)
        self.subscribe(msg_defs.SECTION_OVERRIDE, self._on_override)
        self.subscribe(msg_defs.FIELD_GUIDANCE, self._on_guidance)
        self._plan_pub = msg_defs.publisher(self, msg_defs.SECTION_PLAN)
        self.step_observers.append(self._publish_plan)

    @property
    def rejected_messages(self):
        """Inputs refused so far."""
        return self.supervisor.poses.rejected_total() + self.supervisor.speed.rejected_total()

    def _on_odometry(self, msg):
        s, p = self.supervisor, msg.pose.pose
        frames = (msg.header.frame_id, msg.child_frame_id)
        pose = (p.position.x, p.position.y, msg_defs.yaw_of(p.orientation))
        v = msg.twist.twist.linear.x
        pose_reason, speed_reason = s.on_odometry(self._now_ns(), msg_defs.stamp_ns(msg), *pose,
                                                  v, *frames)
        for conditioner, reason, value, source in ((s.poses, pose_reason, pose, frames),
                                                   (s.speed, speed_reason, v, frames[1])):
            if reason is not None:
                self._warn.warn(refusal_text(conditioner.rules, reason, value, source))

    def _on_override(self, msg):
        try:
            overrides = msg_defs.section_overrides(msg, self.supervisor.controller.layout.count)
        except ValueError as exc:
            self._warn.warn(f'ignored {msg_defs.SECTION_OVERRIDE.name}: {exc}')
            return
        self.supervisor.on_override(overrides)

    def _on_guidance(self, msg):
        reason = self.supervisor.on_guidance(*msg_defs.guidance_points(msg))
        if reason is not None:
            self._warn.warn(f'ignored {msg_defs.FIELD_GUIDANCE.name}: {reason}')

    def _publish_plan(self, step):
        self._plan_pub.publish(plan_message(step))

    def command(self, record, stamp):
        return msg_defs.section_states_msg(stamp, record.states)

    def hold(self, stamp):
        # Not controlled any more: every section closed (the operator's switches take over).
        count = self.supervisor.controller.layout.count
        return msg_defs.section_states_msg(stamp, (False,) * count)


def main(args=None):
    """Entry point of ``ros2 run sprayer_control section_controller``."""
    return run(SectionControllerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
