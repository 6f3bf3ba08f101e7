"""The skeleton every controller node shares: parameters, supervisor, command, health.

The control timer has its own callback group: under :func:`~sprayer_control.ros.runner.run`
(a two-thread executor) it keeps stepping the running controller while a parameter update
designs and measures a new one; a lock makes the switch, and every input, atomic.
"""

import threading
import time

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

import msg_defs
from sprayer_control.common.clock import ClockWatch
from sprayer_control.common.health import Health, ThrottledWarning, WARN
from sprayer_control.ros import diagnostics
from sprayer_control.ros.parameters import declare_specs, ParamBinding

#: Wall time without a control step before the node reports its clock on wall time [s].
CLOCK_SILENCE_S = 2.0


class ControllerNode(Node):
    """A node that runs a ROS-free supervisor on a timer.

    A subclass names its parameter specs (``SPECS``), its supervisor class (``SUPERVISOR``:
    ``prepare``, ``apply``, ``control(t_ns)``, ``health(t_ns)``), its diagnostic status
    (``DIAGNOSTIC``, from msg_defs) and its command topic (``COMMAND``), subscribes its
    inputs with :meth:`subscribe` and turns a StepRecord into the command message
    (:meth:`command`).
    """

    SPECS = ()
    SUPERVISOR = None
    DIAGNOSTIC = None
    COMMAND = None

    def __init__(self, name, **kwargs):
        super().__init__(name, **kwargs)
        self._warn = ThrottledWarning(self.get_logger())
        self._lock = threading.Lock()
        values = declare_specs(self, self.SPECS)
        self.supervisor = self.SUPERVISOR(values, self.get_clock().now().nanoseconds)
        self.controller = self.supervisor.controller
        self._binding = ParamBinding(self, self.SPECS, values, self.SUPERVISOR.prepare,
                                     self._apply)
        #: Callables called with a StepRecord after every control instant.
        self.step_observers = []
        self.clock_watch = ClockWatch(values['sample_time_s'])
        #: Callback errors the executor caught (e.g. a negative /clock), and the last one.
        self.callback_errors = 0
        self.last_callback_error = None
        self._last_step_wall = time.monotonic()
        self._command_pub = msg_defs.publisher(self, self.COMMAND)
        self._diag_pub = msg_defs.publisher(self, msg_defs.DIAGNOSTICS)
        self.create_timer(values['sample_time_s'], self._on_timer,
                          callback_group=MutuallyExclusiveCallbackGroup())
        self.create_timer(1.0, self._publish_diagnostics)
        self._wall = Clock(clock_type=ClockType.SYSTEM_TIME)
        self.create_timer(1.0, self._watch_clock, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def subscribe(self, topic, callback):
        """Subscribe ``topic`` (msg_defs) with ``callback`` run under the node's lock."""
        def locked(msg):
            with self._lock:
                callback(msg)
        return msg_defs.subscription(self, topic, locked)

    def _apply(self, parts):
        with self._lock:
            self.supervisor.apply(parts)

    def _now_ns(self):
        return self.get_clock().now().nanoseconds

    def command(self, record, stamp):
        """The command message of ``record`` (a StepRecord), stamped ``stamp``."""
        raise NotImplementedError

    def on_callback_error(self, exc):
        """Count an error a callback raised and the executor caught; the node goes on."""
        self.callback_errors += 1
        self.last_callback_error = str(exc)
        self._warn.warn(f'a callback failed and was skipped: {exc}')

    def _on_timer(self):
        now = self.get_clock().now()
        jump = self.clock_watch.tick(now.nanoseconds)
        if jump:
            self._warn.warn(jump)
        with self._lock:
            record = self.supervisor.control(now.nanoseconds)
        self._last_step_wall = time.monotonic()
        self._command_pub.publish(self.command(record, now.to_msg()))
        for observer in self.step_observers:
            observer(record)

    def _health(self, t_ns):
        with self._lock:
            health = self.supervisor.health(t_ns)
        health.values.update(self.clock_watch.counts())
        health.values['callback_errors'] = self.callback_errors
        problem = self.clock_watch.last_event or self.last_callback_error
        if problem and health.level < WARN:
            health.level, health.message = WARN, problem
        self.clock_watch.last_event = self.last_callback_error = None
        return health

    def _publish_diagnostics(self):
        now = self.get_clock().now()
        diagnostics.publish(self, self._diag_pub, self.DIAGNOSTIC, self._health(now.nanoseconds),
                            now.to_msg())

    def _watch_clock(self):
        """On wall time: with no control step for a while, say why (the ROS-time timers that
        publish the health do not run either)."""
        silent_s = time.monotonic() - self._last_step_wall
        if silent_s < CLOCK_SILENCE_S:
            return
        t_ns = self._now_ns()
        if self.get_parameter('use_sim_time').value:
            message = ('waiting for /clock: use_sim_time is true and no simulated time has '
                       'come' if t_ns == 0 else
                       f'simulated time stands at {t_ns * 1e-9:.3f} s: no /clock for '
                       f'{silent_s:.0f} s of wall time')
        else:
            message = f'no control step for {silent_s:.0f} s of wall time'
        self._warn.warn(message)
        health = Health(WARN, message, {'wall_s_without_step': silent_s, 'ros_time_ns': t_ns})
        diagnostics.publish(self, self._diag_pub, self.DIAGNOSTIC, health,
                            self._wall.now().to_msg())
