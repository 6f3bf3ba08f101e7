"""Input conditioning: one ROS-free mechanism for every measured quantity.

A :class:`Conditioner` holds the rules of one quantity (:class:`SignalRules`): where it must
come from, its plausible range, its largest credible rate of change, how far in the future a
stamp may be and when a sample is stale. Every reading is offered to it with the instant it
arrives; it is kept only when it passes every rule, and each rejection is counted by reason
(:data:`REASONS`). A controller reads the conditioner, never the raw stream, so a rejected
reading never reaches a controller's memory. The nodes and the ROS-free loops offer their
readings to the same objects.

Timing rule (the ``msg_defs`` contract): at instant t a consumer uses the newest accepted
sample stamped strictly before t (:meth:`Conditioner.latest`). On a machine that is the
latest reading; on simulated time it makes the graph deterministic, a sample published at
the same instant being used at the next one.

Order rule: a reading stamped before the newest accepted sample, or already older than the
quantity's staleness limit when it arrives, is refused (a bag replayed into a live graph, a
second publisher, a lagging bridge): the samples are kept in stamp order, so an old reading
can never push a newer one out of the window. A reading of the same stamp as the newest
replaces it (a repeated message does not fill the window). When the clock the readings
arrive on goes back (a simulation restarted), the samples kept belong to the old time line
and are dropped.

Rate rule: a reading is compared with the newest accepted sample; it is refused when it
differs by more than ``max_rate_per_s`` times the time between their stamps. A true jump
(a ditch edge under the boom) is therefore accepted once enough time has passed since the
last accepted sample, after ``|jump| / max_rate_per_s`` seconds at most, and a lone spike is
never accepted.
"""

from collections import deque
from dataclasses import dataclass
import math

#: Why a reading was refused.
REASONS = {
    'malformed': 'the message does not carry the value (no such entry or field)',
    'wrong_source': 'not from the expected source (frame id, joint, radiation type)',
    'not_finite': 'NaN or infinite',
    'too_close': 'REP 117 -Inf: closer than the sensor can measure',
    'no_echo': 'REP 117 +Inf: nothing within the sensor\'s range',
    'outside_sensor_range': 'outside the min_range..max_range the message itself states',
    'implausible': 'outside the plausible range configured for the quantity',
    'rate': 'changed faster than the largest credible rate since the last accepted sample',
    'future_stamp': 'stamped further in the future than the allowed clock skew',
    'stale': 'already older than the staleness limit when it arrived',
    'out_of_order': 'stamped before the newest sample already accepted (a replayed bag, a '
                    'second publisher, a lagging bridge): it cannot displace a newer one',
    'wrong_length': 'a list of states of another length than the quantity has',
    'no_fix': 'a GNSS fix whose status says there is none (NavSatStatus STATUS_NO_FIX)',
    'imprecise': 'a GNSS fix whose stated horizontal standard deviation is above the limit',
}


@dataclass(frozen=True)
class SignalRules:
    """The rules of one measured quantity.

    name: what it is, for messages ('flow', 'boom height'); unit: of the values;
    lo, hi: plausible range [unit] (inclusive); max_rate_per_s: largest credible change per
    second [unit/s] (0 for no rate rule); max_skew_s: how far in the future a stamp may be
    [s]; timeout_s: a sample older than this is stale [s] (inf: never); sources: the accepted
    source names (frame ids, joint names, or tuples of them), empty for any; length: 0 for a
    scalar value, n > 0 for a tuple of n numbers (the section states as bools, a pose), each
    within [lo, hi]; rate_tolerance: what the rate rule allows on top of
    ``max_rate_per_s`` times the time between the stamps [unit] (a position's noise);
    distance: how far apart two values are for the rate rule (None: ``|a - b|``, or the
    Euclidean distance of tuples).
    """

    name: str
    unit: str
    lo: float = -math.inf
    hi: float = math.inf
    max_rate_per_s: float = 0.0
    max_skew_s: float = 0.5
    timeout_s: float = math.inf
    sources: tuple = ()
    length: int = 0
    rate_tolerance: float = 0.0
    distance: object = None

    def __post_init__(self):
        if not self.lo <= self.hi:
            raise ValueError(f'{self.name}: the plausible range needs lo <= hi, got '
                             f'[{self.lo}, {self.hi}]')
        if not (self.max_rate_per_s >= 0.0 and self.max_skew_s >= 0.0 and self.timeout_s > 0
                and self.rate_tolerance >= 0.0):
            raise ValueError(f'{self.name}: max_rate_per_s, max_skew_s and rate_tolerance '
                             f'must be >= 0 and timeout_s > 0')
        if not (isinstance(self.length, int) and self.length >= 0):
            raise ValueError(f'{self.name}: length must be a whole number >= 0, got '
                             f'{self.length!r}')


@dataclass(frozen=True, slots=True)
class Sample:
    """An accepted reading: ``stamp_ns`` [ns] and ``value`` [the rules' unit] (a tuple for
    rules with a ``length``)."""

    stamp_ns: int
    value: object


#: ``sensor_msgs/Range.radiation_type`` values (REP 117).
RADIATION_TYPES = {'ultrasound': 0, 'infrared': 1}


