"""Named faults with start and end times, for the simulated plants and sensors.

A fault is written ``kind@start-end`` or ``kind@start-end:value`` (times in seconds of
simulated time since the node started, value in the unit the kind names), e.g.
``stale@20-25`` or ``dead_zone@0-60:5``. A node takes a list of them in its ``faults``
parameter and applies those active at each step (start <= t < end). The kinds each node
understands are in :data:`KINDS`.
"""

from dataclasses import dataclass
import math
import re

#: Fault kinds per simulated node, with what the value means.
KINDS = {
    'flow_plant': {
        'stale': 'the flowmeter publishes nothing',
        'stuck_valve': 'the valve plunger does not move, whatever the command',
        'dead_zone': 'duties with |Dv| below the value [%] do not move the valve',
        'valve_limit': 'the valve drive saturates at ±value [%]',
        'noise_burst': 'extra flowmeter noise of std value [l/min]',
        'garbage': 'the flowmeter publishes random values (NaN, ±Inf, 1e308, negative)',
    },
    'boom_plant': {
        'stale': 'the cylinder position is not published',
        'stuck_valve': 'the servo-valve stays closed (0 V), whatever the command',
        'dead_zone': 'voltages with |v| below the value [V] do nothing',
        'valve_limit': 'the servo-valve saturates at ±value [V]',
    },
    'ultrasonic_sensor': {
        'stale': 'the sensor publishes nothing',
        'dropout': 'every ping is missed (+Inf)',
        'noise_burst': 'extra noise of std value [m]',
        'garbage': 'the sensor publishes random values (NaN, ±Inf, huge, negative)',
    },
}

_PATTERN = re.compile(r'^\s*([a-z_]+)@([0-9.eE+-]+)-([0-9.eE+-]+)(?::([0-9.eE+-]+))?\s*$')


@dataclass(frozen=True)
class Fault:
    """``kind`` is active for start_s <= t < end_s [s], with ``value`` (NaN when unused)."""

    kind: str
    start_s: float
    end_s: float
    value: float = math.nan

    def active(self, t_s):
        return self.start_s <= t_s < self.end_s

    def __str__(self):
        tail = '' if math.isnan(self.value) else f':{self.value:g}'
        return f'{self.kind}@{self.start_s:g}-{self.end_s:g}{tail}'


def parse_fault(text, node):
    """The :class:`Fault` of ``text`` for ``node`` (a key of :data:`KINDS`); ValueError with
    the reason when it is malformed or of a kind the node does not have."""
    if node not in KINDS:
        raise ValueError(f'no node {node!r} takes faults; these do: {sorted(KINDS)}')
    m = _PATTERN.match(text) if isinstance(text, str) else None
    if not m:
        raise ValueError(f'fault {text!r}: expected kind@start-end[:value], e.g. stale@20-25')
    kind, start, end, value = m.groups()
    try:
        start, end = float(start), float(end)
        value = None if value is None else float(value)
    except ValueError:
        raise ValueError(f'fault {text!r}: start, end and value must be numbers, as in '
                         f'stale@20-25 or dead_zone@0-60:5') from None
    if kind not in KINDS[node]:
        raise ValueError(f'fault {text!r}: {node} has no fault {kind!r}; it has '
                         f'{sorted(KINDS[node])}')
    if not (math.isfinite(start) and math.isfinite(end) and 0.0 <= start < end):
        raise ValueError(f'fault {text!r}: need 0 <= start < end')
    needs_value = kind in ('dead_zone', 'valve_limit', 'noise_burst')
    if needs_value and value is None:
        raise ValueError(f'fault {text!r}: {kind} needs a value (kind@start-end:value)')
    if value is not None and not needs_value:
        raise ValueError(f'fault {text!r}: {kind} takes no value')
    v = math.nan if value is None else value
    if needs_value and not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f'fault {text!r}: the value must be finite and >= 0')
    return Fault(kind, start, end, v)


class FaultSchedule:
    """The faults of one node; ``active(t_s)`` gives {kind: Fault} of those active at t."""

    def __init__(self, texts, node):
        if isinstance(texts, str):
            raise ValueError(f'faults must be a list of fault strings, got the string {texts!r}')
        self.faults = [parse_fault(t, node) for t in texts]

    def active(self, t_s):
        return {f.kind: f for f in self.faults if f.active(t_s)}


def lockstep_pauses(texts, node, topic):
    """sim_clock ``lockstep_pauses`` entries for ``topic``, silenced by ``node``'s 'stale'
    faults (``texts``): a lock-step clock must not wait for what a fault withholds."""
    return [f'{topic}@{f.start_s:g}-{f.end_s:g}' for f in FaultSchedule(texts, node).faults
            if f.kind == 'stale']


def actuator_command(command, active):
    """What an actuator does with ``command`` under the active faults ({kind: Fault}): a
    stuck valve ignores it (0), a dead zone swallows |command| below its value, a limit
    saturates it at ±value. Units are the actuator's (duty % or volts)."""
    if 'stuck_valve' in active:
        return 0.0
    if 'dead_zone' in active and abs(command) < active['dead_zone'].value:
        return 0.0
    if 'valve_limit' in active:
        limit = active['valve_limit'].value
        return min(max(command, -limit), limit)
    return command
