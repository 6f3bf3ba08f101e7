"""Electromagnetic flowmeter model: measuring range, noise, low-flow cut-off."""

from dataclasses import dataclass
import math

import numpy as np


@dataclass
class FlowReading:
    """One flowmeter sample: ``flow_lpm`` as reported, and ``status``:
    'ok', 'below_range' (under ``min_lpm``) or 'above_range' (clamped at ``max_lpm``)."""

    flow_lpm: float
    status: str


class Flowmeter:
    """Electromagnetic flowmeter, measuring range ``min_lpm``..``max_lpm`` [l/min].

    Zero-mean white noise of standard deviation ``noise_std_lpm`` is added to the true
    flow (reproducible for a given ``seed``). Outside the range:
    above ``max_lpm`` the reading saturates at ``max_lpm``; below ``min_lpm`` the meter
    reports the reading, never below 0, flagged 'below_range' (``below_range='pass'``, the
    default), or applies a low-flow cut-off and reads 0 (``below_range='zero'``).
    """

    BELOW_RANGE = ('pass', 'zero')

    def __init__(self, min_lpm=5.0, max_lpm=100.0, below_range='pass', noise_std_lpm=0.0,
                 seed=0):
        if not (math.isfinite(min_lpm) and math.isfinite(max_lpm) and 0.0 <= min_lpm < max_lpm):
            raise ValueError(f'flowmeter range must satisfy 0 <= min < max, got '
                             f'[{min_lpm}, {max_lpm}]')
        if below_range not in self.BELOW_RANGE:
            raise ValueError(f'below_range must be one of {self.BELOW_RANGE}, got {below_range!r}')
        if not (math.isfinite(noise_std_lpm) and noise_std_lpm >= 0.0):
            raise ValueError(f'noise_std_lpm must be >= 0, got {noise_std_lpm}')
        self.min_lpm = float(min_lpm)
        self.max_lpm = float(max_lpm)
        self.below_range = below_range
        self.noise_std_lpm = float(noise_std_lpm)
        self._rng = np.random.default_rng(seed)

    def measure(self, true_flow_lpm):
        """Return the :class:`FlowReading` for the true flow [l/min]."""
        value = float(true_flow_lpm)
        if self.noise_std_lpm > 0.0:
            value += self.noise_std_lpm * float(self._rng.standard_normal())
        if value > self.max_lpm:
            return FlowReading(self.max_lpm, 'above_range')
        if value < self.min_lpm:
            return FlowReading(0.0 if self.below_range == 'zero' else max(value, 0.0),
                               'below_range')
        return FlowReading(value, 'ok')
