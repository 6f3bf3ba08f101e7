"""``sim_clock``: the simulation's time source and scenario player.

Publishes ``/clock`` in steps of ``step_s``. Each lock-step topic (``lockstep_topics`` with
its period in ``lockstep_periods_s``) is awaited at every tick that is a multiple of its
period: the next tick is published only when a message stamped with it has arrived on every
topic due, so no control step is lost or doubled and the simulation runs
as fast as the graph computes (``real_time_factor`` 0) or paced to a multiple of wall
time. A topic that does not deliver within ``lockstep_timeout_s`` of wall time is counted
as missed and the clock moves on; the tick is re-published meanwhile every
``republish_s``, since rclpy's time source takes /clock best effort and a lost tick would
otherwise stall a node. Scenario events (``events_*``) are published on their
setpoint topics just before the first tick at or after their time. With no lock-step
topic nothing paces the clock but the wall: it runs at ``real_time_factor``, real time
for 0.

At ``duration_s`` the clock stops; with ``exit_when_done`` it also shuts its context down,
so the process exits 0 and a launch file can end on it.

The clock holds t = 0 until every lock-step topic has a publisher (and the subscriptions
``lockstep_subscribers`` asks for), then waits ``start_delay_s`` for discovery to settle:
it sees the graph from its own DDS participant, and a producer in another process may find
a consumer later. It runs on the steady clock itself.
"""

import math
import time

from builtin_interfaces.msg import Time
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from std_msgs.msg import Float64

import msg_defs
from sprayer_control.common.health import Health, OK, ThrottledWarning, WARN
from sprayer_control.common.params import ParamSpec
from sprayer_control.ros.failed_start import destroy_on_failed_start
from sprayer_control.ros import diagnostics
from sprayer_control.ros.parameters import declare_specs, diagnostics_period_s
from sprayer_control.ros.runner import run
from sprayer_sim.harness.lockstep import Barrier, Event, EventPlayer, LockstepSchedule, parse_pause
from sprayer_sim.scenarios.schedule import NS_PER_S, to_ns

#: Fast DDS's participant announcement period [s]: a participant that missed another's first
#: announcements (5 in 0.5 s) finds it at the next one, this much later.
DDS_ANNOUNCEMENT_PERIOD_S = 3.0
#: The clock's ``start_delay_s`` wherever its graph is separate processes (the launch files,
#: ``ros2 run``) [s]: longer than an announcement period, so a producer that missed a
#: consumer's first announcements has matched it by t > 0. An in-process harness checks the
#: matches themselves instead (``discovered``) and does not wait.
DISCOVERY_DELAY_S = DDS_ANNOUNCEMENT_PERIOD_S + 0.5

SIM_CLOCK_PARAMS = (
    ParamSpec('step_s', 0.01, 'Clock step [s]; every lock-step period is a multiple of it.',
              lo=1e-6, hi=60.0, read_only=True),
    ParamSpec('real_time_factor', 0.0,
              'Simulated seconds per wall second; 0 runs as fast as the lock-step allows '
              '(real time without lock-step topics).', lo=0.0, hi=1e6, read_only=True),
    ParamSpec('duration_s', 0.0, 'Stop the clock at this simulated time [s]; 0 runs forever.',
              lo=0.0, hi=1e9, read_only=True),
    ParamSpec('exit_when_done', False, 'At duration_s, end the process (exit code 0) instead '
              'of idling: the simulation launch files shut down on it.', read_only=True),
    ParamSpec('lockstep_topics', (), 'Stamped topics each tick waits for (msg_defs names).',
              read_only=True, array_of=str),
    ParamSpec('lockstep_periods_s', (), 'Publication period of each lock-step topic [s].',
              read_only=True),
    ParamSpec('lockstep_subscribers', (), 'Per lock-step topic, the subscriptions besides the '
              'clock\'s own it must have before t > 0 (empty: not awaited): a graph of '
              'separate processes starts once its consumers are connected, not only its '
              'producers.', read_only=True),
    ParamSpec('lockstep_pauses', (), 'topic@start-end: windows [s] in which a lock-step topic '
              'is not awaited (its producer is silenced by a fault).', read_only=True,
              array_of=str),
    ParamSpec('lockstep_timeout_s', 2.0,
              'Wall time a tick waits for its lock-step messages before moving on [s].',
              lo=1e-3, hi=3600.0, read_only=True),
    ParamSpec('republish_s', 0.1,
              'Wall time after which a tick still waiting is published again [s].',
              lo=1e-3, hi=3600.0, read_only=True),
    ParamSpec('start_delay_s', DISCOVERY_DELAY_S,
              'Wall time to wait after every lock-step publisher (and lockstep_subscribers) '
              'is seen, before t > 0 [s]: what the clock sees, a producer in another '
              'process may find only later (DDS discovery is per participant; a missed '
              'announcement comes again 3 s later). Not waited in an in-process harness.',
              lo=0.0, hi=3600.0, read_only=True),
    ParamSpec('events_time_s', (), 'Scenario event times [s].', read_only=True),
    ParamSpec('events_topic', (), 'Scenario event topics (std_msgs/Float64 setpoints).',
              read_only=True, array_of=str),
    ParamSpec('events_value', (), 'Scenario event values, in the topic\'s unit (SI).',
              read_only=True),
)


