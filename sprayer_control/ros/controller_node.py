"""The skeleton every controller node shares: a managed (lifecycle) node with parameters,
supervisor, command and health.

Lifecycle: *configure* validates the parameters and designs (builds the supervisor);
*activate* starts commanding; *deactivate* sends the hold command once (flow valve duty 0:
the plunger holds; boom servo-valve 0 V: the cylinder holds) and the command publisher goes
quiet, so that another node (a manual override) can drive the valve and the actuator's own
watchdog holds it otherwise; the controller restarts bumplessly on the next activation;
*cleanup* drops the design; *shutdown* holds as deactivate does and ends the executable.
A request for a transition the current state does not have is refused, logged and counted,
and the node runs on. Every transition is on ``/diagnostics``. With ``autostart`` (the
default) the node configures and activates itself at start-up, as ``ros2 run`` and the
launch files expect; without it, it waits for the operator's transitions
(``ros2 lifecycle set``).

The control timer has its own callback group: under :func:`~sprayer_control.ros.runner.run`
(a two-thread executor) it keeps stepping the running controller while a parameter update
designs and measures a new one; a lock makes the switch, and every input, atomic.
"""

from collections import deque
import threading
import time

from rclpy._rclpy_pybind11 import RCLError
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.qos import DurabilityPolicy

import msg_defs
from sprayer_control.common.clock import ClockWatch
from sprayer_control.common.health import Health, ThrottledWarning, WARN
from sprayer_control.common.params import LIFECYCLE_PARAMS
from sprayer_control.ros.failed_start import destroy_on_failed_start
from sprayer_control.ros import diagnostics
from sprayer_control.ros.parameters import declare_specs, diagnostics_period_s, ParamBinding

#: Wall time without a control step before the node reports its clock on wall time [s].
CLOCK_SILENCE_S = 2.0
#: The last messages of each latched topic (transient local) a node keeps, to hand a
#: supervisor designed again after a cleanup in their order (their publishers send once).
LATCHED_KEPT = 8


