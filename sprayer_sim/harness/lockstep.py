"""Lock-step simulated time: which messages each tick waits for, and the scenario events.

ROS-free. Time is integer nanoseconds. A lock-step topic with period p is *due* at every
tick t > 0 that is a multiple of p; the clock does not publish the next tick until every
topic due at t has delivered a message stamped t or later (or a wall-clock timeout
expires). Matching the stamp, not just counting, keeps a burst of messages from an earlier
tick from completing a later one; so every lock-step producer stamps what it publishes
with the tick it publishes at.
"""

from dataclasses import dataclass

from sprayer_sim.scenarios.schedule import to_ns


class LockstepSchedule:
    """Ticks of ``step_s`` and the lock-step topics ``periods_s`` ({name: period [s]}).

    Every period must be a whole multiple of the step. ``pauses`` lists (name, start_s,
    end_s): windows in which a topic is not awaited because the scenario silences its
    producer (an injected 'stale' fault).
    """

    def __init__(self, step_s, periods_s, pauses=()):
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
        self.pauses_ns = [(n, to_ns(a), to_ns(b)) for n, a, b in pauses]

    def due(self, t_ns):
        """Names of the topics that publish at tick ``t_ns``."""
        if t_ns <= 0:
            return set()
        return {n for n, p in self.periods_ns.items() if t_ns % p == 0 and
                not any(n == name and a <= t_ns < b for name, a, b in self.pauses_ns)}


def parse_pause(text):
    """``topic@start-end`` -> (topic, start_s, end_s)."""
    try:
        name, window = text.rsplit('@', 1)
        start, end = (float(v) for v in window.split('-'))
    except ValueError:
        raise ValueError(f'lock-step pause {text!r}: expected topic@start-end')
    return name, start, end


class Barrier:
    """The messages the current tick still waits for."""

    def __init__(self):
        self.t_ns = 0
        self.pending = set()

    def arm(self, t_ns, names):
        self.t_ns = t_ns
        self.pending = set(names)

    def offer(self, name, stamp_ns):
        """Count a message on ``name`` stamped ``stamp_ns``; return True when it completes the
        barrier."""
        if name in self.pending and stamp_ns >= self.t_ns:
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
