"""Field profiles and the sprayer geometry that turn them into the boom's base motion.

Field frame: X [m] along the sprayer's straight path (the rear axle is at X = v t), Y [m]
to the right of the path's centre line, Z [m] up. A profile gives the ground elevation
``elevation(X, Y)`` (vectorised). :class:`BaseMotion` follows seed 001's vehicle: the two
rear wheels ride on the ground (rigid rear axle, fully flexible front), so the rear axle
heaves by the mean of the wheel elevations and rolls by their difference over the track.
The boom hangs behind the axle; one wing is modelled, its pivot at ``pivot_y_m`` and the
height sensor ``sensor_lever_m`` further out.
"""

from dataclasses import dataclass, field
import math

import numpy as np


@dataclass(frozen=True)
class Flat:
    """Level ground."""

    def elevation(self, x, y):
        return np.zeros(np.broadcast(np.asarray(x), np.asarray(y)).shape)


@dataclass(frozen=True)
class ContourLine:
    """A contour ridge (seed 001): ``height_m/2 (1 - cos(2π n / length_m))`` for
    0 <= n <= length_m, n the distance across the ridge.

    The ridge crosses the path at ``angle_deg`` (0: square to the path) and meets the
    left rear wheel's track (Y = -track/2) at X = ``start_m``.
    """

    height_m: float = 1.0
    length_m: float = 6.0
    angle_deg: float = 30.0
    start_m: float = 5.0
    track_m: float = 2.7

    def __post_init__(self):
        if not (self.length_m > 0 and -90.0 < self.angle_deg < 90.0):
            raise ValueError('ridge length must be > 0 and |angle| < 90 deg')

    def elevation(self, x, y):
        phi = math.radians(self.angle_deg)
        n = (np.asarray(x, float) - self.start_m) * math.cos(phi) - \
            (np.asarray(y, float) + self.track_m / 2.0) * math.sin(phi)
        inside = (n >= 0.0) & (n <= self.length_m)
        bump = 0.5 * self.height_m * (1.0 - np.cos(2.0 * np.pi * n / self.length_m))
        return np.where(inside, bump, 0.0)


@dataclass(frozen=True)
class Ditch:
    """A ditch: the contour ridge upside down, ``depth_m`` deep."""

    depth_m: float = 0.3
    length_m: float = 2.0
    angle_deg: float = 0.0
    start_m: float = 5.0
    track_m: float = 2.7

    def elevation(self, x, y):
        ridge = ContourLine(self.depth_m, self.length_m, self.angle_deg, self.start_m,
                            self.track_m)
        return -ridge.elevation(x, y)


@dataclass(frozen=True)
class RoughField:
    """A random rough field: a sum of ``waves`` plane waves with random directions and
    phases, wavelengths uniform in [``min_wavelength_m``, ``max_wavelength_m``] and a
    total standard deviation ``rms_m``. Reproducible for a given ``seed``."""

    rms_m: float = 0.05
    min_wavelength_m: float = 2.0
    max_wavelength_m: float = 20.0
    waves: int = 40
    seed: int = 0
    _k: np.ndarray = field(init=False, repr=False, compare=False)
    _phase: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        rng = np.random.default_rng(self.seed)
        lam = rng.uniform(self.min_wavelength_m, self.max_wavelength_m, self.waves)
        theta = rng.uniform(0.0, 2.0 * np.pi, self.waves)
        k = 2.0 * np.pi / lam
        object.__setattr__(self, '_k', np.stack([k * np.cos(theta), k * np.sin(theta)]))
        object.__setattr__(self, '_phase', rng.uniform(0.0, 2.0 * np.pi, self.waves))

    def elevation(self, x, y):
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        arg = x[..., None] * self._k[0] + y[..., None] * self._k[1] + self._phase
        # Each cosine has variance 1/2: scale the sum to rms_m.
        return self.rms_m * np.sqrt(2.0 / self.waves) * np.cos(arg).sum(axis=-1)


@dataclass(frozen=True)
class SprayerGeometry:
    """Where the wheels, the boom pivot and the height sensor are.

    speed_kmh: ground speed; track_m: rear axle track (seed: 2.7 m); boom_offset_m: boom
    behind the rear axle; pivot_y_m: lateral position of the wing pivot; sensor_lever_m:
    pivot to height sensor along the wing (seed Fig. 29 uses 7 m); roll_transmission:
    fraction of the vehicle roll that reaches the boom (0: a pendulum suspension that
    isolates it, 1: a boom mounted rigidly, as seed Fig. 29 assumes).
    """

    speed_kmh: float = 15.0
    track_m: float = 2.7
    boom_offset_m: float = 1.0
    pivot_y_m: float = 0.0
    sensor_lever_m: float = 7.0
    roll_transmission: float = 0.0

    def __post_init__(self):
        if not (self.speed_kmh > 0 and self.track_m > 0 and self.sensor_lever_m > 0):
            raise ValueError('speed, track and sensor lever must be > 0')
        if not 0.0 <= self.roll_transmission <= 1.0:
            raise ValueError(f'roll_transmission must be in [0, 1], got {self.roll_transmission}')

    @property
    def speed_m_s(self):
        return self.speed_kmh / 3.6

    @property
    def sensor_y_m(self):
        return self.pivot_y_m + self.sensor_lever_m


class BaseMotion:
    """Base excitation of the boom from a profile and the geometry, at time t [s].

    ``at(t)`` returns ``(pivot_heave_m, boom_roll_rad, ground_m)``: the vertical motion of
    the wing pivot, the roll the boom receives (rad, > 0 raises the right side, where the
    modelled wing and its sensor are), and the ground elevation under the sensor. Arrays
    of t give arrays.
    """

    def __init__(self, profile, geometry=SprayerGeometry()):
        self.profile = profile
        self.geometry = geometry

    def wheels(self, t):
        """Elevations of the left and right rear wheels [m]."""
        g = self.geometry
        x = g.speed_m_s * np.asarray(t, float)
        return (self.profile.elevation(x, -g.track_m / 2.0),
                self.profile.elevation(x, g.track_m / 2.0))

    def at(self, t):
        g = self.geometry
        left, right = self.wheels(t)
        heave = 0.5 * (left + right)
        roll = (right - left) / g.track_m          # > 0: right side up
        pivot = heave + roll * g.pivot_y_m
        x_boom = g.speed_m_s * np.asarray(t, float) - g.boom_offset_m
        ground = self.profile.elevation(x_boom, g.sensor_y_m)
        return pivot, g.roll_transmission * roll, ground
