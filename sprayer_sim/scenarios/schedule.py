"""Scenarios: piecewise-constant setpoint schedules on an integer-nanosecond time base."""

from dataclasses import dataclass
import math

NS_PER_S = 1_000_000_000


def to_ns(t_s):
    """Seconds to integer nanoseconds (rounded), the time base of every schedule."""
    if not math.isfinite(t_s):
        raise ValueError(f'time must be finite, got {t_s}')
    return int(round(t_s * NS_PER_S))


@dataclass(frozen=True)
class Schedule:
    """A piecewise-constant signal: ``events`` is a sequence of (time [s], value); the value
    at t is that of the last event with time <= t (``initial`` before the first)."""

    events: tuple
    initial: float = 0.0

    def __post_init__(self):
        events = tuple((float(t), float(v)) for t, v in self.events)
        times = [t for t, _ in events]
        if times != sorted(times):
            raise ValueError(f'schedule events must be in time order, got times {times}')
        for t, v in events:
            if not (math.isfinite(t) and math.isfinite(v)):
                raise ValueError(f'schedule event ({t}, {v}) is not finite')
        object.__setattr__(self, 'events', events)

    def value_at(self, t_ns):
        """Value in effect at ``t_ns`` [ns]."""
        value = self.initial
        for t, v in self.events:
            if to_ns(t) <= t_ns:
                value = v
            else:
                break
        return value


#: Seed 000 Fig. 5: 15 l/min from t = 0, 20 l/min at t = 20 s, 15 l/min at t = 42 s.
SEED_FLOW_SETPOINT_LPM = Schedule(((0.0, 15.0), (20.0, 20.0), (42.0, 15.0)))
#: Length of the seed flow scenario [s].
SEED_FLOW_DURATION_S = 60.0
