"""The full boom's height controller: lift, roll and two wings from 1-6 sensors, ROS-free.

Four loops, one per cylinder (:data:`LOOPS`: lift, roll, left wing, right wing), each seed
001's cascade (:class:`~sprayer_control.boom.controller.BoomController`: inner P on the
cylinder, outer filtered PID, its anti-windup, hold, fault raise and ISO 4254-6 behaviour).
The coupling between them is handled by :class:`ModeDecomposition`:

* Modes, each in metres of height where its loop regulates it: lift ``z`` (the centre's
  height, m per m of lift cylinder ``lift_ratio``), roll ``r`` (the right tip's height from a
  rigid rotation of the whole boom about its centre, ``φ · half_width``), and each wing's
  fold ``w`` (the height at the wing's reference point, ``reference_lever_m`` from its pivot,
  from the wing's rotation about its pivot; seed 001's sensor point, so Gb(0) = 10.006 m per m
  of wing cylinder, the seed's own loop). A sensor at lateral position y sees
  ``z + r y / half_width + w_left max(-y - c/2, 0) / s_ref + w_right max(y - c/2, 0) / s_ref``
  (matrix ``H``, c the centre section's width).
* Decomposition: the deviations ``d = h - target`` of the valid sensors are turned into mode
  deviations by ``D``. The lift's and the roll's rows are the prioritised least-squares
  inverse of ``H``: the least-squares fit, and where the sensors cannot tell modes apart
  (fewer sensors than modes) the lower-priority modes take as little as possible
  (lexicographic minimum norm: wings, then roll, then lift). A wing's row is the fit of its
  fold from its own sensors alone, scaled to its outermost sensor (``wing_point_scale``,
  10/7 for a tip sensor): a wing loop regulates the height at its outermost sensor over
  the ground under it, as today's loop regulates its sensor's. With the default three
  sensors (left tip, centre, right tip): lift from the centre sensor, roll from the tips'
  difference, each wing from its own tip.
* Why the wings measure their own ground (measured on the random field,
  docs/boom-field-runs.md): referenced to the centre (tip minus centre), the mount's heave
  reached the tips only through the lift, and the lift, chasing the ground under the
  centre sensor, made the heave worse at every gain; the wing loops at the 7 m point had
  0.7 of a tip loop's gain. Now each wing takes the fast tilt and heave at its tip, the
  lift's and the roll's moves included; the lift and the roll are the slow loops.
* The split between the slow loops and the wings (two actuators on one output: a
  valve-position-control, or mid-ranging, structure). The roll's measurement is the tilt
  the boom would have with straight wings, the tips' tilt plus the wings' antisymmetric
  fold (from the cylinders' positions); while the wings hold the tips it is that fold,
  which the slow roll brings back to mid-range. The lift regulates the centre. Both are
  slow by a band (:func:`banded`): a deviation within ±``lift_band_m`` (±``roll_band_m``)
  counts ``band_gain`` of itself (0.02), beyond it every further metre whole, so small
  deviations (the roughness the chassis and the wings already follow) barely move them and
  large ones (a ridge, a slope) get the full loop; with a band gain above 0 the loop still
  settles on its target, slowly. At ``band_gain`` 0 (the three sensors' file,
  config/full_boom.yaml) the band is a dead zone: the lift leaves the centre wherever it
  is within ±``lift_band_m`` of the target once it is banded (the wings still hold the
  tips). So the lift is linear whenever the boom has been moved off its target by
  anything but the ground, until it has settled (its deviation, low-passed over 2 s,
  within ±1 mm for 2 s: :data:`LIFT_SETTLE_S`; at most 10 s, :data:`LIFT_SETTLE_MAX_S`,
  on rough ground): after a target change, the end of an
  operator's override of the lift, and a start beyond the band from the target. A target
  change (or such a start) is the operator's, not the ground's: the wings regulate to the
  target less what the lift has still to make of the change (it only shrinks, to 0 once
  the lift's deviation has been through zero), so they do not fold for it. Before the lift
  has regulated, a change whose rest is within the lift's band when the lift first sees it
  is where the boom already stands: the wings take it, the lift stays banded. A loop's
  fed height that moves with the target but not with the boom (the roll's, a banded
  lift's, a wing's while the lift makes the change) moves its derivative's memory with
  it: no derivative kick.
* Decoupling: each loop's measurement is ``e = D d + P m``, with ``m`` the modes the
  cylinders' positions set (static kinematics) and ``P = I - D H`` for the lift and the
  roll (zero for the wings). If the sensors see ``d = H m + g`` (g: the ground's and
  target's part), then ``e = m + D g`` exactly for the lift and the roll: moving the lift
  or a wing cylinder changes the lift's and the roll's measurement only in its own loop.
  A wing sees every move at its sensors. The structure is block-triangular (the wings see
  the lift and the roll, nothing sees the wings), so the closed loop's poles are the
  loops' own and each loop keeps its own margins. The cylinders' share gives the roll the
  wings' antisymmetric fold, which three sensors cannot tell from a roll.

Each loop is a BoomController fed ``height = target + e_k`` with the target as its setpoint,
so it sees exactly its mode's deviation. Tuning: the wings use the seed tuning (their plant
is the seed's) times ``wing_gain_scale`` (1: the seed's gains on the wing's outermost
sensor, as today's loop runs on a tip sensor; 0.7 there is the seed's loop gain at its 7 m
point); the lift and roll loops scale the outer PID's gains by
``Gb(0) / g`` (g the mode's static metres per metre of its cylinder), giving the seed's
static loop gain; the roll loop is further scaled by ``roll_gain_scale`` (0.05 by default:
the pendulum suspension's lightly damped roll mode, 0.15 Hz, sits below the seed's 4 rad/s
crossover; at 0.05 the linear roll loop has a 10 dB gain margin). The lift's fault raise is
scaled the same way (the seed's 0.5 m at the measured point). ``sensitivity`` (1-10,
default 5, NORAC's) scales every outer gain by ``2 ** ((sensitivity - 5) / 4)``: 0.5 at 1,
2.38 at 10 (seed loop: gain margin 18.5 dB at 5, 11 dB at 10).

Target modes: 'soil' regulates over the last echo, 'crop' over the first (it needs canopy
cover, about 60 %: the cover is estimated from readings that carry both echoes and a warning
raised below ``canopy_cover_min``), 'hybrid' over the mean of the first and last echoes when
the canopy returned one (first shorter than last by ``canopy_separation_m``), else the soil.

Failover: a sensor without a valid reading (stale, lost, implausible or refused by its
:class:`~sprayer_control.common.conditioning.Conditioner`) for ``height_hold_s`` is dropped
from the decomposition. A wing with no valid sensor left, the lift with no valid centre
sensor (or, on a boom without a centre sensor, none at all) and the roll without a valid
sensor on each wing get no height: their BoomController holds (never lowering, a descent
braked) and after ``height_timeout_s`` raises its cylinder (``safe_raise_m`` at
``safe_raise_speed_m_s``; the roll holds, a roll has no up). The other loops keep controlling
on the sensors left. A loop with no sensor to serve it at all in the configuration is not
controlled (its valve at 0 V, mode 'unmeasured').

Operator override (:meth:`FullBoomController.override`): manual raise / lower / stop per loop
or all, over anything else, as a cylinder reference ramp at ``manual_speed_m_s`` through the
inner P; back to automatic, the loop engages from the reference the operator left
(BoomController's re-engagement), so the valve command does not jump. Its limits: a move
that lowers part of the boom (the lift or a wing lowered, the roll either way) ends when a
valid sensor under that part reads ``override_min_height_m`` or less, and the loop is
automatic again (with no valid reading there it lowers blind, and /diagnostics says so);
each command lasts ``override_timeout_s`` from the last one given, then the loop is
automatic again. Both, and a loop not tracking its target (BoomController's
``not_tracking``), are WARNs on /diagnostics.
"""

from dataclasses import dataclass, field, replace
import math

import numpy as np
from scipy import interpolate, linalg

from sprayer_control.boom.controller import BOOM_CONTROLLER_PARAMS, BoomController, BoomStep
from sprayer_control.boom.model import (boom_hydraulics_from_config, HYDRAULIC_LIMIT_PARAMS,
                                        LIFT_GAIN)
from sprayer_control.boom.supervisor import cylinder_rules, TooClose
from sprayer_control.common.conditioning import Conditioner, rep117_reason, SignalRules
from sprayer_control.common.health import ERROR, Health, OK, WARN
from sprayer_control.common.params import merged, ParamSpec, Reconfigurable

