"""Lock-step simulated time: which messages each tick waits for, and the scenario events.

ROS-free. Time is integer nanoseconds. A lock-step topic with period p is *due* at every
tick t > 0 that is a multiple of p; the clock does not publish the next tick until every
topic due at t has delivered a message since the tick was published (or a wall-clock
timeout expires). Messages are counted, not matched by stamp: a sensor publishes at t a
reading stamped with its earlier acquisition time.
"""

from dataclasses import dataclass

from sprayer_sim.scenario import to_ns


class LockstepSchedule:
    """Ticks of ``step_s`` and the lock-step topics ``periods_s`` ({name: period [s]}).

    Every period must be a whole multiple of the step.
    """

    def __init__(self, step_s, periods_s):
        self.step_ns = to_ns(step_s)
        if self.step_ns <= 0:
            raise ValueError(f'step_s must be > 0, got {step_s}')
        self.periods_ns = {}
        for name, period in periods_s.items():
            p = to_ns(period)
            if p <= 0 or p % self.step_ns:
                raise ValueError(f'lock-step period of {name} ({period} s) must be a positive '
                                 f'multiple of the clock step ({step_s} s)')
            self.periods_ns[name] = p

    def due(self, t_ns):
        """Names of the topics that publish at tick ``t_ns``."""
        if t_ns <= 0:
            return set()
        return {n for n, p in self.periods_ns.items() if t_ns % p == 0}


class Barrier:
    """The messages the current tick still waits for."""

    def __init__(self):
        self.t_ns = 0
        self.pending = set()

    def arm(self, t_ns, names):
        self.t_ns = t_ns
        self.pending = set(names)

    def offer(self, name):
        """Count a message on ``name``; return True when it completes the barrier."""
        if name in self.pending:
            self.pending.discard(name)
            return not self.pending
        return False

    @property
    def complete(self):
        return not self.pending


@dataclass(frozen=True)
class Event:
    """At ``t_s``, publish ``value`` on the setpoint topic ``topic``."""

    t_s: float
    topic: str
    value: float


class EventPlayer:
    """Releases scenario events in time order: :meth:`until` gives those with t <= t_ns."""

    def __init__(self, events):
        self._events = sorted(events, key=lambda e: e.t_s)
        self._next = 0

    def until(self, t_ns):
        out = []
        while self._next < len(self._events) and to_ns(self._events[self._next].t_s) <= t_ns:
            out.append(self._events[self._next])
            self._next += 1
        return out
