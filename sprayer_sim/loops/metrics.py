"""Closed-loop performance figures computed from sampled traces."""

import numpy as np


def iae(t_s, error):
    """Integral of |error| over the trace, rectangle rule on the samples (units of error · s).

    t_s: sample times [s], shape (n,), uniformly spaced; error: shape (n,).
    """
    t_s = np.asarray(t_s, dtype=float)
    dt = float(np.median(np.diff(t_s))) if t_s.size > 1 else 0.0
    return float(np.sum(np.abs(error)) * dt)


def step_response_figures(t_s, y, y0, target, band=0.02):
    """Overshoot [%] and settling time [s] of a step from ``y0`` to ``target``.

    t_s, y: the samples from the step instant on (t_s[0] is the step time).
    Overshoot is the largest excursion beyond the target relative to the step size
    (0 when there is none). Settling time is measured from t_s[0] to the first sample
    after which y stays within ``band`` x |target - y0| of the target; NaN if it never does.
    """
    t_s = np.asarray(t_s, dtype=float)
    y = np.asarray(y, dtype=float)
    size = target - y0
    if size == 0.0:
        return 0.0, 0.0
    excursion = (y - target) * np.sign(size)
    overshoot = max(0.0, float(np.max(excursion)) / abs(size) * 100.0)
    outside = np.nonzero(np.abs(y - target) > band * abs(size))[0]
    if outside.size == 0:
        settling = 0.0
    elif outside[-1] == y.size - 1:
        settling = float('nan')
    else:
        settling = float(t_s[outside[-1] + 1] - t_s[0])
    return overshoot, settling


def bound_violation(u, u_min, u_max):
    """Largest excursion of u outside [u_min, u_max] (0 when always inside)."""
    u = np.asarray(u, dtype=float)
    return float(max(0.0, np.max(u - u_max), np.max(u_min - u)))


def percentiles(values, qs=(50, 99)):
    """The given percentiles of ``values`` (NaN for an empty sequence)."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return tuple(float('nan') for _ in qs)
    return tuple(float(np.percentile(values, q)) for q in qs)
