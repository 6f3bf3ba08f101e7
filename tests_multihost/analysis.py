"""Figures from what the probes recorded: periods, delivery delays, safe-state timings.

A series is a probe's list of samples ``[receive_ns, stamp_ns, value...]``; times are
integer nanoseconds of the wall clock all namespaces share.
"""

import numpy as np

NS = 1_000_000_000


def window(series, start_ns=None, end_ns=None, by='stamp'):
    """The samples stamped (``by='stamp'``) or received (``'receive'``) in [start, end)."""
    i = 1 if by == 'stamp' else 0
    return [s for s in series if (start_ns is None or s[i] >= start_ns) and
            (end_ns is None or s[i] < end_ns)]


def timing(series):
    """Period of the stamps and delivery delay (receive - stamp) of ``series``: a dict of
    period_mean_ms, period_max_ms, delay_p50_ms, delay_p99_ms, delay_max_ms."""
    stamps = np.array([s[1] for s in series], dtype=float)
    delay = (np.array([s[0] for s in series], dtype=float) - stamps) / 1e6
    gaps = np.diff(np.sort(stamps)) / 1e6
    return {'period_mean_ms': float(np.mean(gaps)), 'period_max_ms': float(np.max(gaps)),
            'delay_p50_ms': float(np.percentile(delay, 50)),
            'delay_p99_ms': float(np.percentile(delay, 99)), 'delay_max_ms': float(np.max(delay))}


def last_before(series, receive_ns):
    """The newest-stamped sample received before ``receive_ns`` (what a host had when a
    link went down and came back: samples queued during the outage arrive after it)."""
    got = window(series, end_ns=receive_ns, by='receive')
    return max(got, key=lambda s: s[1]) if got else None


def first_after(series, stamp_ns):
    """The first sample stamped after ``stamp_ns``, or None."""
    later = [s for s in series if s[1] > stamp_ns]
    return min(later, key=lambda s: s[1]) if later else None


def last_across(received, sent, cut_ns, back_ns):
    """Stamps (lo, hi) that bound the last sample of a stream that crossed a cut cable.

    received: the stream as a probe next to the receiver saw it; lo is the newest sample it
    received before the cable came back (``back_ns``; samples queued during the cut arrive
    later). sent: the stream as a probe next to the sender saw it; hi is its newest sample
    stamped before the cut was complete (``cut_ns``), at least lo. The receiver itself may
    have got one sample more than its probe, never one sent after the cut.
    """
    lo = last_before(received, back_ns)[1]
    return lo, max([lo] + [s[1] for s in sent if s[1] < cut_ns])


def onset(series, end_ns, is_safe):
    """The first sample of the unbroken run of samples ``is_safe`` that lasts until
    ``end_ns`` (None when the last sample before it is not safe)."""
    run = None
    for s in sorted(window(series, end_ns=end_ns), key=lambda s: s[1]):
        run = (run or s) if is_safe(s) else None
    return run


def max_step(series, column=2):
    """Largest change of ``column`` between consecutive samples (by stamp)."""
    values = [s[column] for s in sorted(series, key=lambda s: s[1])]
    return float(np.max(np.abs(np.diff(values)))) if len(values) > 1 else 0.0


def statuses(samples, node, level=None, text=''):
    """/diagnostics statuses of ``node`` (e.g. '/flow_controller'), optionally of a level and
    with ``text`` in the message, as the probe recorded them."""
    return [s for s in samples if s[2].startswith(node + ':') and
            (level is None or s[3] == level) and text in s[4]]


def ms(ns):
    """Nanoseconds as milliseconds."""
    return ns / 1e6
