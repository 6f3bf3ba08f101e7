"""Ultrasonic height sensor model (``sensor_msgs/Range`` semantics, REP 117).

A ping at time t travels to the surface and back: ``tof = 2 d / c(T_air)`` with
``c(T) = 331.45 sqrt(1 + T/273)`` m/s; the sensor converts with the speed of sound at the
temperature it *assumes*, so it reads ``d c(T_assumed) / c(T_air)`` plus white noise. A crop
canopy of height ``canopy_height_m`` returns an echo with probability ``canopy_density``
(and then hides the soil echo); ``echo_mode`` picks what is reported: 'soil' (the soil
echo, none when hidden), 'crop' (the first echo) or 'hybrid' (the mean of the canopy and
soil distances when the canopy echoes, else the soil). A ping is missed with probability
``missed_echo_prob``. Readings below ``min_range_m`` are -Inf (too close), above
``max_range_m`` or missed +Inf (no echo), NaN marks an invalid reading.
"""

from dataclasses import dataclass
import math

import numpy as np

from sprayer_control.common.params import merged, ParamSpec


def speed_of_sound(temp_c):
    """Speed of sound in air [m/s] at ``temp_c`` [°C]: 331.45 sqrt(1 + T/273)."""
    if not temp_c > -273.0:
        raise ValueError(f'air temperature must be above -273 °C, got {temp_c}')
    return 331.45 * math.sqrt(1.0 + temp_c / 273.0)


@dataclass
class Ping:
    """One reading: ``range_m`` as reported (±Inf / NaN per REP 117), ``status`` ('ok',
    'too_close', 'no_echo', 'missed', 'hidden'), ``tof_s`` the echo's round trip [s] (NaN
    when no echo came back)."""

    range_m: float
    status: str
    tof_s: float


class UltrasonicSensor:
    """The sensor's measurement model; :meth:`ping` gives one :class:`Ping`.

    period_s: update period; processing_latency_s: added to the echo's round trip before
    the reading is out; field_of_view_rad: beam width (reported, not modelled).
    """

    ECHO_MODES = ('soil', 'crop', 'hybrid')

    def __init__(self, period_s=0.02, processing_latency_s=0.002, min_range_m=0.2,
                 max_range_m=3.0, field_of_view_rad=0.35, noise_std_m=0.005,
                 missed_echo_prob=0.0, air_temp_c=20.0, assumed_temp_c=20.0,
                 canopy_height_m=0.0, canopy_density=0.0, echo_mode='soil', seed=0):
        if not (period_s > 0 and processing_latency_s >= 0):
            raise ValueError('period_s must be > 0 and processing_latency_s >= 0')
        if not 0.0 < min_range_m < max_range_m:
            raise ValueError(f'range must satisfy 0 < min < max, got [{min_range_m}, '
                             f'{max_range_m}]')
        if not (noise_std_m >= 0 and 0 <= missed_echo_prob <= 1 and 0 <= canopy_density <= 1
                and canopy_height_m >= 0):
            raise ValueError('noise >= 0, probabilities in [0, 1] and canopy height >= 0')
        if echo_mode not in self.ECHO_MODES:
            raise ValueError(f'echo_mode must be one of {self.ECHO_MODES}, got {echo_mode!r}')
        self.period_s = float(period_s)
        self.processing_latency_s = float(processing_latency_s)
        self.min_range_m = float(min_range_m)
        self.max_range_m = float(max_range_m)
        self.field_of_view_rad = float(field_of_view_rad)
        self.noise_std_m = float(noise_std_m)
        self.missed_echo_prob = float(missed_echo_prob)
        self.c_air = speed_of_sound(air_temp_c)
        self.c_assumed = speed_of_sound(assumed_temp_c)
        self.canopy_height_m = float(canopy_height_m)
        self.canopy_density = float(canopy_density)
        self.echo_mode = echo_mode
        self._rng = np.random.default_rng(seed)

    @property
    def variance(self):
        """Variance of a valid reading [m²] (the noise; REP 117's ``variance`` field)."""
        return self.noise_std_m ** 2

    def latency_s(self, distance_m):
        """Time from the ping to the reading for a surface at ``distance_m`` [s]."""
        return 2.0 * max(distance_m, 0.0) / self.c_air + self.processing_latency_s

    def ping(self, soil_distance_m):
        """A reading of the surface below; ``soil_distance_m`` the true sensor-soil distance."""
        rng = self._rng
        # Draw every random number on every ping so the sequence does not depend on the
        # outcome (same seed, same noise whatever the terrain).
        missed, canopy, noise = rng.random(), rng.random(), rng.standard_normal()
        if not math.isfinite(soil_distance_m):
            return Ping(math.nan, 'invalid', math.nan)
        soil = soil_distance_m
        crop = soil - self.canopy_height_m
        canopy_echo = self.canopy_height_m > 0 and canopy < self.canopy_density and crop > 0
        if missed < self.missed_echo_prob:
            return Ping(math.inf, 'missed', math.nan)
        if self.echo_mode == 'soil':
            if canopy_echo:
                return Ping(math.inf, 'hidden', 2 * crop / self.c_air)
            d = soil
        elif self.echo_mode == 'crop':
            d = crop if canopy_echo else soil
        else:
            d = 0.5 * (crop + soil) if canopy_echo else soil
        tof = 2.0 * max(d, 0.0) / self.c_air
        reading = self.c_assumed * tof / 2.0 + self.noise_std_m * noise
        if reading < self.min_range_m:
            return Ping(-math.inf, 'too_close', tof)
        if reading > self.max_range_m:
            return Ping(math.inf, 'no_echo', math.nan)
        return Ping(reading, 'ok', tof)