class ControllerNode(LifecycleNode):
    """A managed node that runs a ROS-free supervisor on a timer.

    A subclass names its parameter specs (``SPECS``), its supervisor class (``SUPERVISOR``:
    ``prepare``, ``apply``, ``control(t_ns)``, ``health(t_ns)``, ``release()``), its
    diagnostic status (``DIAGNOSTIC``, from msg_defs) and its command topic (``COMMAND``),
    subscribes its inputs with :meth:`subscribe` and turns a StepRecord into the command
    message (:meth:`command`) and a stamp into the hold command (:meth:`hold`).
    """

    SPECS = ()
    SUPERVISOR = None
    DIAGNOSTIC = None
    COMMAND = None

    @classmethod
    def declared_params(cls):
        """Every parameter the node declares: its controller's and the lifecycle's."""
        return tuple(cls.SPECS) + LIFECYCLE_PARAMS

    @destroy_on_failed_start
    def __init__(self, name, **kwargs):
        super().__init__(name, **kwargs)
        self._warn = ThrottledWarning(self.get_logger())
        self._lock = threading.Lock()
        values = declare_specs(self, self.declared_params())
        autostart = values.pop('autostart')
        self.supervisor = self.controller = None
        self._waiting = {}
        self._latched = {}          # each latched topic's last messages: (callback, msg)
        self._binding = ParamBinding(self, self.SPECS, values, self.SUPERVISOR.prepare,
                                     self._apply)
        #: Callables called with a StepRecord after every control instant.
        self.step_observers = []
        self.clock_watch = ClockWatch(values['sample_time_s'])
        #: Callback errors the executor caught (e.g. a negative /clock), and the last one.
        self.callback_errors = 0
        self.last_callback_error = None
        #: The lifecycle state ('unconfigured', 'inactive', 'active', 'finalized') and its last
        #: change.
        self.lifecycle_state = 'unconfigured'
        self.last_transition = None
        #: Lifecycle requests refused: transitions the state they came in did not have.
        self.refused_transitions = 0
        #: True once the node is shut down (finalized): its executable ends (runner.spin).
        self.finished = False
        self._last_step_wall = time.monotonic()
        self._command_pub = msg_defs.lifecycle_publisher(self, self.COMMAND)
        self._diag_pub = msg_defs.publisher(self, msg_defs.DIAGNOSTICS)
        self.create_timer(values['sample_time_s'], self._on_timer,
                          callback_group=MutuallyExclusiveCallbackGroup())
        period_s = diagnostics_period_s(self)
        self.create_timer(period_s, self._publish_diagnostics)
        self._wall = Clock(clock_type=ClockType.SYSTEM_TIME)
        self.create_timer(period_s, self._watch_clock,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        # rclpy answers a ChangeState by id for a transition the current state does not have
        # with an RCLError out of the executor, which ends the node: checked here first.
        self._change_state = self._service_change_state.callback
        self._service_change_state.callback = self._on_change_state
        if autostart:
            self._design()           # a bad parameter stops the start-up, with the reason
            self.trigger_configure()
            self.trigger_activate()

    def destroy_node(self):
        """Destroy the node and its lifecycle state machine.

        rclpy's LifecycleNode (Jazzy) leaves its state machine, which holds the node's
        handle, to the garbage collector: the node stays in the graph after
        ``destroy_node`` and is finalised whenever the collector runs, most often after the
        context's shutdown, where Fast DDS can hang for ever destroying the participant."""
        super().destroy_node()
        if hasattr(self, '_state_machine'):          # not when LifecycleNode's start failed
            self._state_machine.destroy_when_not_in_use()

    # --- lifecycle ---------------------------------------------------------------------

    def _design(self):
        with self._lock:
            self.supervisor = self.SUPERVISOR(self._binding.values,
                                              self.get_clock().now().nanoseconds)
            self.controller = self.supervisor.controller
            # The latched topics' last messages in their order (a supervisor designed
            # again after a cleanup: their publishers do not send them again; one refused
            # leaves the one before in force), then what has waited.
            for kept in self._latched.values():
                for callback, msg in kept:
                    callback(msg)
            waiting, self._waiting = self._waiting, {}
            for callback, msg in waiting.values():
                callback(msg)

    def _transition(self, label, state):
        self.lifecycle_state, self.last_transition = state, label
        self.get_logger().info(f'{label}: {state}')
        self._publish_diagnostics()
        return TransitionCallbackReturn.SUCCESS

    def _on_change_state(self, request, response):
        """The ChangeState service: a transition, by id or by label, that the current state
        does not have is refused (success false), logged and counted."""
        transition = request.transition
        state = self._state_machine.current_state[1]
        available = {t[0]: t[1] for t in self._state_machine.available_transitions}
        if (transition.label in available.values() if transition.label
                else transition.id in available):
            try:
                return self._change_state(request, response)
            except RCLError as exc:
                reason = f'failed in {state}: {exc}'
        else:
            reason = (f'not a transition of {state} (it has: ' + ', '.join(
                f'{label} [{i}]' for i, label in sorted(available.items())) + ')')
        what = repr(transition.label) if transition.label else f'id {transition.id}'
        self.refused_transitions += 1
        self.last_transition = f'refused {what}: {reason}'
        self.get_logger().warning(f'lifecycle request {what} refused: {reason}')
        self._publish_diagnostics()
        response.success = False
        return response

    def on_configure(self, state):
        if self.supervisor is None:
            try:
                self._design()
            except ValueError as exc:
                self.get_logger().error(f'configure failed: {exc}')
                self.last_transition = f'configure failed: {exc}'
                return TransitionCallbackReturn.FAILURE
        return self._transition('configured', 'inactive')

    def on_activate(self, state):
        with self._lock:
            super().on_activate(state)                     # the command publisher publishes
            self.lifecycle_state = 'active'
        return self._transition('activated', 'active')

    def _hold_and_quiet(self, state):
        """The hold command once, then the command publisher goes quiet (under the lock:
        no control step's command can follow the hold)."""
        if self.lifecycle_state == 'active':
            self.supervisor.release()
            self._command_pub.publish(self.hold(self.get_clock().now().to_msg()))
        self._command_pub.on_deactivate(state)

    def on_deactivate(self, state):
        with self._lock:
            self._hold_and_quiet(state)
            self.lifecycle_state = 'inactive'
        return self._transition('deactivated: held, not commanding', 'inactive')

    def on_cleanup(self, state):
        with self._lock:
            self.supervisor = self.controller = None
        return self._transition('cleaned up', 'unconfigured')

    def on_shutdown(self, state):
        with self._lock:
            self._hold_and_quiet(state)
            self.lifecycle_state = 'finalized'
        # Finished once this callback's group is free again: a ChangeState request that
        # shuts the node down has its answer sent before the executable ends.
        self._finish_timer = self.create_timer(0.0, self._finish,
                                               clock=Clock(clock_type=ClockType.STEADY_TIME))
        return self._transition(f'shut down from {state.label}', 'finalized')

    def _finish(self):
        self._finish_timer.cancel()
        self.finished = True

    def on_error(self, state):
        """A transition's callback raised (rclpy swallows the error): back to unconfigured,
        quiet, without a design."""
        with self._lock:
            self._command_pub.on_deactivate(state)
            self.supervisor = self.controller = None
        self.get_logger().error(f'a transition from {state.label} failed: unconfigured')
        return self._transition(f'error from {state.label}', 'unconfigured')

    # --- inputs, steps, health -------------------------------------------------------

    def subscribe(self, topic, callback, name=None):
        """Subscribe ``topic`` (msg_defs; ``name``: under another namespace, as
        :func:`msg_defs.subscription`) with ``callback`` run under the node's lock. Before
        the node is configured the newest message of each topic is kept and handed over
        when it is (a setpoint sent to a waiting controller is not lost); a latched
        topic's last :data:`LATCHED_KEPT` are handed, in order, to every supervisor
        designed."""
        key = name or topic.name
        latched = topic.qos.durability == DurabilityPolicy.TRANSIENT_LOCAL

        def locked(msg):
            with self._lock:
                if latched:             # sent once: a supervisor designed again needs it
                    self._latched.setdefault(key, deque(maxlen=LATCHED_KEPT)).append(
                        (callback, msg))
                if self.supervisor is None and not latched:
                    self._waiting[key] = (callback, msg)
                elif self.supervisor is not None:
                    callback(msg)
        return msg_defs.subscription(self, topic, locked, name)

    def _apply(self, parts):
        with self._lock:
            if self.supervisor is not None:
                self.supervisor.apply(parts)

    def _now_ns(self):
        return self.get_clock().now().nanoseconds

    def command(self, record, stamp):
        """The command message of ``record`` (a StepRecord), stamped ``stamp``."""
        raise NotImplementedError

    def hold(self, stamp):
        """The safe hold command, stamped ``stamp`` (sent once, at deactivate and
        shutdown)."""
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
            record = None
            if self.lifecycle_state == 'active':
                record = self.supervisor.control(now.nanoseconds)
                self._command_pub.publish(self.command(record, now.to_msg()))
        self._last_step_wall = time.monotonic()
        if record is not None:
            for observer in self.step_observers:
                observer(record)

    def _health(self, t_ns):
        with self._lock:
            if self.lifecycle_state == 'active':
                health = self.supervisor.health(t_ns)
            else:
                health = Health(WARN, f'{self.lifecycle_state}: not controlling, not '
                                      f'commanding (lifecycle)', {})
        health.values.update(self.clock_watch.counts())
        health.values.update(callback_errors=self.callback_errors,
                             lifecycle_state=self.lifecycle_state,
                             refused_transitions=self.refused_transitions,
                             last_transition=self.last_transition or '')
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
