"""Building ``diagnostic_msgs`` for ``/diagnostics`` and the per-window step statistics."""

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
STALE = DiagnosticStatus.STALE


def status(name, hardware_id, level, message, values):
    """A DiagnosticStatus; ``values`` a dict whose values are turned into strings."""
    return DiagnosticStatus(
        level=level, name=name, message=message, hardware_id=hardware_id,
        values=[KeyValue(key=str(k), value=_text(v)) for k, v in values.items()])


def array(stamp, statuses):
    """A DiagnosticArray with ``stamp`` (builtin_interfaces Time)."""
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    msg.status = list(statuses)
    return msg


def _text(v):
    if isinstance(v, float):
        return f'{v:.6g}'
    return str(v)


class ThrottledWarning:
    """``warn(text)`` logs at most once per ``period_s`` of steady time; the others are only
    counted. rclpy's own throttle still inspects the caller's frame on every call (about
    2 ms), which a message flood turns into the node's whole budget."""

    def __init__(self, logger, period_s=5.0):
        self._logger = logger
        self._period = period_s
        self._last = -float('inf')
        self.suppressed = 0

    def warn(self, text):
        now = time.monotonic()
        if now - self._last < self._period:
            self.suppressed += 1
            return
        self._last = now
        tail = f' ({self.suppressed} more since the last one)' if self.suppressed else ''
        self.suppressed = 0
        self._logger.warning(text + tail)


class StepWindow:
    """Statistics of the control steps since the last diagnostics message."""

    def __init__(self):
        self.reset()

    def reset(self):
        self.steps = 0
        self.iterations = []
        self.compute_s = []
        self.saturated = 0
        self.statuses = {}
        self.modes = {}
        self.stale = 0

    def add(self, iterations, compute_s, saturated, status_text, mode, fresh):
        self.steps += 1
        self.iterations.append(iterations)
        self.compute_s.append(compute_s)
        self.saturated += bool(saturated)
        self.statuses[status_text] = self.statuses.get(status_text, 0) + 1
        self.modes[mode] = self.modes.get(mode, 0) + 1
        self.stale += not fresh

    def summary(self):
        """Key-values for the window (empty-window safe)."""
        it = np.asarray(self.iterations, dtype=float)
        ct = np.asarray(self.compute_s, dtype=float) * 1e6
        n = max(self.steps, 1)
        return {
            'steps': self.steps,
            'iterations_mean': float(it.mean()) if it.size else 0.0,
            'iterations_max': int(it.max()) if it.size else 0,
            'saturated_pct': 100.0 * self.saturated / n,
            'step_time_p50_us': float(np.percentile(ct, 50)) if ct.size else 0.0,
            'step_time_max_us': float(ct.max()) if ct.size else 0.0,
            'solver_status': ', '.join(f'{k}: {v}' for k, v in sorted(self.statuses.items())),
            'modes': ', '.join(f'{k}: {v}' for k, v in sorted(self.modes.items())),
            'steps_without_new_measurement': self.stale,
        }