#: The loops, in the order of the valve commands (the plant's lift, roll, left, right).
LOOPS = ('lift', 'roll', 'left', 'right')
#: What the loops regulate the boom to (FullBoomController's ground_fit; ModeDecomposition).
GROUND_FITS = ('sensors', 'width')
#: The width fit's grid spacing across the boom [m] (the nozzles' 0.5 m, halved).
WIDTH_FIT_STEP_M = 0.25
#: The width fit's largest departure from a sensor's ground [m] (ModeDecomposition.modes):
#: beyond it the ground is not smooth between the sensors (a ridge narrower than their
#: spacing, where the spline overshoots it) and the loops take the ground at the sensors.
WIDTH_FIT_MAX_DEPARTURE_M = 0.1
#: The roll loop's measurements (FullBoomController's roll_sensing).
ROLL_SENSING = ('heights', 'imu')
#: The IMUs the controller takes (on_imu): the centre frame's and the chassis'.
IMU_BODIES = ('frame', 'chassis')
#: An IMU roll beyond this is refused as implausible [rad] (30 deg: the boom would be over).
IMU_MAX_ROLL_RAD = math.radians(30.0)


def roll_of_quaternion(x, y, z, w):
    """The roll [rad] (about x, REP 103's Z-Y-X Euler angles) of a unit quaternion: what
    an IMU's orientation (``sensor_msgs/Imu``) gives :meth:`FullBoomController.on_imu`."""
    return math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))


#: What the target height is measured to.
TARGET_MODES = ('soil', 'crop', 'hybrid')
#: Operator commands, each with its cylinder reference's direction; None is automatic.
OVERRIDE_RATES = {'raise': 1.0, 'lower': -1.0, 'stop': 0.0}
OVERRIDES = tuple(OVERRIDE_RATES)
#: Decomposition priority groups, highest first (indices into LOOPS).
PRIORITIES = ((0,), (1,), (2, 3))
#: The sensitivity setting's middle and its gain doubling span.
SENSITIVITY_MID, SENSITIVITY_DOUBLING = 5, 4.0
#: After a target change (an override's end, a start away from the target) the lift is
#: linear until it has settled: its deviation, low-passed over LIFT_SETTLE_FILTER_S [s]
#: (the sensors' noise out), within ±LIFT_SETTLE_M [m] for LIFT_SETTLE_S [s]. Then its
#: integrator holds the cylinder where the target needs it, and what the band takes away
#: is the proportional and derivative answer to the noise and the ground. At band gain 0
#: what is left when it turns banded stays (a dead zone): 2 s after the deviation's first
#: zero crossing left the overshoot's swing, 8 mm of a 0.1 m step.
LIFT_SETTLE_S = 2.0
LIFT_SETTLE_FILTER_S = 2.0
LIFT_SETTLE_M = 0.001
#: The longest the lift settles linearly [s] (observed instants, the change made): on rough
#: ground the low-passed deviation keeps the ground's slow part, may never stay within
#: LIFT_SETTLE_M, and a linear lift answering the ground cost 4 mm RMSD on the random field
#: at 15 km/h after a 0.1 m target change.
LIFT_SETTLE_MAX_S = 10.0

#: Roll per metre of roll cylinder [rad/m] of the full-boom plant's default pendulum:
#: k / ((k + m g l) r) = 1e4 / ((1e4 + 628 * 9.81 * 0.5) * 0.5).
DEFAULT_ROLL_GAIN = 1.0e4 / ((1.0e4 + 628.0 * 9.81 * 0.5) * 0.5)

#: BoomController parameters each loop takes from the cylinder's hydraulic limits.
_HYDRAULIC_NAMES = ('cylinder_speed_up_m_s', 'cylinder_speed_down_m_s', 'stroke_min_m',
                    'stroke_max_m')
#: BoomController parameters every loop shares (the per-sensor source names are a node's).
_LOOP_NAMES = tuple(s.name for s in BOOM_CONTROLLER_PARAMS
                    if s.name not in ('height_frame_id', 'height_radiation_type') +
                    _HYDRAULIC_NAMES)

FULL_BOOM_PARAMS = (
    ParamSpec('sensor_y_m', (-12.0, 0.0, 12.0), 'Lateral positions of the height sensors, '
              '> 0 right of the centre [m]; 1 to 6 (NORAC UC5: normally 3, both tips and the '
              'centre).', read_only=True),
    ParamSpec('centre_width_m', 4.0, 'Width of the rigid centre section; the wing pivots '
              'at ± half of it [m].', lo=0.0, hi=20.0, read_only=True),
    ParamSpec('wing_length_m', 10.0, 'Wing pivot to tip [m].', lo=0.1, hi=30.0,
              read_only=True),
    ParamSpec('reference_lever_m', 7.0, 'Wing pivot to the point of seed 001\'s boom model '
              '(its sensor), where a wing loop regulates the fold [m].', lo=0.1, hi=30.0,
              read_only=True),
    ParamSpec('lift_ratio', 1.0, 'Centre height per metre of lift cylinder, static [m/m].',
              lo=1e-3, hi=100.0, read_only=True),
    ParamSpec('roll_gain_rad_m', DEFAULT_ROLL_GAIN, 'Frame roll per metre of roll cylinder, '
              'static [rad/m] (the plant\'s default pendulum suspension: k / ((k + m g l) r)).',
              lo=1e-3, hi=100.0, read_only=True),
    ParamSpec('wing_gain', LIFT_GAIN, 'Height at the wing\'s reference point per metre of '
              'wing cylinder, static [m/m] (seed 001\'s Gb(0)).', lo=1e-3, hi=100.0,
              read_only=True),
    ParamSpec('wing_gain_scale', 1.0, 'Wing loops\' outer gains relative to the seed\'s '
              'static loop gain [-] (1: the seed\'s gains on the wing\'s outermost sensor, '
              'as today\'s loop runs on a tip sensor; the coupled PSO tunes it).', lo=1e-3,
              hi=10.0),
    ParamSpec('roll_gain_scale', 0.05, 'Roll loop\'s outer gains relative to the seed\'s '
              'static loop gain [-] (the suspension\'s roll mode is below the seed\'s '
              'crossover).', lo=1e-4, hi=10.0),
    ParamSpec('lift_band_m', 0.05, 'Slow band of the lift: within ± this of the target '
              'the lift\'s measured deviation counts band_gain of itself [m] (the '
              'chassis already follows the ground; 0: a linear lift).', lo=0.0, hi=1.0),
    ParamSpec('lift_ground_filter_s', 0.0, 'Time constant of the first-order low-pass '
              'on the ground\'s part of the lift\'s deviation (its cylinder\'s own share '
              'is not filtered) [s] (0: none; the chassis already follows the short '
              'waves, which a lift can only amplify above its crossover).', lo=0.0,
              hi=60.0),
    ParamSpec('lift_ground_band_m', 1.0, 'The lift\'s ground filter drops the ground\'s '
              'fast part (what its low-pass removes) only within ± this; beyond it, every '
              'further metre passes at once (a ridge, a riser) [m].', lo=0.0, hi=10.0),
    ParamSpec('lowering_share', 1.0, 'The lift\'s and the wings\' lowering speed limited '
              'to this share of their flow\'s (a lowering restrictor: the command, and the '
              'anti-windup with it, bounded there; the roll and raising keep the flow\'s) '
              '[-] (1: the flow\'s; with no hydraulic limits none).', lo=0.05, hi=1.0),
    ParamSpec('roll_band_m', 0.15, 'Slow band of the roll, as lift_band_m, in metres of '
              'the roll mode at the tip [m] (the wings take a small tilt).', lo=0.0, hi=2.0),
    ParamSpec('band_gain', 0.02, 'Share of a deviation within its slow band that the lift '
              'and roll loops see [-] (1: no band).', lo=0.0, hi=1.0),
    ParamSpec('ground_fit', 'sensors', 'What the loops regulate the boom to: sensors (the '
              'ground at the sensors) or width (the least-squares fit of the boom\'s shapes '
              'over the whole width to the ground interpolated between the sensors by a '
              'natural cubic spline; with every sensor valid, else sensors).',
              choices=GROUND_FITS, read_only=True),
    ParamSpec('width_fit_end_share', 0.0, 'With ground_fit width: the share of the fit\'s '
              'weight on the outermost sensors (half each; the rest spread over the width) '
              '[-] (0: the width alone, which leaves the tips the farthest off).', lo=0.0,
              hi=0.9, read_only=True),
    ParamSpec('roll_sensing', 'heights', 'The roll loop\'s measurement: heights (the '
              'tips\' tilt and the wings\' fold, banded) or imu (the centre frame\'s roll '
              'from its IMU against the ground\'s cross slope, the chassis IMU\'s roll '
              'filtered; the heights\' one while an IMU is silent).', choices=ROLL_SENSING,
              read_only=True),
    ParamSpec('imu_hold_s', 0.1, 'An IMU reading older than this is not used [s].',
              lo=0.001, hi=10.0),
    ParamSpec('slope_filter_s', 1.0, 'Time constant of the first-order filter that takes the '
              'ground\'s cross slope from the chassis IMU\'s roll [s] (the chassis\' own '
              'roll on the roughness filtered out).', lo=0.0, hi=60.0),
    ParamSpec('target_mode', 'soil', 'Target height over: soil (last echo), crop (first echo; '
              'needs canopy cover) or hybrid (mean of both when the canopy echoes).',
              choices=TARGET_MODES),
    ParamSpec('sensitivity', 5, 'Operator sensitivity 1-10: outer gains x 2^((s - 5)/4) '
              '(0.5 at 1, 1 at 5, 2.38 at 10).', lo=1, hi=10),
    ParamSpec('canopy_cover_min', 0.6, 'Crop mode warns below this canopy cover [-] (NORAC: '
              'about 60 %).', lo=0.0, hi=1.0),
    ParamSpec('canopy_separation_m', 0.05, 'A first echo this much shorter than the last is '
              'the canopy\'s [m].', lo=0.0, hi=5.0),
    ParamSpec('canopy_window', 50, 'Readings per sensor the canopy cover is estimated over '
              '(1 s at 50 Hz).', lo=1, hi=100000, read_only=True),
    ParamSpec('manual_speed_m_s', 0.01, 'Cylinder speed of an operator raise / lower [m/s] '
              '(x 10 at a wing\'s reference point).', lo=1e-6, hi=1.0),
    ParamSpec('override_min_height_m', 0.3, 'Floor of an operator override: a move that '
              'lowers part of the boom ends, back to automatic, when a valid sensor under it '
              'reads this or less [m] (0.3: min_setpoint_m\'s default, the lowest target).',
              lo=0.0, hi=10.0),
    ParamSpec('override_timeout_s', 10.0, 'An operator override lasts this long after its '
              'last command, then the loop is automatic again, bumplessly [s] (a latched '
              'command times out; a held switch that repeats it does not).', lo=0.1,
              hi=3600.0),
) + HYDRAULIC_LIMIT_PARAMS + tuple(
    s for s in BOOM_CONTROLLER_PARAMS if s.name in _LOOP_NAMES)