ULTRASONIC_PARAMS = (
    ParamSpec('period_s', 0.02, 'Update period [s]; covers a 3 m echo (17.5 ms round trip).',
              lo=1e-3, hi=10.0, read_only=True),
    ParamSpec('processing_latency_s', 0.002, 'Processing time added to the echo\'s round '
              'trip [s].', lo=0.0, hi=1.0, read_only=True),
    ParamSpec('min_range_m', 0.2, 'Shortest distance reported [m]; closer is -Inf.', lo=0.0,
              hi=100.0, read_only=True),
    ParamSpec('max_range_m', 3.0, 'Longest distance reported [m]; farther is +Inf.', lo=0.0,
              hi=100.0, read_only=True),
    ParamSpec('field_of_view_rad', 0.35, 'Beam width reported in the Range messages [rad].',
              lo=0.0, hi=3.14, read_only=True),
    ParamSpec('noise_std_m', 0.005, 'White noise on the distance [m].', lo=0.0, hi=10.0,
              read_only=True),
    ParamSpec('missed_echo_prob', 0.0, 'Probability that a ping returns nothing.', lo=0.0,
              hi=1.0, read_only=True),
    ParamSpec('air_temp_c', 20.0, 'True air temperature [°C].', lo=-50.0, hi=70.0,
              read_only=True),
    ParamSpec('assumed_temp_c', 20.0, 'Temperature the sensor assumes for the speed of sound '
              '[°C].', lo=-50.0, hi=70.0, read_only=True),
    ParamSpec('canopy_height_m', 0.0, 'Crop canopy height above the soil [m].', lo=0.0,
              hi=5.0, read_only=True),
    ParamSpec('canopy_density', 0.0, 'Probability that the canopy returns the echo.', lo=0.0,
              hi=1.0, read_only=True),
    ParamSpec('echo_mode', 'soil', 'Echo selection: soil, crop or hybrid.',
              choices=UltrasonicSensor.ECHO_MODES, read_only=True),
    ParamSpec('seed', 0, 'Seed of the noise, missed echoes and canopy.', lo=0, hi=2**31 - 1,
              read_only=True),
    ParamSpec('frame_id', 'boom_height_sensor', 'header.frame_id of the Range messages.',
              read_only=True),
    ParamSpec('faults', (), 'Injected faults, kind@start-end[:value]: stale, dropout, '
              'noise_burst (m), garbage.', read_only=True, array_of=str),
)

#: What a 'garbage' sensor sends, in turn [m].
GARBAGE_M = (math.nan, math.inf, -math.inf, 1e30, -5.0, 0.0)


def faulty_range(range_m, active, rng):
    """The reading under the active faults ({kind: Fault}); None when stale (nothing sent)."""
    if 'stale' in active:
        return None
    if 'dropout' in active:
        return math.inf
    if 'garbage' in active:
        return GARBAGE_M[int(rng.integers(len(GARBAGE_M)))]
    if 'noise_burst' in active and math.isfinite(range_m):
        return range_m + active['noise_burst'].value * float(rng.standard_normal())
    return range_m


def ultrasonic_from_config(config=None):
    """The :class:`UltrasonicSensor` of a dict keyed by :data:`ULTRASONIC_PARAMS` names."""
    c = merged(ULTRASONIC_PARAMS, dict(config or {}))
    return UltrasonicSensor(**{k: c[k] for k in c if k not in ('faults', 'frame_id')})