def planar_distance(a, b):
    """The distance between the positions of two poses ``(x, y, ...)`` [m]: the first two
    components (a heading beside them is no distance)."""
    return math.hypot(a[0] - b[0], a[1] - b[1])


def rep117_reason(range_m, min_range_m, max_range_m):
    """Why a ``sensor_msgs/Range`` reading is no distance (REP 117), or None when it is one:
    -Inf too close, +Inf no echo, NaN invalid, and only ``min_range <= range <= max_range``
    counts."""
    if math.isnan(range_m):
        return 'not_finite'
    if range_m == -math.inf:
        return 'too_close'
    if range_m == math.inf:
        return 'no_echo'
    if not min_range_m <= range_m <= max_range_m:
        return 'outside_sensor_range'
    return None


class Conditioner:
    """Accepts or refuses the readings of one quantity under ``rules`` (:class:`SignalRules`)
    and keeps the last ``maxlen`` accepted samples, in stamp order.

    ``rejected`` counts refusals by reason; ``accepted`` counts the samples kept.
    """

    def __init__(self, rules, maxlen=16):
        self.rules = rules
        self._samples = deque(maxlen=maxlen)
        self._now_ns = None
        self.accepted = 0
        self.rejected = {}

    def reconfigure(self, rules):
        """New rules from the next reading on; the samples already accepted stay."""
        self.rules = rules

    def refuse(self, reason):
        """Count a refusal found before the value could be read (e.g. 'malformed'); return
        the reason."""
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        return reason

    def _newest(self, now_ns):
        """The newest kept sample, or None; none when the clock went back since the last
        reading (the samples kept are of the old time line)."""
        if not self._samples or (self._now_ns is not None and now_ns < self._now_ns):
            return None
        return self._samples[-1]

    def check(self, now_ns, stamp_ns, value, source=None):
        """The reason a reading would be refused, or None; nothing is counted or kept."""
        r = self.rules
        if r.sources and source not in r.sources:
            return 'wrong_source'
        values = value if r.length else (value,)
        if r.length and len(value) != r.length:
            return 'wrong_length'
        if not all(math.isfinite(v) for v in values):
            return 'not_finite'
        if not all(r.lo <= v <= r.hi for v in values):
            return 'implausible'
        if stamp_ns > now_ns + r.max_skew_s * 1e9:
            return 'future_stamp'
        if now_ns - stamp_ns > r.timeout_s * 1e9:
            return 'stale'
        last = self._newest(now_ns)
        if last is not None and stamp_ns < last.stamp_ns:
            return 'out_of_order'
        if r.max_rate_per_s and last is not None and self._distance(value, last.value) > \
                r.max_rate_per_s * (stamp_ns - last.stamp_ns) * 1e-9 + r.rate_tolerance:
            return 'rate'
        return None

    def _distance(self, a, b):
        if self.rules.distance is not None:
            return self.rules.distance(a, b)
        return math.dist(a, b) if self.rules.length else abs(a - b)

    def offer(self, now_ns, stamp_ns, value, source=None):
        """Offer a reading that arrived at ``now_ns`` [ns], stamped ``stamp_ns`` [ns], from
        ``source``; keep it if it passes every rule. Returns None when accepted, else the
        reason (a key of :data:`REASONS`)."""
        value = tuple(value) if self.rules.length else float(value)
        reason = self.check(now_ns, stamp_ns, value, source)
        if reason is not None:
            return self.refuse(reason)
        if self._newest(now_ns) is None:
            self._samples.clear()
        self._now_ns = now_ns
        sample = Sample(int(stamp_ns), value)
        if self._samples and self._samples[-1].stamp_ns == sample.stamp_ns:
            self._samples[-1] = sample
        else:
            self._samples.append(sample)
        self.accepted += 1
        return None

    def latest(self, t_ns):
        """The newest accepted :class:`Sample` stamped strictly before ``t_ns``, or None (also
        when it is older than the timeout)."""
        for sample in reversed(self._samples):
            if sample.stamp_ns < t_ns:
                if t_ns - sample.stamp_ns > self.rules.timeout_s * 1e9:
                    return None
                return sample
        return None

    def between(self, after_ns, before_ns):
        """The accepted :class:`Sample` s stamped after ``after_ns`` and strictly before
        ``before_ns`` [ns], oldest first (each reading of a stream faster than its reader)."""
        return [s for s in self._samples if after_ns < s.stamp_ns < before_ns]

    def rejected_total(self):
        """Refusals of every reason."""
        return sum(self.rejected.values())

    def counts(self, prefix):
        """``{prefix + reason: count}`` of the refusals, for a diagnostics key-value list."""
        return {f'{prefix}{reason}': n for reason, n in sorted(self.rejected.items())}


def refusal_text(rules, reason, value=None, source=None):
    """A log line for a refused reading of ``rules``' quantity (``source``: where it came
    from, named when that is the reason)."""
    if reason == 'wrong_source' and source is not None:
        expected = ' or '.join(repr(s) for s in rules.sources)
        return f'ignored {rules.name} from {source!r}: expected {expected}'
    if reason == 'wrong_length' and value is not None:
        return f'ignored {rules.name}: {len(value)} states, {rules.length} expected'
    shown = '' if value is None else f' {value!r} {rules.unit}'
    return f'ignored {rules.name}{shown}: {REASONS.get(reason, reason)}'