def sensitivity_factor(sensitivity):
    """Outer-gain factor [-] of the operator's ``sensitivity`` (1-10): 2^((s - 5) / 4)."""
    if not 1 <= sensitivity <= 10:
        raise ValueError(f'sensitivity must be in [1, 10], got {sensitivity}')
    return 2.0 ** ((sensitivity - SENSITIVITY_MID) / SENSITIVITY_DOUBLING)


def banded(deviation_m, band_m, gain):
    """A deviation [m] through a slow band: within ±``band_m`` it counts ``gain`` of
    itself, beyond it every further metre counts whole (continuous and odd; with ``gain``
    above 0 zero only at zero, so a loop on it still settles on its target; at 0 a dead
    zone of ±``band_m``)."""
    inner = min(max(deviation_m, -band_m), band_m)
    return gain * inner + (deviation_m - inner)


def select_echo(target_mode, first_m, last_m, separation_m=0.05):
    """The distance [m] a target mode regulates over, from one ping's first and last echoes
    (a sensor that reports one echo gives it as both): 'soil' the last, 'crop' the first,
    'hybrid' their mean when the first is the canopy's (shorter than the last by more than
    ``separation_m``), else the last. Non-finite echoes pass through (REP 117 meanings)."""
    if target_mode == 'soil':
        return last_m
    if target_mode == 'crop':
        return first_m
    if target_mode != 'hybrid':
        raise ValueError(f'target_mode must be one of {TARGET_MODES}, got {target_mode!r}')
    if math.isfinite(first_m) and math.isfinite(last_m) and first_m < last_m - separation_m:
        return 0.5 * (first_m + last_m)
    return last_m


def prioritised_inverse(h, groups):
    """``D`` (k, n) such that ``D d`` is the least-squares ``m`` of ``h m ≈ d`` (h: (n, k))
    where ties are broken by priority: ``groups`` (index tuples, highest priority first);
    among the least-squares solutions the lowest group takes the least norm, then the next
    (lexicographic minimum norm)."""
    h = np.asarray(h, float)
    d = linalg.pinv(h)
    null = linalg.null_space(h)
    for g in reversed(groups):
        if null.shape[1] == 0:
            break
        a = null[list(g), :]
        d = d - null @ (linalg.pinv(a) @ d[list(g), :])
        rest = linalg.null_space(a)
        null = null @ rest
    return d


