"""The skeleton every controller node shares: parameters, supervisor, command, health."""

from rclpy.node import Node

import msg_defs
from sprayer_control.common.health import ThrottledWarning
from sprayer_control.ros import diagnostics
from sprayer_control.ros.parameters import declare_specs, ParamBinding


class ControllerNode(Node):
    """A node that runs a ROS-free supervisor on a timer.

    A subclass names its parameter specs (``SPECS``), its supervisor class (``SUPERVISOR``:
    ``prepare``, ``apply``, ``control(t_ns)``, ``health(t_ns)``), its diagnostic status
    (``DIAGNOSTIC``, from msg_defs) and its command topic (``COMMAND``), subscribes its
    inputs and turns a StepRecord into the command message (:meth:`command`).
    """

    SPECS = ()
    SUPERVISOR = None
    DIAGNOSTIC = None
    COMMAND = None

    def __init__(self, name, **kwargs):
        super().__init__(name, **kwargs)
        self._warn = ThrottledWarning(self.get_logger())
        values = declare_specs(self, self.SPECS)
        self.supervisor = self.SUPERVISOR(values, self.get_clock().now().nanoseconds)
        self.controller = self.supervisor.controller
        self._binding = ParamBinding(self, self.SPECS, values, self.SUPERVISOR.prepare,
                                     self.supervisor.apply)
        #: Callables called with a StepRecord after every control instant.
        self.step_observers = []
        self._command_pub = msg_defs.publisher(self, self.COMMAND)
        self._diag_pub = msg_defs.publisher(self, msg_defs.DIAGNOSTICS)
        self.create_timer(values['sample_time_s'], self._on_timer)
        self.create_timer(1.0, self._publish_diagnostics)

    def _now_ns(self):
        return self.get_clock().now().nanoseconds

    def command(self, record, stamp):
        """The command message of ``record`` (a StepRecord), stamped ``stamp``."""
        raise NotImplementedError

    def _on_timer(self):
        now = self.get_clock().now()
        record = self.supervisor.control(now.nanoseconds)
        self._command_pub.publish(self.command(record, now.to_msg()))
        for observer in self.step_observers:
            observer(record)

    def _publish_diagnostics(self):
        now = self.get_clock().now()
        diagnostics.publish(self, self._diag_pub, self.DIAGNOSTIC,
                            self.supervisor.health(now.nanoseconds), now.to_msg())
