"""Tables, statistics and goals of ``make bench``; no timing happens here.

A figure is compared with a peer measured in the same run (a ratio) and, where the issue
sets one, with a goal. :class:`Goal` holds one such check; :func:`goal_table` prints them
and :func:`exit_code` is non-zero when any goal is missed.
"""

from dataclasses import dataclass
import math

import numpy as np


def stats_us(times_s):
    """``{'p50', 'p99', 'max', 'n'}`` of wall times given in seconds, in µs (NaN if empty)."""
    t = np.asarray(times_s, dtype=float) * 1e6
    if t.size == 0:
        return {'p50': math.nan, 'p99': math.nan, 'max': math.nan, 'n': 0}
    p50, p99 = np.percentile(t, (50, 99))
    return {'p50': float(p50), 'p99': float(p99), 'max': float(t.max()), 'n': int(t.size)}


def ratio(peer, this):
    """``peer / this`` (how many times faster ``this`` is than ``peer``); NaN when undefined."""
    if not (math.isfinite(peer) and math.isfinite(this)) or this <= 0.0:
        return math.nan
    return peer / this


def fmt(value, digits=1):
    """A number as table text: fixed ``digits`` decimals, '-' for None or NaN."""
    if value is None:
        return '-'
    if isinstance(value, str):
        return value
    if isinstance(value, (bool, np.bool_)):
        return 'yes' if value else 'no'
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if not math.isfinite(value):
        return '-' if math.isnan(value) else ('inf' if value > 0 else '-inf')
    if value != 0.0 and (abs(value) < 10.0 ** -digits or abs(value) >= 1e7):
        return f'{value:.1e}'
    return f'{value:.{digits}f}'


def table(headers, rows, digits=None):
    """A plain-text table: the first column left-aligned, the others right-aligned.

    headers: a list of column titles, or a list of such lists (several header lines);
    rows: sequences of cells (str or numbers, formatted with :func:`fmt`); digits: decimals
    per column (default 1 for every numeric column).
    """
    head = [list(h) for h in headers] if headers and isinstance(headers[0], (list, tuple)) \
        else [list(headers)]
    ncol = len(head[0])
    digits = list(digits) if digits is not None else [1] * ncol
    body = [[c if isinstance(c, str) else fmt(c, digits[i]) for i, c in enumerate(r)]
            for r in rows]
    for r in head + body:
        if len(r) != ncol:
            raise ValueError(f'row {r} has {len(r)} cells, expected {ncol}')
    width = [max(len(r[i]) for r in head + body) for i in range(ncol)]
    lines = []
    for r in head + body:
        cells = [r[0].ljust(width[0])] + [r[i].rjust(width[i]) for i in range(1, ncol)]
        lines.append('  '.join(cells).rstrip())
    return '\n'.join(lines)


@dataclass(frozen=True)
class Goal:
    """One goal of the issue: ``value`` compared with ``limit``.

    name: what is checked; value, limit: numbers in ``unit``; kind: 'at_most' (value <=
    limit) or 'at_least' (value >= limit); note: what the value is (shown in the table).
    A NaN value (not measured) misses the goal.
    """

    name: str
    value: float
    limit: float
    unit: str = ''
    kind: str = 'at_most'
    note: str = ''

    def __post_init__(self):
        if self.kind not in ('at_most', 'at_least'):
            raise ValueError(f'kind must be at_most or at_least, got {self.kind!r}')

    @property
    def met(self):
        v = float(self.value)
        if math.isnan(v):
            return False
        return v <= self.limit if self.kind == 'at_most' else v >= self.limit

    def text(self):
        """The target as text, e.g. ``<= 100 us``."""
        op = '<=' if self.kind == 'at_most' else '>='
        return f'{op} {self.limit:g} {self.unit}'.rstrip()


def goal_table(goals):
    """The goals as a table: name, measured value (3 significant digits), target, met or
    MISSED, and what the value is."""
    rows = [(g.name, f'{float(g.value):.3g}' + (f' {g.unit}' if g.unit else ''), g.text(),
             'met' if g.met else 'MISSED', g.note) for g in goals]
    return table(['goal', 'measured', 'target', '', 'what'], rows)


def exit_code(goals):
    """0 when every goal is met, else 1."""
    return 0 if all(g.met for g in goals) else 1