class ModeDecomposition:
    """The sensors' view of the four modes and its prioritised inverse (module docstring).

    sensor_y_m: lateral positions (n,) [m]; the rest as in :data:`FULL_BOOM_PARAMS`.
    ``effect`` (n, 4) is ``H``; ``side`` (n,) is -1 for a sensor on the left wing, 0 on the
    centre section, +1 on the right wing.
    """

    def __init__(self, sensor_y_m, centre_width_m=4.0, wing_length_m=10.0,
                 reference_lever_m=7.0, ground_fit='sensors', end_share=0.0):
        if ground_fit not in GROUND_FITS:
            raise ValueError(f'ground_fit must be one of {GROUND_FITS}, got {ground_fit!r}')
        if not 0.0 <= end_share < 1.0:
            raise ValueError(f'end_share must be in [0, 1), got {end_share!r}')
        self.ground_fit = ground_fit
        self.end_share = float(end_share)
        self._shape = (centre_width_m / 2.0, reference_lever_m)
        y = np.asarray(sensor_y_m, float).ravel()
        self.half_width_m = centre_width_m / 2.0 + wing_length_m
        if not 1 <= y.size <= 6 or not np.all(np.isfinite(y)) or \
                np.any(np.abs(y) > self.half_width_m + 1e-9):
            raise ValueError(f'1 to 6 sensors on the boom (|y| <= {self.half_width_m} m), '
                             f'got {y.tolist()}')
        if not 0.0 < reference_lever_m <= wing_length_m:
            raise ValueError('0 < reference_lever_m <= wing_length_m')
        self.sensor_y_m = y
        half = centre_width_m / 2.0
        self.effect = self.shapes(y)
        self.side = np.where(y < -half, -1, np.where(y > half, 1, 0))
        # Each wing loop regulates the height at its wing's outermost sensor, as today's
        # loop regulates its sensor's: the fold at the reference point times this lever
        # ratio (1 for a wing without a sensor).
        lever = np.abs(y) - half
        self.wing_point_scale = np.array([
            lever[self.side == s].max() / reference_lever_m if np.any(self.side == s)
            else 1.0 for s in (-1, 1)])
        #: :meth:`serving` with every sensor valid, (4, n) bool.
        self.serving_all = self.serving(np.ones(y.size, bool))
        self._cache = {}

    def shapes(self, y_m):
        """``H`` at lateral positions ``y_m`` (k,) [m]: each mode's height there per metre
        of mode, shape (k, 4)."""
        y = np.asarray(y_m, float).ravel()
        half, lever = self._shape
        return np.stack([np.ones_like(y), y / self.half_width_m,
                         np.clip(-y - half, 0.0, None) / lever,
                         np.clip(y - half, 0.0, None) / lever], axis=1)

    def width_smoother(self, valid):
        """``S`` (n, n): the sensors' deviations mapped to those of the boom's shapes fitted
        over the width, for a validity mask (n,). With ``ground_fit`` 'width' and every
        sensor valid (at least three, at distinct positions): the valid sensors' deviations
        are interpolated across their span by a natural cubic spline (the interpolant of
        least curvature: ground smooth between the sensors), the four modes fitted to it by
        least squares on a grid of :data:`WIDTH_FIT_STEP_M`, and S gives that fit's
        heights at the sensors. Otherwise the identity (the ground at the sensors).
        ``end_share`` of the fit's weight is put on the span's two ends (the outermost
        sensors, half each), the rest spread evenly over the grid: straight wings fitted
        over the width alone leave their tips the farthest off (on the undulating course
        about twice the width's RMS, with the ground known at every nozzle), and the tips
        are where the boom first reaches the ground."""
        valid = np.asarray(valid, bool)
        y = self.sensor_y_m
        n = y.size
        if self.ground_fit != 'width' or not valid.all() or n < 3 or \
                np.unique(y).size != n:
            return np.eye(n)
        order = np.argsort(y)
        lo, hi = y[order[0]], y[order[-1]]
        grid = np.linspace(lo, hi, int(round((hi - lo) / WIDTH_FIT_STEP_M)) + 1)
        # Row j of the spline's basis: the curve through sensor j's unit deviation.
        basis = np.zeros((grid.size, n))
        for j in range(n):
            unit = np.zeros(n)
            unit[order == j] = 1.0
            basis[:, j] = interpolate.CubicSpline(y[order], unit, bc_type='natural')(grid)
        weight = np.full(grid.size, (1.0 - self.end_share) / grid.size)
        weight[[0, -1]] += 0.5 * self.end_share
        root = np.sqrt(weight)[:, None]
        return self.effect @ linalg.pinv(root * self.shapes(grid)) @ (root * basis)

    def _smoother(self, valid):
        """:meth:`width_smoother` of a validity mask, computed once per mask."""
        key = ('smoother', tuple(bool(v) for v in valid))
        if key not in self._cache:
            self._cache[key] = self.width_smoother(np.asarray(key[1], bool))
        return self._cache[key]

    def serving(self, valid):
        """Per loop, the valid sensors that serve it, a (4, n) bool array: a wing's own
        sensors; the lift's centre-section sensors (all of them on a boom without one); the
        roll's, every wing sensor when both wings have one, else none."""
        valid = np.asarray(valid, bool)
        side = self.side
        centre = side == 0
        lift = centre if np.any(centre) else np.ones_like(centre)
        left, right = valid & (side < 0), valid & (side > 0)
        both = left.any() and right.any()
        return np.stack([valid & lift, (left | right) & both, left, right])

    def observed(self, valid):
        """Which loops the valid sensors measure, (4,) bool."""
        return self.serving(valid).any(axis=1)

    def configured(self):
        """Which loops the configured sensors can measure at all, (4,) bool."""
        return self.serving_all.any(axis=1)

    def matrices(self, valid):
        """``(D, P)`` for a validity mask (n,): D (4, n) maps sensor deviations to the
        observed loops' mode deviations (zero rows for the others, zero columns for invalid
        sensors); P (4, 4) is the cylinders' share, ``I - D H`` on the observed loops (zero
        elsewhere). A wing's row of D is the fit of its fold from its own sensors alone,
        scaled to its outermost sensor (``wing_point_scale``), and its row of P is zero: a
        wing measures its own sensors' height over their ground, whatever moved it
        (module docstring)."""
        return self._matrices(valid)[:2]

    def _matrices(self, valid, width=True):
        """``(D, P, observed)`` of a validity mask, computed once per mask; ``width``
        False: without the width fit (the ground at the sensors)."""
        key = (tuple(bool(v) for v in valid), bool(width))
        if key not in self._cache:
            valid = np.asarray(key[0], bool)
            observed = self.observed(valid)
            loops = np.flatnonzero(observed)
            rows = np.flatnonzero(valid)
            d = np.zeros((4, valid.size))
            p = np.zeros((4, 4))
            if loops.size:
                dm, pm = self._fit(rows, loops)
                d[np.ix_(loops, rows)] = dm
                p[np.ix_(loops, loops)] = pm
                for k, side in ((2, -1), (3, 1)):
                    own = np.flatnonzero(valid & (self.side == side))
                    if k in loops:
                        # A wing from its own sensors alone, on the ground under them:
                        # the lift's, the roll's and the chassis' moves included.
                        h = self.effect[own, k]
                        d[k, :] = 0.0
                        d[k, own] = self.wing_point_scale[k - 2] * h / (h @ h)
                        p[k, :] = 0.0
            # The ground as its width fit (identity unless ground_fit is 'width'): the
            # loops see ``d' = H m + S (d - H m)``, the cylinders' share exact.
            smoother = self._smoother(valid) if width else np.eye(valid.size)
            p = p + d @ (np.eye(valid.size) - smoother) @ self.effect
            d = d @ smoother
            self._cache[key] = (d, p, observed)
        return self._cache[key]

    def _fit(self, rows, loops):
        """``(D, I - D H)`` of the prioritised inverse of ``H`` on sensors ``rows`` and
        modes ``loops`` (sorted indices into :data:`LOOPS`)."""
        h = self.effect[np.ix_(rows, loops)]
        groups = [tuple(int(np.flatnonzero(loops == i)[0]) for i in g if i in loops)
                  for g in PRIORITIES]
        dm = prioritised_inverse(h, [g for g in groups if g])
        return dm, np.eye(loops.size) - dm @ h

    def modes(self, deviations_m, valid, cylinder_modes_m):
        """Mode deviations [m] (4,), NaN for a loop not observed: ``D d + P m`` with
        ``deviations_m`` (n,) the sensors' height minus target (anything where invalid)
        and ``cylinder_modes_m`` (4,) the modes the cylinders set. With the width fit, the
        ground's part at the sensors (``d - H m``) is compared with its fit: where the fit
        departs from it by more than :data:`WIDTH_FIT_MAX_DEPARTURE_M` at a sensor, this
        instant's modes are those of the ground at the sensors."""
        valid = np.asarray(valid, bool)
        dev = np.where(valid, np.asarray(deviations_m, float), 0.0)
        m = np.asarray(cylinder_modes_m, float)
        smoother = self._smoother(valid)
        ground = dev - self.effect @ m
        smooth = np.max(np.abs(ground - smoother @ ground)) <= WIDTH_FIT_MAX_DEPARTURE_M
        d_mat, p_mat, observed = self._matrices(valid, smooth)
        out = d_mat @ dev + p_mat @ m
        return np.where(observed, out, np.nan)


@dataclass(frozen=True)
class FullBoomTuning:
    """A validated configuration: ``config`` (every :data:`FULL_BOOM_PARAMS` value),
    ``loops`` (the four BoomTunings, :data:`LOOPS` order), ``decomposition``,
    ``cylinder_gains`` (4,) [m of mode per m of cylinder] and ``rules`` (the sensors'
    SignalRules)."""

    config: dict
    loops: tuple
    decomposition: ModeDecomposition = field(repr=False)
    cylinder_gains: tuple
    rules: SignalRules


def outer_gain_scales(cylinder_gains, roll_gain_scale, wing_gain_scale,
                      sensitivity=SENSITIVITY_MID, wing_gain=LIFT_GAIN):
    """Per loop (:data:`LOOPS`), the factor on the shared outer (kp, ki, kd) [-], shape
    (..., 4): the seed's static loop gain ``wing_gain / g_k`` (g_k: ``cylinder_gains``, (4,)),
    the roll's times ``roll_gain_scale``, the wings' times ``wing_gain_scale`` (scalars or
    arrays of shape (...,)), all times the sensitivity's factor."""
    r, w = np.broadcast_arrays(np.asarray(roll_gain_scale, float),
                               np.asarray(wing_gain_scale, float))
    base = sensitivity_factor(sensitivity) * wing_gain / np.asarray(cylinder_gains, float)
    out = np.broadcast_to(base, r.shape + (4,)).copy()
    out[..., 1] *= r
    out[..., 2:] *= w[..., None]
    return out


