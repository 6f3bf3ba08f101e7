"""Health of a loop, ROS-free: step records, per-window statistics, the diagnostic verdict.

The supervisors decide a :class:`Health` (level, message, key-values) from a
:class:`StepWindow` of :class:`StepRecord`; a node only turns it into a
``diagnostic_msgs/DiagnosticStatus``.
"""

from dataclasses import dataclass, field
import time

import numpy as np

#: Diagnostic levels, as ``diagnostic_msgs/DiagnosticStatus`` numbers them.
OK, WARN, ERROR, STALE = 0, 1, 2, 3


@dataclass
class Health:
    """A diagnostic verdict: ``level`` (:data:`OK` .. :data:`STALE`), a one-line ``message``
    and ``values`` (key-values, any type; the node writes them as text)."""

    level: int
    message: str
    values: dict = field(default_factory=dict)


@dataclass(slots=True)
class StepRecord:
    """What one control instant did.

    t_ns: control instant [ns]; step: the controller's step (FlowStep or BoomStep, each with
    ``mode``, ``saturated``, ``iterations`` and ``status``); compute_s: wall time of the
    controller's step [s]; measurement_stamp_ns: stamp of the measurement used (None if
    none); fresh: False when that measurement had already been used; alarm: the loop's
    alarm state after the step.
    """

    t_ns: int
    step: object
    compute_s: float
    measurement_stamp_ns: int = None
    fresh: bool = True
    alarm: bool = False


class StepWindow:
    """Statistics of the control steps since the last :meth:`reset`."""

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

    def add(self, record):
        """Count one :class:`StepRecord`."""
        step = record.step
        self.steps += 1
        if step.iterations is not None:
            self.iterations.append(step.iterations)
        if step.status is not None:
            self.statuses[step.status] = self.statuses.get(step.status, 0) + 1
        self.compute_s.append(record.compute_s)
        self.saturated += bool(step.saturated)
        self.modes[step.mode] = self.modes.get(step.mode, 0) + 1
        self.stale += not record.fresh

    def summary(self):
        """Key-values for the window (empty-window safe); solver keys only when the steps
        reported iterations and a status."""
        ct = np.asarray(self.compute_s, dtype=float) * 1e6
        n = max(self.steps, 1)
        out = {'steps': self.steps}
        if self.iterations:
            it = np.asarray(self.iterations, dtype=float)
            out.update(iterations_mean=float(it.mean()), iterations_max=int(it.max()))
        out.update({
            'saturated_pct': 100.0 * self.saturated / n,
            'step_time_p50_us': float(np.percentile(ct, 50)) if ct.size else 0.0,
            'step_time_max_us': float(ct.max()) if ct.size else 0.0,
        })
        if self.statuses:
            out['solver_status'] = ', '.join(f'{k}: {v}' for k, v in sorted(self.statuses.items()))
        out['modes'] = ', '.join(f'{k}: {v}' for k, v in sorted(self.modes.items()))
        return out


class ThrottledWarning:
    """``warn(text)`` logs at most once per ``period_s`` of steady time; the others are only
    counted. rclpy's own throttle inspects the caller's frame on every call (about 2 ms),
    which a message flood turns into the node's whole budget. ``logger``: anything with a
    ``warning(text)`` method."""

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