def _time_msg(t_ns):
    return Time(sec=t_ns // NS_PER_S, nanosec=t_ns % NS_PER_S)


class SimClockNode(Node):
    """The lock-step clock; ``kwargs`` go to :class:`rclpy.node.Node`.

    Attributes for an in-process harness: ``now_ns``, ``done``, ``ticks``, ``missed``,
    ``before_tick``: callables ``f(t_ns)`` called where the scenario events are published,
    just before each tick (and before t = 0), for events of other types; each must have its
    messages delivered when it returns; and ``discovered``: None, or ``f()`` true once the
    harness's graph is matched: then t > 0 starts as soon as it is true and every lock-step
    topic has a publisher, instead of ``start_delay_s`` after the publishers are seen.
    """

    NODE_NAME = 'sim_clock'

    @destroy_on_failed_start
    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        self._warn = ThrottledWarning(self.get_logger())
        if self.get_parameter('use_sim_time').value:
            raise ValueError('sim_clock is the time source: start it with use_sim_time false')
        v = declare_specs(self, SIM_CLOCK_PARAMS)
        topics, periods = v['lockstep_topics'], v['lockstep_periods_s']
        if len(topics) != len(periods):
            raise ValueError(f'lockstep_topics ({len(topics)}) and lockstep_periods_s '
                             f'({len(periods)}) must have the same length')
        subscribers = v['lockstep_subscribers']
        if subscribers and (len(subscribers) != len(topics) or
                            any(not (k >= 0 and k == int(k)) for k in subscribers)):
            raise ValueError(f'lockstep_subscribers must be empty or one whole number >= 0 per '
                             f'lock-step topic ({len(topics)}), got {list(subscribers)}')
        self._subscribers = dict(zip(topics, (int(k) for k in subscribers)))
        self._schedule = LockstepSchedule(v['step_s'], dict(zip(topics, periods)),
                                          [parse_pause(p) for p in v['lockstep_pauses']])
        n_ev = {len(v['events_time_s']), len(v['events_topic']), len(v['events_value'])}
        if len(n_ev) != 1:
            raise ValueError('events_time_s, events_topic and events_value must have the same '
                             'length')
        events = [Event(t, name, val) for t, name, val in
                  zip(v['events_time_s'], v['events_topic'], v['events_value'])]
        self._rtf = v['real_time_factor']
        if not topics and self._rtf == 0.0:
            # Nothing to wait for: "as fast as the lock step allows" would publish /clock as
            # fast as Python can, on a whole core, with the executor too busy to answer.
            self._rtf = 1.0
            self.get_logger().info('no lock-step topics: running at real time')
        self._exit_when_done = v['exit_when_done']
        self._duration_ns = to_ns(v['duration_s'])
        self._timeout_s = v['lockstep_timeout_s']
        self._republish_s = v['republish_s']
        self._start_delay_s = v['start_delay_s']

        self._clock_pub = msg_defs.publisher(self, msg_defs.CLOCK)
        self._event_pubs = {}
        for ev in events:
            topic = msg_defs.by_name(ev.topic)
            if topic.msg_type is not Float64:
                raise ValueError(f'event topic {ev.topic} is not a std_msgs/Float64 setpoint')
            if not math.isfinite(ev.value):
                raise ValueError(f'event value {ev.value} at {ev.t_s} s is not finite')
            if ev.topic not in self._event_pubs:
                self._event_pubs[ev.topic] = msg_defs.publisher(self, topic, ev.topic)
        self._events = EventPlayer(events)
        self.before_tick = []
        self.discovered = None
        self._lockstep = []
        for name in topics:
            topic = msg_defs.by_name(name)
            msg_defs.subscription(self, topic, lambda msg, n=name: self._on_lockstep(n, msg),
                                  name)
            self._lockstep.append(name)
        self._diag_pub = msg_defs.publisher(self, msg_defs.DIAGNOSTICS)

        self.now_ns = 0
        self.ticks = 0
        self.missed = 0
        self.done = False
        self._state = 'waiting'
        self._seen_all_wall = None
        self._barrier = Barrier()
        self._tick_wall = 0.0
        self._start_wall = None
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        # Paced runs need a fine pump; lock-step runs advance on the messages themselves and
        # the pump only watches timeouts.
        self._pump = self.create_timer(0.002 if self._rtf > 0.0 else 0.02, self._on_pump,
                                       clock=steady)
        self.create_timer(diagnostics_period_s(self), self._publish_diagnostics, clock=steady)
        self._publish_clock(0)

    def _publish_clock(self, t_ns):
        self._last_publish_wall = time.monotonic()
        self._clock_pub.publish(msg_defs.CLOCK.msg_type(clock=_time_msg(t_ns)))

    def _publish_events(self, t_ns):
        for ev in self._events.until(t_ns):
            pub = self._event_pubs[ev.topic]
            pub.publish(Float64(data=float(ev.value)))
            # Delivered before the tick that makes it effective.
            pub.wait_for_all_acked(Duration(seconds=1.0))
        for hook in self.before_tick:
            hook(t_ns)

    def _on_lockstep(self, name, msg):
        if self._barrier.offer(name, msg_defs.stamp_ns(msg)) and self._state == 'running' \
                and self._rtf == 0.0:
            self._advance()

    def _graph_ready(self):
        return all(self.count_publishers(name) > 0 for name in self._lockstep) and \
            all(self.count_subscribers(name) - 1 >= k for name, k in self._subscribers.items()) \
            and (self.discovered is None or self.discovered())

    def _on_pump(self):
        wall = time.monotonic()
        if self._state == 'waiting':
            if not self._graph_ready():
                self._seen_all_wall = None
                return
            if self._seen_all_wall is None:
                self._seen_all_wall = wall
            if self.discovered is None and wall - self._seen_all_wall < self._start_delay_s:
                return
            self._state = 'running'
            self._start_wall = wall
            self._publish_events(0)
            self._publish_clock(0)
            self._advance()
            return
        if self._state != 'running':
            return
        if not self._barrier.complete:
            if wall - self._tick_wall < self._timeout_s:
                if wall - self._last_publish_wall >= self._republish_s:
                    self._publish_clock(self.now_ns)
                return
            self.missed += len(self._barrier.pending)
            self._warn.warn(
                f't = {self.now_ns / 1e9:.3f} s: no message from {sorted(self._barrier.pending)} '
                f'within {self._timeout_s} s; moving on')
            self._barrier.arm(self.now_ns, ())
        if self._rtf > 0.0:
            next_wall = self._start_wall + (self.now_ns + self._schedule.step_ns) / 1e9 / self._rtf
            if wall < next_wall:
                return
        self._advance()

    def _advance(self):
        """Publish ticks until one has messages to wait for (at most 10000 per call)."""
        for _ in range(10000):
            if self._duration_ns and self.now_ns >= self._duration_ns:
                self._finish()
                return
            t_ns = self.now_ns + self._schedule.step_ns
            self._publish_events(t_ns)
            due = self._schedule.due(t_ns)
            self._barrier.arm(t_ns, due)
            self._tick_wall = time.monotonic()
            self.now_ns = t_ns
            self._publish_clock(t_ns)
            self.ticks += 1
            if due or self._rtf > 0.0:
                return

    def _finish(self):
        """The scenario is done: stop the clock (and with ``exit_when_done`` the node)."""
        self._state = 'done'
        self.done = True
        # Not cancel(): called from a lock-step message's callback, it raced the executor's
        # other thread, which may already hold the pump as ready and then fails on it ("timer
        # is canceled", raised out of the spin). A slow pump that returns at once is safe.
        self._pump.timer_period_ns = NS_PER_S
        self._publish_diagnostics()                  # the final counts, before any exit
        if self._exit_when_done:
            self.get_logger().info(f'scenario done at t = {self.now_ns / 1e9:.3f} s: exiting')
            self.context.try_shutdown()

    def _publish_diagnostics(self):
        level, message = OK, self._state
        if self._state == 'waiting':
            level = WARN
            missing = [n for n in self._lockstep if self.count_publishers(n) == 0]
            message = f'waiting for publishers on {missing}' if missing else 'starting'
        elif self.missed:
            level, message = WARN, f'{self.missed} lock-step messages missed'
        wall = time.monotonic() - self._start_wall if self._start_wall else 0.0
        values = {'sim_time_s': self.now_ns / 1e9, 'ticks': self.ticks, 'missed': self.missed,
                  'real_time_factor_achieved': (self.now_ns / 1e9 / wall) if wall > 0 else 0.0}
        diagnostics.publish(self, self._diag_pub, msg_defs.SIM_CLOCK_DIAGNOSTIC,
                            Health(level, message, values), _time_msg(self.now_ns))


def main(args=None):
    """Entry point of ``ros2 run sprayer_control sim_clock``."""
    return run(SimClockNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