def loop_configs(config):
    """The four BoomController parameter dicts (:data:`LOOPS` order) of a full config:
    outer gains scaled by the sensitivity and the mode's static gain (module docstring)."""
    c = merged(FULL_BOOM_PARAMS, dict(config))
    base = {n: c[n] for n in _LOOP_NAMES}
    gains = cylinder_gains(c)
    scales = outer_gain_scales(gains, c['roll_gain_scale'], c['wing_gain_scale'],
                               c['sensitivity'], c['wing_gain'])
    limits = boom_hydraulics_from_config(c)
    out = []
    for k, (name, g, scale) in enumerate(zip(LOOPS, gains, scales.tolist())):
        loop = dict(base, kp=base['kp'] * scale, ki=base['ki'] * scale, kd=base['kd'] * scale)
        if limits is not None:      # the plant's limits: the loop's real saturation
            cyl = limits.cylinders[k]
            lowering = 1.0 if name == 'roll' else c['lowering_share']
            loop.update(cylinder_speed_up_m_s=cyl.speed_up_m_s,
                        cylinder_speed_down_m_s=lowering * cyl.speed_down_m_s,
                        stroke_min_m=cyl.stroke_min_m, stroke_max_m=cyl.stroke_max_m)
        else:
            loop.update(stroke_min_m=c['cylinder_min_m'], stroke_max_m=c['cylinder_max_m'])
        if not c['cylinder_min_m'] <= loop['stroke_min_m'] < loop['stroke_max_m'] <= \
                c['cylinder_max_m']:
            raise ValueError(f'{name}: the stroke [{loop["stroke_min_m"]}, '
                             f'{loop["stroke_max_m"]}] m must lie within the plausible '
                             f'cylinder positions [cylinder_min_m, cylinder_max_m] = '
                             f'[{c["cylinder_min_m"]}, {c["cylinder_max_m"]}] m')
        if name == 'lift':          # the seed's raises, at the centre
            for n in ('safe_raise_m', 'safe_raise_speed_m_s', 'too_close_raise_speed_m_s'):
                loop[n] = min(base[n] * c['wing_gain'] / g, _PARAM_HI[n])
        elif name == 'roll':        # a roll has no up: the fault holds it
            loop['safe_raise_m'] = 0.0
        out.append(loop)
    return out


_PARAM_HI = {s.name: s.hi for s in BOOM_CONTROLLER_PARAMS}


def cylinder_gains(config):
    """Static metres of each mode per metre of its cylinder (:data:`LOOPS` order)."""
    half = config['centre_width_m'] / 2.0 + config['wing_length_m']
    return (config['lift_ratio'], config['roll_gain_rad_m'] * half, config['wing_gain'],
            config['wing_gain'])


@dataclass
class FullBoomStep:
    """One control instant: ``voltages_v`` (4,) the valve commands [V] in :data:`LOOPS`
    order; ``steps`` the loops' BoomSteps (mode 'manual' under an override, 'unmeasured'
    when no sensor serves it); ``mode_errors_m`` (4,) the decomposed mode deviations [m]
    (NaN when not observed); ``valid`` (n,) which sensors were used; ``override`` per loop
    (None: automatic)."""

    voltages_v: np.ndarray
    steps: tuple
    mode_errors_m: np.ndarray
    valid: np.ndarray
    override: tuple


class FullBoomController(Reconfigurable):
    """The four cascades on the decomposed modes, with their inputs, failover, override and
    health. ``config``: :data:`FULL_BOOM_PARAMS` values by name; ``start_ns``: when the loop
    starts (a sensor never heard from is as old as the time since) [ns]."""

    def __init__(self, config=None, start_ns=0):
        tuning = self.prepare(config or {})
        self.tuning = tuning
        self.loops = tuple(BoomController(t.config) for t in tuning.loops)
        n = tuning.decomposition.sensor_y_m.size
        window = tuning.config['canopy_window']
        self.sensors = tuple(Conditioner(tuning.rules) for _ in range(n))
        self.cylinders = tuple(Conditioner(cylinder_rules(tuning.config)) for _ in LOOPS)
        self._canopy = [np.zeros(window, bool) for _ in range(n)]
        self._canopy_count = [0] * n
        self._start_ns = int(start_ns)
        self._override = [None] * 4
        self._lift_settled_s = math.inf     # time within the settle band; inf: banded
        self._step_left_m = 0.0             # the target change the lift has still to make
        self._step_seen = True              # the lift has seen the last change
        self._lift_started = False          # the lift has regulated on a reading
        self._lift_mean = None              # its low-passed deviation while settling [m]
        self._lift_linear_s = 0.0           # its time settling linearly, observed [s]
        self._lift_banded = False           # the lift was banded at the last instant
        # Since the last instant: the target's change [m] and the slow bands' settings
        # before a reconfiguration (None: unchanged), for the loops' bumpless rebase.
        self._target_jump = 0.0
        self._bands_before = None
        self._manual_ref = [None] * 4
        self._override_since = [None] * 4   # the first control instant of the command [ns]
        self._override_events = [set() for _ in LOOPS]  # limits met since the last health
        self._stepped = [False] * 4
        self._last_cyl = np.zeros(4)
        self._had_cylinder = [False] * 4
        self._modes_seen = [set() for _ in LOOPS]
        self._too_close = [TooClose() for _ in range(n)]
        self._implausible = [None] * 4          # (stamp_ns, position m) refused as such
        #: Episodes since the start per loop: holds for a lost height, too-close raises.
        self.episodes = {name: {'hold_no_height': 0, 'too_close_raise': 0} for name in LOOPS}
        self._imu = {body: None for body in IMU_BODIES}     # (stamp_ns, roll rad) in use
        # Readings offered, not yet stamped before a control instant (the timing rule).
        self._imu_pending = {body: [] for body in IMU_BODIES}
        self._slope = None                  # (stamp_ns, filtered chassis roll rad)
        self._lift_ground = None            # the lift's low-passed ground part [m]
        self.last = None

    @property
    def config(self):
        """The parameter values in use."""
        return self.tuning.config

    @staticmethod
    def prepare(config):
        """Validate ``config`` (ValueError with the reason) and return its
        :class:`FullBoomTuning`."""
        c = merged(FULL_BOOM_PARAMS, dict(config))
        decomposition = ModeDecomposition(c['sensor_y_m'], c['centre_width_m'],
                                          c['wing_length_m'], c['reference_lever_m'],
                                          c['ground_fit'], c['width_fit_end_share'])
        loops = tuple(BoomController.prepare(lc) for lc in loop_configs(c))
        cylinder_rules(c)
        rules = SignalRules('height reading', 'm', lo=c['height_min_m'], hi=c['height_max_m'],
                            max_rate_per_s=c['height_max_rate_m_s'],
                            max_skew_s=c['max_stamp_skew_s'])
        return FullBoomTuning(c, loops, decomposition, cylinder_gains(c), rules)

    def apply(self, tuning):
        """Switch to a prepared :class:`FullBoomTuning` between two steps, bumplessly (each
        loop's BoomController.apply; new slow bands move what the lift and the roll are
        fed, which their integrators and derivatives take over at the next instant:
        :meth:`_rebase`); the sensor layout is read-only."""
        if tuple(tuning.config['sensor_y_m']) != tuple(self.config['sensor_y_m']) or \
                tuning.config['canopy_window'] != self.config['canopy_window']:
            raise ValueError('sensor_y_m and canopy_window are read-only')
        before = self.target_m
        bands = _bands(self.config)
        for ctrl, t in zip(self.loops, tuning.loops):
            ctrl.apply(t)
        self._target_changed(before)
        if _bands(tuning.config) != bands and self._bands_before is None:
            self._bands_before = bands
        for cond in self.sensors:
            cond.reconfigure(tuning.rules)
        for cond in self.cylinders:
            cond.reconfigure(cylinder_rules(tuning.config))
        self.tuning = tuning

    # --- inputs -------------------------------------------------------------------------

    def set_target(self, height_m):
        """The target height [m] over the target mode's surface, clamped to the limits;
        returns the one in use."""
        before = self.target_m
        for ctrl in self.loops:
            ctrl.set_setpoint(height_m)
        self._target_changed(before)
        return self.target_m

    def _target_changed(self, before):
        """A target now other than ``before`` [m] (set, or a reconfigured
        ``height_setpoint_m``) is the operator's change: the lift takes it whole."""
        if self.target_m != before:
            self._settle()
            self._target_jump += self.target_m - before
            self._step_left_m += self.target_m - before
            self._step_seen = False

    @property
    def target_m(self):
        """The target height in use [m]."""
        return self.loops[0].setpoint_m

    def on_echoes(self, index, now_ns, stamp_ns, first_m, last_m=None):
        """Offer sensor ``index``'s ping: its first and last echo distances [m] (REP 117
        ±Inf / NaN; ``last_m`` None when the sensor reports one echo). The target mode picks
        the distance (:func:`select_echo`); None when it is kept, else the reason."""
        c = self.config
        if last_m is None:
            last_m = first_m
        elif math.isfinite(first_m) and math.isfinite(last_m):
            k = self._canopy_count[index] % c['canopy_window']
            self._canopy[index][k] = first_m < last_m - c['canopy_separation_m']
            self._canopy_count[index] += 1
        value = select_echo(c['target_mode'], first_m, last_m, c['canopy_separation_m'])
        cond = self.sensors[index]
        if not math.isfinite(value):        # no distance: REP 117's reason, counted
            reason = cond.refuse(rep117_reason(value, -math.inf, math.inf))
        else:
            reason = cond.offer(now_ns, stamp_ns, value)
        self._too_close[index].reading(reason or 'kept', stamp_ns, value, c['height_min_m'],
                                       c['height_max_rate_m_s'], c['height_hold_s'])
        return reason

    def on_imu(self, body, now_ns, stamp_ns, roll_rad):
        """Offer an IMU's roll [rad] (> 0 right side up) of ``body`` ('frame' or 'chassis');
        None when it is kept, else the reason. A kept reading is used from the first
        control instant after its stamp; the chassis' feeds the cross slope's filter (first
        order, ``slope_filter_s``, exact for readings held between stamps)."""
        if body not in IMU_BODIES:
            raise ValueError(f'body must be one of {IMU_BODIES}, got {body!r}')
        roll = float(roll_rad)
        if not (math.isfinite(roll) and abs(roll) <= IMU_MAX_ROLL_RAD):
            return f'{body} IMU roll {roll!r} rad is not plausible'
        pending = self._imu_pending[body]
        last = pending[-1] if pending else self._imu[body]
        if last is not None and stamp_ns <= last[0]:
            return f'{body} IMU reading not newer than the last'
        self._imu_pending[body].append((int(stamp_ns), roll))
        return None

    def _take_imus(self, t_ns):
        # The readings stamped strictly before t_ns come into use, in order (the chassis'
        # through the cross slope's filter), as every input at a control instant does.
        tau = self.config['slope_filter_s']
        for body, pending in self._imu_pending.items():
            while pending and pending[0][0] < t_ns:
                stamp, roll = pending.pop(0)
                self._imu[body] = (stamp, roll)
                if body != 'chassis':
                    continue
                if self._slope is None or tau == 0.0:
                    self._slope = (stamp, roll)
                else:
                    a = math.exp(-(stamp - self._slope[0]) / 1e9 / tau)
                    self._slope = (stamp, a * self._slope[1] + (1.0 - a) * roll)

    def imu_roll_mode(self, t_ns):
        """The roll mode's deviation from the IMUs [m at the tip]: ``half_width (φ_frame -
        slope)``, the frame's roll over the filtered chassis roll; None unless the
        ``roll_sensing`` is imu and both IMUs are fresh (``imu_hold_s``). It uses the
        readings stamped strictly before ``t_ns`` (those after wait for a later instant)."""
        c = self.config
        self._take_imus(t_ns)
        if c['roll_sensing'] != 'imu' or self._slope is None:
            return None
        hold_ns = c['imu_hold_s'] * 1e9
        if any(r is None or t_ns - r[0] > hold_ns for r in self._imu.values()):
            return None
        half = 0.5 * c['centre_width_m'] + c['wing_length_m']
        return half * (self._imu['frame'][1] - self._slope[1])

    def too_close(self, t_ns):
        """(n,) bool: each sensor reads too close at ``t_ns`` [ns]
        (:class:`~sprayer_control.boom.supervisor.TooClose`, within ``height_timeout_s``)."""
        timeout = self.config['height_timeout_s']
        return np.array([close(t_ns, timeout) for close in self._too_close], bool)

    def on_cylinders(self, now_ns, stamp_ns, positions_m):
        """Offer the four cylinder positions [m] (:data:`LOOPS` order; None for one not
        read); returns the reasons (None where kept)."""
        out = []
        for k, (cond, x) in enumerate(zip(self.cylinders, positions_m)):
            out.append(None if x is None else cond.offer(now_ns, stamp_ns, x))
            self._had_cylinder[k] |= x is not None and out[-1] is None
            if out[-1] == 'implausible':
                self._implausible[k] = (int(stamp_ns), float(x))
            elif out[-1] is None and x is not None:
                self._implausible[k] = None
        return out

    def canopy_cover(self, index):
        """Fraction of sensor ``index``'s recent two-echo readings whose first echo was the
        canopy's; NaN before any."""
        n = min(self._canopy_count[index], self.config['canopy_window'])
        return float(self._canopy[index][:n].mean()) if n else math.nan

    def override(self, loop, command):
        """Operator command for ``loop`` (a name of :data:`LOOPS` or 'all'): 'raise',
        'lower', 'stop' (hold where it is) or None (back to automatic, bumplessly). A
        command lasts ``override_timeout_s`` from the first control instant after it (a
        repeated command starts it again)."""
        if command is not None and command not in OVERRIDES:
            raise ValueError(f'command must be one of {OVERRIDES} or None, got {command!r}')
        if loop != 'all' and loop not in LOOPS:
            raise ValueError(f'loop must be one of {LOOPS} or all, got {loop!r}')
        for k in (range(4) if loop == 'all' else [LOOPS.index(loop)]):
            if command is None:
                self._end_override(k)
            self._override[k] = command
            self._override_since[k] = None

    def _end_override(self, k):
        """Loop ``k`` automatic again (the operator's release, the floor, the time limit):
        it engages from the reference the operator left."""
        if k == 0 and self._override[k] is not None:
            # The operator left the boom off its target: the lift's to make up, linear
            # until it has settled, as after a target change.
            self._settle()
        self._override[k] = self._manual_ref[k] = None

    # --- the control instant ------------------------------------------------------------

    def control(self, t_ns):
        """One control instant at ``t_ns`` [ns] with the newest samples stamped before it;
        returns the :class:`FullBoomStep`."""
        t = self.tuning
        c = t.config
        dec = t.decomposition
        n = dec.sensor_y_m.size
        heights = np.full(n, np.nan)
        ages = np.full(n, (t_ns - self._start_ns) / 1e9)
        for i, cond in enumerate(self.sensors):
            s = cond.latest(t_ns)
            if s is not None:
                heights[i], ages[i] = s.value, (t_ns - s.stamp_ns) / 1e9
        valid = np.isfinite(heights) & (ages <= c['height_hold_s'])
        cyl = [None] * 4
        for k, cond in enumerate(self.cylinders):
            s = cond.latest(t_ns)
            if s is not None:
                cyl[k] = s.value
                self._last_cyl[k] = s.value
        target = self.target_m
        cylinder_modes = np.asarray(t.cylinder_gains) * self._last_cyl
        modes = dec.modes(heights - target, valid, cylinder_modes)
        fed = modes.copy()          # what the loops regulate: the slow loops' banded
        lift = modes[0]
        q_before = self._step_left_m - self._target_jump    # the last instant's
        if not (self._lift_started or math.isnan(lift) or self._step_left_m) and \
                self._step_seen and 0.0 < c['lift_band_m'] < abs(lift):
            # The boom starts beyond the lift's slow band from the target (the node's
            # target from its file, the boom where it was left): a change the lift makes,
            # as the operator's.
            self._step_left_m = -float(lift)
            self._settle()
        # The wings leave a target change to the lift: they regulate to the target less
        # what the lift has still to make of it, which only shrinks, to 0 (the lift's
        # overshoot is the wings' again).
        q = self._step_left_m
        if q and not math.isnan(lift):
            q = math.copysign(min(abs(q), max(0.0, -lift * math.copysign(1.0, q))), q)
            if not (self._step_seen or self._lift_started) and abs(q) <= c['lift_band_m']:
                # Before the lift has regulated, what is left of the change when it first
                # sees it is within its slow band (a target set where the boom stands: the
                # sensors' noise and the ground): the wings take it, the lift stays banded.
                # Linear for the settle time it would only answer the ground, and hold on
                # the slow band for minutes what it took. Once it has regulated, a change
                # is the operator's, however small: the lift makes it.
                q, self._lift_settled_s = 0.0, LIFT_SETTLE_S
            self._step_seen = True
            self._step_left_m = q
        if q:
            fed[2:] = dec.modes(heights - target + q, valid, cylinder_modes)[2:]
        if self._lift_settled_s < LIFT_SETTLE_S:
            self._settling(None if q else lift)
        fed[0] = self._lift_filtered(fed[0], cylinder_modes[0], target)
        imu_roll = self.imu_roll_mode(t_ns)
        if imu_roll is not None:            # the IMUs' roll, linear: no band
            modes[1] = fed[1] = imu_roll
        slow = fed[:2].copy()               # the lift's and the roll's before their bands
        lift_banded = self._lift_settled_s >= LIFT_SETTLE_S
        fed[:2] = _slow_banded(slow, _bands(c), lift_banded, imu_roll is not None)
        rebase = self._rebase(fed, slow, lift_banded, imu_roll is not None, q_before,
                              heights, valid, cylinder_modes)
        self._lift_banded = lift_banded
        # A loop's height age: its newest serving sensor's (the roll: the older side's).
        serving_all = dec.serving_all
        configured = dec.configured()
        close = self.too_close(t_ns)
        steps = []
        for k, ctrl in enumerate(self.loops):
            if self._override[k] is not None and (self._override_expired(k, t_ns) or
                                                  self._at_floor(k, heights, valid)):
                self._end_override(k)
            if self._override[k] is not None:
                steps.append(self._restricted(k, self._manual(k, cyl[k], target)))
                continue
            if cyl[k] is None and self._implausible[k] is not None and \
                    t_ns - self._implausible[k][0] <= ctrl.tuning.cylinder_timeout_s * 1e9:
                steps.append(self._implausible_cylinder(k, target))
                continue
            if not configured[k]:
                ctrl.release()
                steps.append(_unmeasured(ctrl, target))
                continue
            if k == 1 and imu_roll is not None:
                age = max(t_ns - r[0] for r in self._imu.values()) / 1e9
            elif k == 1:
                age = max(ages[serving_all[k] & (dec.side < 0)].min(),
                          ages[serving_all[k] & (dec.side > 0)].min())
            else:
                age = ages[serving_all[k]].min()
            h = None if math.isnan(fed[k]) else target + float(fed[k])
            if rebase is not None:
                ctrl.shift_measurement(float(rebase[0][k]))
                ctrl.shift_measurement(float(rebase[1][k]), proportional=True)
            # Too close: the lift and a wing raise at once for a sensor they serve (the
            # roll has no up: it goes on with the sensors left, or holds).
            raise_now = k != 1 and bool(np.any(close & serving_all[k]))
            steps.append(self._restricted(k, ctrl.step(h, cyl[k], max(float(age), 0.0),
                                                       too_close=raise_now)))
            self._stepped[k] = cyl[k] is not None
            self._lift_started |= k == 0 and h is not None and cyl[k] is not None
        for k, (seen, s) in enumerate(zip(self._modes_seen, steps)):
            last_mode = self.last.steps[k].mode if self.last is not None else None
            if s.mode in self.episodes[LOOPS[k]] and s.mode != last_mode:
                self.episodes[LOOPS[k]][s.mode] += 1
            seen.add(s.mode)
            if s.limit is not None:
                seen.add(f'limit_{s.limit}')
            if s.mode == 'stop_no_cylinder' and self._had_cylinder[k]:
                seen.add('cylinder_lost')
        self.last = FullBoomStep(np.array([s.voltage_v for s in steps]), tuple(steps), modes,
                                 valid, tuple(self._override))
        return self.last

    def _restricted(self, k, step):
        """Loop ``k``'s step with its command bounded at the lowering restrictor's speed
        (``lowering_share`` below 1: the lift and the wings lower at most at that share of
        the flow's speed, which their anti-windup already takes as their limit)."""
        ctrl = self.loops[k]
        if k == 1 or self.config['lowering_share'] >= 1.0 or \
                ctrl.tuning.cylinder_speed_down_m_s <= 0.0:
            return step
        lo = ctrl.tuning.command_limits_v[0]
        if step.voltage_v >= lo:
            return step
        ctrl.voltage_v = lo
        return replace(step, voltage_v=lo, saturated=True, limit=step.limit or 'speed')

    def _rebase(self, fed, slow, lift_banded, imu_roll, q_before, heights, valid,
                cylinder_modes):
        """After a target change or a reconfiguration of the slow bands, what of each
        loop's fed height's jump since the last instant is theirs, not the boom's: None
        if neither, else ``(by_target, by_bands)`` (4,) [m] each, the heights the loops
        are fed now less those the last instant's target (and wings' share of the change,
        ``q_before``) and bands would give on the same measurements. The first moves the
        loops' derivative memory (a banded roll's or lift's fed height, or a wing's while
        the lift makes the change, moves with the target: a derivative kick), the second
        also their integrators (bumpless, as ``apply`` promises: at band gain 0 a lift
        2.5 cm off made linear otherwise moved its reference by its whole P answer)."""
        jump, bands = self._target_jump, self._bands_before
        self._target_jump, self._bands_before = 0.0, None
        if not jump and bands is None:
            return None
        c = self.config
        by_target, by_bands = np.zeros(4), np.zeros(4)
        # The last instant's target and shares on this instant's measurements: the lift's
        # and the wings' deviations larger by the change, the roll's (a tilt) the same.
        old = slow + (jump, 0.0)
        old_fed = _slow_banded(old, bands or _bands(c), self._lift_banded, imu_roll)
        if bands is not None:       # the new bands on the same deviations, the same state
            by_bands[:2] = _slow_banded(old, _bands(c), self._lift_banded, imu_roll) - old_fed
        if jump:
            by_target[:2] = jump + fed[:2] - old_fed - by_bands[:2]
            wings = self.tuning.decomposition.modes(heights - self.target_m + jump +
                                                    q_before, valid, cylinder_modes)[2:]
            by_target[2:] = jump + fed[2:] - wings
        return np.nan_to_num(by_target), np.nan_to_num(by_bands)

    def _settle(self):
        """The lift linear from now until it has settled (:meth:`_settling`)."""
        self._lift_settled_s, self._lift_mean, self._lift_linear_s = 0.0, None, 0.0

    def _settling(self, lift_m):
        """One control instant of the lift's settling on its deviation ``lift_m`` [m]
        (unbanded; NaN or None: not observed, or a change still to make, which starts it
        again): its time within ±:data:`LIFT_SETTLE_M`, low-passed, counts towards
        :data:`LIFT_SETTLE_S`, any instant outside starts the count again; after
        :data:`LIFT_SETTLE_MAX_S` of such instants it has settled whatever the count."""
        if lift_m is None or math.isnan(lift_m):
            self._settle()
            return
        ts = self.loops[0].tuning.sample_time_s
        self._lift_linear_s += ts
        if self._lift_linear_s >= LIFT_SETTLE_MAX_S:
            self._lift_settled_s = LIFT_SETTLE_S
            return
        a = math.exp(-ts / LIFT_SETTLE_FILTER_S)
        mean = lift_m if self._lift_mean is None else \
            a * self._lift_mean + (1.0 - a) * lift_m
        self._lift_mean = mean
        self._lift_settled_s = self._lift_settled_s + ts if abs(mean) <= LIFT_SETTLE_M \
            else 0.0

    def _lift_filtered(self, lift_m, cylinder_m, target_m):
        """The lift's deviation [m] with its ground's part low-passed (first order,
        ``lift_ground_filter_s``; 0: as measured), what the low-pass takes away dropped
        within ±``lift_ground_band_m`` only. The deviation is ``m + g`` (``e = m + D g``):
        the lift cylinder's own share ``m`` (``cylinder_m``, from its position: exact) and
        the ground's ``g`` (the ground under the boom, the mount's heave, the sensors'
        noise). Only ``g`` is filtered, so the loop's own path is not delayed and its
        margins are the linear loop's; the filter keeps the lift from answering the short
        waves the chassis already follows, which it can only amplify above its
        crossover. ``g`` is filtered as a height over the target, so a target change
        passes at once. NaN (the lift not observed) restarts the filter."""
        c = self.config
        if math.isnan(lift_m) or c['lift_ground_filter_s'] <= 0.0:
            # Switched off, switched on again it starts from the ground then, not from the
            # ground it last saw.
            self._lift_ground = None
            return lift_m
        ground = lift_m - cylinder_m + target_m
        if self._lift_ground is None:
            self._lift_ground = ground
        else:
            a = math.exp(-self.loops[0].tuning.sample_time_s / c['lift_ground_filter_s'])
            self._lift_ground = a * self._lift_ground + (1.0 - a) * ground
        band = c['lift_ground_band_m']
        return lift_m - min(max(ground - self._lift_ground, -band), band)

    def _override_expired(self, k, t_ns):
        """Whether loop ``k``'s command has lasted ``override_timeout_s`` at ``t_ns``
        [ns] (its first control instant starts it); noted for the health."""
        since = self._override_since[k]
        if since is None:
            self._override_since[k] = since = t_ns
        if t_ns - since < self.config['override_timeout_s'] * 1e9:
            return False
        self._override_events[k].add(f'{self._override[k]} timed out after '
                                     f'{self.config["override_timeout_s"]:g} s: automatic')
        self._override_since[k] = None
        return True

    def _at_floor(self, k, heights, valid):
        """Whether loop ``k``'s command lowers part of the boom (the lift or a wing
        lowered, the roll either way) where a valid sensor reads ``override_min_height_m``
        or less: then it ends, and the loop regulates the target again (a hold would let
        the suspension's roll swing on below the floor). A move that lowers with no valid
        sensor under it goes on, noted for the health: only the time limit bounds it."""
        rate = OVERRIDE_RATES[self._override[k]]
        if not (rate < 0.0 if k != 1 else rate != 0.0):      # a roll lowers one side
            return False
        under = (rate * self.tuning.decomposition.effect[:, k] < 0.0) & valid
        floor = self.config['override_min_height_m']
        command = self._override[k]
        if not under.any():
            self._override_events[k].add(f'{command} with no valid height below it: '
                                         f'lowering blind')
            return False
        i = int(np.flatnonzero(under)[np.argmin(heights[under])])
        if heights[i] > floor:
            return False
        self._override_events[k].add(f'{command} ended at the {floor:g} m floor (sensor {i} '
                                     f'read {heights[i]:.2f} m): automatic')
        return True

    def _implausible_cylinder(self, k, target):
        """Loop ``k``'s cylinder reads outside its plausible range: its position is
        unknown, so the valve drives it back towards the stroke at the fault raise's speed
        (below the range: up, the boom raised; above: held, 0 V, the boom is high; the
        roll: towards the middle either way). The loop re-engages from the cylinder once a
        reading is plausible again."""
        ctrl = self.loops[k]
        lt = ctrl.tuning
        ctrl.release()
        below = self._implausible[k][1] < lt.config['cylinder_min_m']
        speed = lt.safe_raise_speed_m_s if lt.safe_raise_speed_m_s > 0 else 0.01
        if k == 1:
            v = speed / lt.speed_gain_m_s_v * (1.0 if below else -1.0)
        else:
            v = speed / lt.speed_gain_m_s_v if below else 0.0
        lo, hi = lt.command_limits_v
        v = min(max(v, lo), hi)
        ctrl.voltage_v, ctrl.mode = v, 'cylinder_implausible'
        return BoomStep(v, ctrl.cylinder_ref_m, False, target, None, 'cylinder_implausible')

    def _manual(self, k, cylinder_m, target):
        """The operator's command on loop ``k``: a reference ramp through the inner P."""
        ctrl = self.loops[k]
        lt = ctrl.tuning
        if self._manual_ref[k] is None:
            ref = ctrl.cylinder_ref_m
            if not (self._stepped[k] and math.isfinite(ref)):
                ref = cylinder_m if cylinder_m is not None else self._last_cyl[k]
            self._manual_ref[k] = ref
        rate = OVERRIDE_RATES[self._override[k]]
        ref = self._manual_ref[k] + rate * self.config['manual_speed_m_s'] * lt.sample_time_s
        ref = min(max(ref, lt.config['cylinder_min_m']), lt.config['cylinder_max_m'])
        self._manual_ref[k] = ref
        if cylinder_m is None:
            v, sat = 0.0, False
        else:
            raw = lt.kph * (ref - cylinder_m)
            v = min(max(raw, lt.valve_min_v), lt.valve_max_v)
            sat = v != raw
        # The loop takes over from here: its re-engagement starts at this reference.
        ctrl.cylinder_ref_m, ctrl.voltage_v, ctrl.mode = ref, v, 'manual'
        return BoomStep(v, ref, sat, target, None, 'manual')

    # --- health -------------------------------------------------------------------------

    def health(self, t_ns):
        """The verdict on the steps since the last call (which starts a new window), for
        /diagnostics: ERROR while a loop raises for a lost height or has lost its cylinder,
        WARN while one holds, is overridden (with its limits met: the floor, lowering blind,
        the time limit), does not track its target (``not_tracking``), a sensor is invalid
        or crop mode lacks cover."""
        c = self.config
        values = {'target_m': self.target_m, 'target_mode': c['target_mode'],
                  'sensitivity': c['sensitivity']}
        level, message = OK, 'controlling'
        last = self.last
        problems = []
        for k, (name, seen) in enumerate(zip(LOOPS, self._modes_seen)):
            if 'cylinder_implausible' in seen:
                x = self._implausible[k][1] if self._implausible[k] else math.nan
                problems.append((ERROR, f'{name}: cylinder position {x:.3g} m implausible, ' +
                                 ('back to the middle' if name == 'roll' else
                                  'raising' if x < c['cylinder_min_m'] else 'held')))
            elif 'fault_raise' in seen:
                problems.append((ERROR, f'{name}: height lost, ' +
                                 ('held' if name == 'roll' else 'raising')))
            elif 'too_close_raise' in seen:
                problems.append((WARN, f'{name}: too close to the ground, raising'))
            elif 'stop_no_cylinder' in seen:
                problems.append((ERROR if 'cylinder_lost' in seen else WARN,
                                 f'{name}: valve stopped, no cylinder position'))
            elif 'hold_no_height' in seen:
                problems.append((WARN, f'{name}: holding, no valid height'))
            elif 'manual' in seen and not self._override_events[k]:
                problems.append((WARN, f'{name}: operator override'))
            elif 'limit_stroke' in seen:
                problems.append((WARN, f'{name}: cylinder at its end stop'))
            if self._override_events[k]:        # its limits, whatever else the loop did
                problems.append((WARN, f'{name}: operator override ' +
                                 ', '.join(sorted(self._override_events[k]))))
            ctrl = self.loops[k]
            tracking_lost = ctrl.not_tracking and ctrl.mode == 'control'
            if tracking_lost:
                problems.append((WARN, f'{name}: not tracking the target (off by more than '
                                 f'{ctrl.tuning.tracking_tolerance_m:g} m for '
                                 f'{ctrl.tuning.tracking_delay_s:g} s)'))
            values[f'{name}_not_tracking'] = bool(tracking_lost)
            values[f'{name}_override'] = self._override[k] or 'automatic'
            values[f'{name}_override_events'] = '; '.join(sorted(self._override_events[k]))
            self._override_events[k].clear()
            values[f'{name}_modes'] = ', '.join(sorted(
                m for m in seen - {'cylinder_lost'} if not m.startswith('limit_')))
            values[f'{name}_limits'] = ', '.join(sorted(
                m[6:] for m in seen if m.startswith('limit_')))
            for mode, count in self.episodes[name].items():
                values[f'{name}_{mode}_count'] = count
            if last is not None:
                values[f'{name}_valve_v'] = float(last.voltages_v[k])
                values[f'{name}_error_m'] = float(last.mode_errors_m[k])
            seen.clear()
        if last is None:
            problems.append((WARN, 'no control step in the last period'))
        close = self.too_close(t_ns)
        for i, cond in enumerate(self.sensors):
            ok = bool(last.valid[i]) if last is not None else False
            values[f'sensor{i}_valid'] = ok
            values[f'sensor{i}_too_close'] = bool(close[i])
            values[f'sensor{i}_rejected'] = cond.rejected_total()
            if last is not None and not ok:
                problems.append((WARN, f'sensor {i} at y = {c["sensor_y_m"][i]:g} m lost'))
            cover = self.canopy_cover(i)
            values[f'sensor{i}_canopy_cover'] = cover
            if c['target_mode'] == 'crop' and cover < c['canopy_cover_min']:
                problems.append((WARN, f'crop mode: canopy cover {100 * cover:.0f} % at '
                                 f'sensor {i}'))
        if problems:
            level = max(p[0] for p in problems)
            message = '; '.join(p[1] for p in problems if p[0] == level)
        return Health(level, message, values)


def _bands(config):
    """The slow bands' settings of a configuration: (lift_band_m, roll_band_m,
    band_gain)."""
    return config['lift_band_m'], config['roll_band_m'], config['band_gain']


def _slow_banded(slow, bands, lift_banded, imu_roll):
    """The lift's and the roll's fed deviations [m] (2,) from their deviations ``slow``
    (2,) through the slow bands ``bands`` (:func:`_bands`): the lift's only once it is
    banded (``lift_banded``), the roll's unless it is the IMUs' (``imu_roll``: linear);
    NaN passes."""
    lift_band, roll_band, gain = bands
    return np.array([banded(slow[0], lift_band, gain) if lift_banded else slow[0],
                     slow[1] if imu_roll else banded(slow[1], roll_band, gain)])


def _unmeasured(ctrl, target):
    return BoomStep(0.0, ctrl.cylinder_ref_m, False, target, None, 'unmeasured')
