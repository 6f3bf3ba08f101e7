"""A field crossing of the full boom, ROS-free, scored as the field scores it.

The sprayer on four wheels (:mod:`sprayer_sim.field.vehicle`, default
:class:`~sprayer_sim.field.vehicle.VehicleParams`) drives from its settled rest at the
origin, heading +x, over a field surface (:mod:`sprayer_sim.field.surface`): straight
(:class:`~sprayer_sim.field.vehicle.StraightPath`), or into a circle of its rear axle
centre (:class:`~sprayer_sim.field.vehicle.TurnPath`, radius > 0 turning right, entered at
t = 0 from straight running: the lateral acceleration v²/R steps in and rolls the chassis
outwards, which the mount passes to the boom's suspension), carrying the
full boom (:class:`~sprayer_sim.plants.full_boom.FullBoom`) at its mount, under one of
three controllers, in the loop of :func:`~sprayer_sim.loops.full_boom_loop.
simulate_full_boom` (plant and controller every 10 ms, sensors every 20 ms, the node
graph's timing). The nozzles' heights are scored by :mod:`sprayer_sim.loops.boom_scores`.

* Terrains (:func:`field_surface`): 'random', ISO 8608 class D roughness
  (:class:`~sprayer_sim.field.surface.IsoRoughness`, seeded); 'ridge', seed 001's contour
  ridge, 1 m high and 6 m across, crossed at 30 degrees (the left side first) on an
  otherwise flat field, its near edge through the left wheel track :data:`RIDGE_X_M` ahead;
  the courses of docs/boom-field-courses.md: 'undulating' (waves 20-200 m long, 3 % RMS
  slope, seeded), 'terraces' (three 0.5 m bench terraces met at 30 degrees) and
  'side_slope' (level ground into a 7 % cross slope), run over :data:`COURSE_LENGTH_M`.
* The vehicle is simulated first, every :data:`STEP_S` (:class:`Crossing`): the mount's
  height over its rest, roll and pitch feed the boom (the roll held over a plant step is
  the mean of the linearly interpolated roll over it). The boom's points lie in the field
  frame at the mount's position and heading: a point y right of the boom's centre seen
  x_ahead ahead of the nozzle line is at ``body (-mount_behind_rear + x_ahead, y)`` of the
  rear axle, so in a turn the boom sweeps with the heading, the outer wing on the larger
  circle. The ground under the nozzles, the sensors (their look-ahead) and the wing tips
  is evaluated once per vehicle sample for the whole run (the random surface costs about
  13 us a point, shared by every controller of a crossing) and interpolated linearly in
  time between samples; any other point is evaluated where asked.
* The boom: FullBoom at dt 10 ms (its zero-order hold is exact for any dt), its centre at
  the target height over level ground with the cylinders at 0, the default three sensors
  (left tip, centre, right tip) with 5 mm noise, seeded from the run's seed.
* Controllers (:data:`CONTROLLERS`): 'full', the
  :class:`~sprayer_control.boom.full_controller.FullBoomController`; 'per_wing', today's
  single-wing loop on each wing from its tip sensor, the lift and roll not controlled
  (:class:`~sprayer_control.boom.per_wing_controller.PerWingController`); 'passive_roll',
  every valve shut, the pendulum suspension only.
* Scores (:meth:`FieldRun.as_dict`): :func:`~sprayer_sim.loops.boom_scores.boom_scores` of
  the nozzles, the ground contacts counted over the nozzles and the two wing tips; the
  deviation split into heave, tilt and bend (:func:`deviation_parts`); the coupled dose,
  :func:`~sprayer_sim.loops.boom_scores.applied_dose` of the nozzles' heights and their
  flows from the flow loop (:func:`rate_loop_flows`): the 24 m sprayer's liquid circuit
  (``field_24m``: 48 nozzles at 0.5 m in 6 sections, the full boom's) under the rate
  controller's GPC at the crossing's speed and :data:`RATE_LHA`, its flowmeter noisy, each
  nozzle passing its section's true flow shared among the section's nozzles. In a turn the
  ground passes under a point y of the boom at ``v (1 - y / R)`` (v the rear axle
  centre's speed, which the rate loop doses for), so the inner side gets more and the
  outer less (no turn compensation of the flows).
"""

from dataclasses import dataclass
import math

import numpy as np

from sprayer_control.boom.full_controller import FullBoomController, LOOPS
from sprayer_control.boom.layouts import (  # noqa: F401 (the harness's names for them)
    FIVE_FIELD_TUNED, FIVE_HAND_SET, FIVE_WING_GAIN_SCALE, layout_settings, SENSOR_LAYOUTS)
from sprayer_control.boom.model import BoomHydraulics
from sprayer_control.boom.per_wing_controller import PerWingController
from sprayer_sim.field.surface import IsoRoughness, Ridge, SideSlope, Terraces, undulations
from sprayer_sim.field.vehicle import (body_to_field, simulate, StraightPath, TurnPath,
                                       VehicleParams)
from sprayer_sim.loops.boom_scores import applied_dose, boom_scores, time_weights
from sprayer_sim.loops.full_boom_loop import simulate_full_boom
from sprayer_sim.loops.rate_loop import run_field_pass
from sprayer_sim.plants.full_boom import FullBoom
from sprayer_sim.scenarios.field_pass import FieldPass
from sprayer_sim.sensors.imu import imus_from_config
from sprayer_sim.sensors.ultrasonic import UltrasonicSensor

TERRAINS = ('random', 'ridge', 'undulating', 'terraces', 'side_slope')
#: The courses run over a distance rather than a time: their length along x [m] (the run
#: lasts length / speed). The undulating course holds about one 120 m wave, the
#: terraces' three risers and the side slope's ramp and 30 m of constant slope.
COURSE_LENGTH_M = {'undulating': 120.0, 'terraces': 125.0, 'side_slope': 70.0}
#: The terraces (assumptions, docs/boom-field-courses.md): rise [m], bench and riser
#: across [m], steps, the angle the path meets them at [deg], the first riser's foot [m].
TERRACE_RISE_M, TERRACE_BENCH_M, TERRACE_RISER_M, TERRACE_STEPS = 0.5, 25.0, 6.0, 3
TERRACE_ANGLE_DEG, TERRACE_X_M = 30.0, 15.0
#: The side slope [m/m] (an assumption: 7 %, within the 5-10 % a sprayer's boom is
#: commonly stated to handle) and its ramp from level ground: start and length [m].
SIDE_SLOPE, SIDE_SLOPE_X_M, SIDE_SLOPE_RAMP_M = 0.07, 10.0, 30.0
#: The vehicle's paths: straight along +x, or a circle entered at t = 0.
PATHS = ('straight', 'turn')
#: The turn's default radius of the rear axle centre [m] (> 0 turning right).
TURN_RADIUS_M = 30.0
CONTROLLERS = ('full', 'per_wing', 'passive_roll')
#: The speeds of the comparisons (Burgers et al. drove up to 26 km/h) [km/h].
SPEEDS_KMH = (8.0, 15.0, 26.0)
#: Seed 001's target boom height [m].
TARGET_M = 1.0
#: The application rate the nozzles' flow is set for [l/ha].
RATE_LHA = 200.0
#: Vehicle and plant sample period [s].
STEP_S = 0.01
#: The random field's run [s].
RANDOM_DURATION_S = 20.0
#: Seed 001's ridge: height [m], length across [m], crossing angle [deg].
RIDGE_HEIGHT_M, RIDGE_LENGTH_M, RIDGE_ANGLE_DEG = 1.0, 6.0, 30.0
#: Where the ridge's near edge crosses the left wheel track [m of x].
RIDGE_X_M = 12.0
#: The ridge run lasts until this long after the boom has left the ridge [s].
RIDGE_SETTLE_S = 5.0
#: The random field's roughness class (surface.py's default, see docs/boom-field-surface.md).
ROUGHNESS_CLASS = 'D'


def field_surface(terrain, seed=0, params=VehicleParams()):
    """The surface of a :data:`TERRAINS` name: 'random' the class D roughness of ``seed``,
    'ridge' seed 001's ridge at 30 degrees, its near edge through the left wheel track
    (y = -track/2) at x = :data:`RIDGE_X_M`; 'undulating' the long waves of ``seed``
    (:func:`~sprayer_sim.field.surface.undulations`: 20-200 m, 3 % RMS slope);
    'terraces' :data:`TERRACE_STEPS` bench terraces met at :data:`TERRACE_ANGLE_DEG`;
    'side_slope' level ground turning into a :data:`SIDE_SLOPE` cross slope (right side
    down). The courses but 'random' and 'undulating' do not depend on ``seed``."""
    if terrain == 'random':
        return IsoRoughness(ROUGHNESS_CLASS, seed=seed)
    if terrain == 'undulating':
        return undulations(seed)
    if terrain == 'terraces':
        return Terraces(TERRACE_RISE_M, TERRACE_BENCH_M, TERRACE_RISER_M, TERRACE_STEPS,
                        TERRACE_ANGLE_DEG, x_m=TERRACE_X_M)
    if terrain == 'side_slope':
        return SideSlope(SIDE_SLOPE, SIDE_SLOPE_X_M, SIDE_SLOPE_RAMP_M)
    if terrain == 'ridge':
        return Ridge(RIDGE_HEIGHT_M, RIDGE_LENGTH_M, RIDGE_ANGLE_DEG, x_m=RIDGE_X_M,
                     y_m=-params.track_m / 2.0)
    raise ValueError(f'terrain must be one of {TERRAINS}, got {terrain!r}')


def ridge_exit_s(ridge, speed_kmh, half_width_m=12.0, params=VehicleParams()):
    """When the boom's last point leaves ``ridge`` (a Ridge, the vehicle starting at x = 0
    heading +x) [s]: the far edge reaches the nozzle line's end that meets it last."""
    phi = math.radians(ridge.angle_deg)
    if math.cos(phi) <= 0.0:
        raise ValueError('the ridge must be crossed driving along +x (|angle| < 90 deg)')
    ends = np.array([-half_width_m, half_width_m])
    # across(x, y) = (x - x_m) cos φ - (y - y_m) sin φ reaches the ridge's length at
    x_far = ridge.x_m + (ridge.length_m + (ends - ridge.y_m) * math.sin(phi)) / math.cos(phi)
    return float((x_far.max() + params.mount_behind_rear_m) / (speed_kmh / 3.6))


def default_duration_s(terrain, speed_kmh, half_width_m=12.0, params=VehicleParams()):
    """The run's length [s]: :data:`RANDOM_DURATION_S` on the random field; on the ridge
    until :data:`RIDGE_SETTLE_S` after the boom has left it; on the other courses
    :data:`COURSE_LENGTH_M` at the speed."""
    if terrain == 'ridge':
        return ridge_exit_s(field_surface('ridge', params=params), speed_kmh, half_width_m,
                            params) + RIDGE_SETTLE_S
    field_surface(terrain)
    if terrain in COURSE_LENGTH_M:
        return COURSE_LENGTH_M[terrain] / (speed_kmh / 3.6)
    return RANDOM_DURATION_S


def nozzle_flow_lpm(speed_kmh, spacing_m, rate_lha=RATE_LHA):
    """The flow of one nozzle for ``rate_lha`` at ``speed_kmh`` [l/min]: R v s / 600."""
    return rate_lha * speed_kmh * spacing_m / 600.0


#: The liquid circuit of the full boom's nozzles (48 at 0.5 m, 6 sections of 8).
FLOW_SPRAYER = 'field_24m'


def rate_loop_flows(speed_kmh, duration_s, t_s, nozzles, seed=0, rate_lha=RATE_LHA):
    """Each nozzle's flow at the instants ``t_s`` (shape (n,)) [l/min], shape (n,
    nozzles): :data:`FLOW_SPRAYER`'s circuit run by the rate loop (GPC, every section open,
    flowmeter noise seeded ``seed``) at a constant ``speed_kmh`` for ``duration_s``, from
    the valve at rest where that speed needs it; a section's true flow shared equally by
    its nozzles, held over each 0.3 s control period."""
    horizon = float(duration_s) + 1.0
    fp = FieldPass(((0.0, speed_kmh), (horizon, speed_kmh)), (), (True,) * 6,
                   rate_lha=rate_lha, name='boom field crossing')
    res = run_field_pass(FLOW_SPRAYER, 'gpc', seed, rate_lha, scenario=fp,
                         duration_s=horizon, initial_speed_kmh=speed_kmh)
    sections = res.spec.layout.sections
    if sum(sections) != nozzles:
        raise ValueError(f'{FLOW_SPRAYER} has {sum(sections)} nozzles, the boom {nozzles}')
    per_nozzle = np.repeat(res.section_flow_lpm / np.asarray(sections, float), sections,
                           axis=1)
    # Row k of the pass is the flow over the control period ending at trace t[k].
    k = np.searchsorted(res.trace.t_s, np.asarray(t_s, float), side='left')
    return per_nozzle[np.minimum(k, len(per_nozzle) - 1)]


def deviation_parts(t_s, heights_m, y_m, target_m):
    """The deviation from the target split across the width: at each sample the nozzles'
    deviations are fitted by least squares with a line ``a + b y`` (y_m symmetric about the
    centre, so the parts are orthogonal). Returns (heave_rms_m, the RMS of a; tilt_rms_m,
    the RMS of b at the outer nozzle, ``b max|y|``; bend_rms_m, the RMS of what the line
    leaves over every nozzle), time-weighted as the scores are. With y symmetric,
    ``rmsd² = heave² + tilt² mean(y²)/max(y)² + bend²``."""
    y = np.asarray(y_m, float)
    e = np.asarray(heights_m, float) - target_m
    basis = np.column_stack([np.ones_like(y), y])
    coef, *_ = np.linalg.lstsq(basis, e.T, rcond=None)
    rest = e - (basis @ coef).T
    w = time_weights(t_s)
    w = w / w.sum()
    return (float(np.sqrt(w @ coef[0] ** 2)),
            float(np.sqrt(w @ (coef[1] * np.abs(y).max()) ** 2)),
            float(np.sqrt(w @ np.mean(rest ** 2, axis=1))))


class Crossing:
    """The vehicle's motion over ``surface`` at ``speed_kmh`` for ``duration_s`` and the
    ground under the boom's points, sampled every ``step_s`` (module docstring).

    turn_radius_m: None, straight along +x; else the radius [m] of the rear axle centre's
    circle (> 0 turning right), entered at t = 0 from straight running. ``path`` is the
    StraightPath or TurnPath.

    boom: the FullBoom whose geometry (nozzles, sensors and their look-ahead, tips) the
    ground is tabulated for; plant_dt_s: the boom's step, over which the roll is held.
    ``motion`` is the :class:`~sprayer_sim.field.vehicle.VehicleMotion`; :meth:`mount` and
    :meth:`ground` are simulate_full_boom's ``mount`` and ``ground`` hooks.
    """

    def __init__(self, surface, speed_kmh, duration_s, boom, step_s=STEP_S,
                 params=VehicleParams(), turn_radius_m=None):
        if not (duration_s > 0 and step_s > 0):
            raise ValueError('duration_s and step_s must be > 0')
        if turn_radius_m is not None and not abs(turn_radius_m) > boom.half_width_m:
            raise ValueError(f'the turn radius must exceed the boom\'s half width '
                             f'({boom.half_width_m:g} m): the inner tip would stand or '
                             f'reverse, got {turn_radius_m!r}')
        self.surface = surface
        self.params = params
        self.step_s = float(step_s)
        self.plant_dt_s = float(boom.dt_s)
        n = int(math.ceil(duration_s / step_s - 1e-9))
        self.t_s = self.step_s * np.arange(n + 1)
        self.turn_radius_m = None if turn_radius_m is None else float(turn_radius_m)
        self.path = StraightPath(speed_kmh) if turn_radius_m is None else \
            TurnPath(speed_kmh, self.turn_radius_m)
        self.motion = simulate(surface, self.path, self.t_s, params, start='straight')
        self.speed_m_s = speed_kmh / 3.6
        tips = np.array([-boom.half_width_m, boom.half_width_m])
        #: Tabulated ground [m]: {(x_ahead, y tuple): (n_samples, len(y))}.
        self._tables = {}
        for y, ahead in ((boom.nozzle_y_m, 0.0), (boom.sensor_y_m, boom.look_ahead_m),
                         (tips, 0.0)):
            self._tables[self._key(y, ahead)] = self._evaluate(self.motion.pose, y, ahead)

    @staticmethod
    def _key(y_m, x_ahead_m):
        return (round(float(x_ahead_m), 9),) + tuple(np.round(np.ravel(y_m), 9).tolist())

    def _evaluate(self, pose, y_m, x_ahead_m):
        y = np.ravel(np.asarray(y_m, float))
        body = np.column_stack([np.full(y.size, x_ahead_m - self.params.mount_behind_rear_m),
                                y])
        xy = body_to_field(pose, body)
        return self.surface.elevation(xy[..., 0], xy[..., 1])

    def _position(self, t_s):
        """(sample index i, fraction f in [0, 1)) of ``t_s`` between samples i and i + 1."""
        u = min(max(t_s / self.step_s, 0.0), self.t_s.size - 1.0)
        i = min(int(math.floor(u + 1e-9)), self.t_s.size - 2)
        return i, max(u - i, 0.0)

    def mount(self, t_s):
        """(height [m] over the mount's rest on level ground, roll [rad], pitch [rad]) at
        ``t_s``; the roll is its mean over the plant step ending at ``t_s``."""
        m = self.motion
        h = np.interp(t_s, self.t_s, m.mount_height_m) - self.params.mount_height_m
        r = np.interp(t_s - self.plant_dt_s / 2.0, self.t_s, m.mount_roll_rad)
        p = np.interp(t_s, self.t_s, m.mount_pitch_rad)
        return float(h), float(r), float(p)

    def ground(self, t_s, y_m, x_ahead_m):
        """The ground's height [m] at ``t_s`` under boom points ``y_m`` (array) seen
        ``x_ahead_m`` ahead of the nozzle line: tabulated, linear in time between samples."""
        table = self._tables.get(self._key(y_m, x_ahead_m))
        i, f = self._position(t_s)
        if table is None:
            m = self.motion
            pose = tuple(np.interp([t_s], self.t_s, p) for p in m.pose)
            g = self._evaluate(pose, y_m, x_ahead_m)[0]
        else:
            g = table[i] if f < 1e-9 else (1.0 - f) * table[i] + f * table[i + 1]
        return g.reshape(np.shape(y_m))

    def speed_ratio(self, y_m):
        """(len(y_m),) the ground's speed under boom points ``y_m`` [m] across the boom,
        over the rear axle centre's: 1 on a straight, ``1 - y / R`` in the turn (the
        points turn about the circle's centre, R from the boom's line)."""
        y = np.asarray(y_m, float)
        return np.ones_like(y) if self.turn_radius_m is None else 1.0 - y / self.turn_radius_m

    @property
    def min_tyre_load_n(self):
        """The lowest tyre load of the crossing [N]; < 0: a wheel would lift, beyond the
        linear vehicle model."""
        return float(self.motion.tyre_load_n.min())


class TipTracingBoom(FullBoom):
    """A FullBoom that also keeps the heights above the ground of its two wing tips (the
    boom's outermost points, half a nozzle spacing beyond the outer nozzles) after every
    step, in ``tip_heights_m`` (list of (2,) arrays [m])."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.tip_y_m = np.array([-self.half_width_m, self.half_width_m])
        self._tip_weights = self.point_weights(self.tip_y_m)
        self.tip_heights_m = []

    def step(self, *args, **kw):
        heights = super().step(*args, **kw)
        # heights_m(tip_y_m) with the tips' weights computed once.
        self.tip_heights_m.append(self._tip_weights @ self._state_vector() -
                                  np.asarray(self.ground(self.tip_y_m, 0.0), float))
        return heights


def wing_limit_config(limits=BoomHydraulics()):
    """The BoomController parameters of a wing cylinder's limits (the plant's defaults):
    its speed limits and stroke, the anti-windup's real saturation."""
    w = limits.left
    return {'cylinder_speed_up_m_s': w.speed_up_m_s, 'cylinder_speed_down_m_s':
            w.speed_down_m_s, 'stroke_min_m': w.stroke_min_m, 'stroke_max_m': w.stroke_max_m}


#: The settings a layout's field tuning starts from (sprayer_sim.loops.boom_field_tuning).
TUNING_STARTS = {'three': {}, 'five': FIVE_HAND_SET}


def make_controller(name, sensor_y_m, limits=BoomHydraulics(), roll_sensing='heights',
                    layout='three', controller_config=None):
    """The controller of a :data:`CONTROLLERS` name for a boom's sensors [m], knowing the
    hydraulic ``limits`` (a BoomHydraulics); the full controller's ``roll_sensing``, its
    settings for a :data:`SENSOR_LAYOUTS` ``layout`` (:func:`layout_settings`, with the
    roll sensing's) and over them ``controller_config`` (FULL_BOOM_PARAMS values by name,
    e.g. a tuning's)."""
    if name == 'full':
        settings = layout_settings(layout, roll_sensing)
        settings.update(controller_config or {},
                        sensor_y_m=tuple(float(y) for y in sensor_y_m))
        return FullBoomController(dict(limits.as_config(), **settings))
    if name == 'per_wing':              # today's loop, told its wing cylinder's limits
        return PerWingController(wing_limit_config(limits), sensor_y_m=sensor_y_m)
    if name == 'passive_roll':
        return PerWingController(sensor_y_m=sensor_y_m, wings=())
    raise ValueError(f'controller must be one of {CONTROLLERS}, got {name!r}')


def make_imus(seed=0):
    """The two IMUs of a crossing (the default bias and noise), seeded ``1000 + 2 seed``
    and the next: {'frame': ..., 'chassis': ...}."""
    return imus_from_config({'frame_imu_seed': 1000 + 2 * seed,
                             'chassis_imu_seed': 1001 + 2 * seed})


#: The sensors' white noise [m] (the ultrasonic model's default).
SENSOR_NOISE_M = 0.005


def make_boom(seed=0, target_m=TARGET_M, limits=BoomHydraulics(), layout='three',
              sensor_noise_m=SENSOR_NOISE_M):
    """The crossing's boom: TipTracingBoom at :data:`STEP_S`, centre at ``target_m`` over
    level ground with the cylinders at 0, the sensors of a :data:`SENSOR_LAYOUTS`
    ``layout`` with ``sensor_noise_m`` of white noise [m], sensor i seeded ``3 seed + i``,
    on the hydraulic ``limits``."""
    y = SENSOR_LAYOUTS[layout][0]
    return TipTracingBoom(dt_s=STEP_S, height0_m=target_m, limits=limits, sensor_y_m=y,
                          sensors=[UltrasonicSensor(noise_std_m=sensor_noise_m,
                                                    seed=3 * seed + i)
                                   for i in range(len(y))])


@dataclass
class FieldRun:
    """One crossing: its setting, the traces at the plant ticks (``t_s`` (n,) [s],
    ``heights_m`` (n, nozzles) and ``contact_m`` (n, nozzles + 2: the wing tips last) above
    the ground [m], ``y_m`` the nozzles' positions [m]), the ``scores`` (BoomScores), the
    ``dose`` (DoseProfile) at ``flow_lpm`` (n, nozzles) from the flow loop, the
    ``crossing`` and the loop's ``trace`` (FullBoomTrace); ``path`` a :data:`PATHS` name
    and ``turn_radius_m`` the turn's radius [m] (None on a straight)."""

    terrain: str
    speed_kmh: float
    controller: str
    seed: int
    duration_s: float
    target_m: float
    t_s: np.ndarray
    heights_m: np.ndarray
    contact_m: np.ndarray
    y_m: np.ndarray
    scores: object
    dose: object
    flow_lpm: np.ndarray
    crossing: Crossing
    trace: object
    path: str = 'straight'
    turn_radius_m: float = None
    speed_limits_m_s: tuple = (math.inf,) * 4
    max_speeds_m_s: tuple = (0.0,) * 4
    roll_sensing: str = 'heights'
    layout: str = 'three'

    def as_dict(self):
        """The run's setting (with ``path`` and ``turn_radius_m``, null on a straight)
        and figures, JSON-ready: rmsd_m, near_target_score (0-100; not
        the Hockley index, whose definition was not found), f10 and f25 (fractions 0-1),
        min_height_m (lowest nozzle), ground_contacts and ground_contact_s (nozzles and
        wing tips), the worst nozzle, the deviation's parts (:func:`deviation_parts`:
        heave_rms_m, tilt_rms_m, bend_rms_m), dose_cv_pct and dose_mean_lha,
        nozzle_flow_lpm (the mean of the flow loop's, per nozzle), min_tyre_load_kn
        (negative: a wheel would lift, beyond the vehicle's linear model), tip_rmsd_m and
        tip_f10 (the RMS deviation and f10 of the two wing tips, where the default outer
        sensors are: Burgers et al.'s measurement), and per loop
        (lift, roll, left, right) cylinder_speed_limit_m_s (the higher of its retracting
        and extending limits at the valve's full flow; inf without limits) and
        max_cylinder_speed_m_s (the highest |speed| reached at a plant step's end) [m/s]."""
        s = self.scores.as_dict()
        out = {'terrain': self.terrain, 'speed_kmh': self.speed_kmh,
               'controller': self.controller, 'seed': self.seed,
               'duration_s': self.duration_s, 'target_m': self.target_m,
               'path': self.path, 'turn_radius_m': self.turn_radius_m,
               'roll_sensing': self.roll_sensing, 'sensors': self.layout}
        out.update({k: s[k] for k in ('rmsd_m', 'near_target_score', 'f10', 'f25',
                                      'min_height_m', 'ground_contacts', 'ground_contact_s',
                                      'worst_nozzle_y_m', 'worst_nozzle_rmsd_m')})
        heave, tilt, bend = deviation_parts(self.t_s, self.heights_m, self.y_m, self.target_m)
        out.update({'heave_rms_m': heave, 'tilt_rms_m': tilt, 'bend_rms_m': bend})
        out.update({'dose_cv_pct': self.dose.cv_pct, 'dose_mean_lha': self.dose.mean_lha,
                    'nozzle_flow_lpm': float(np.mean(self.flow_lpm)),
                    'min_tyre_load_kn': self.crossing.min_tyre_load_n / 1e3})
        # Burgers et al. scored the two outer sensors: the wing tips' heights (the default
        # outer sensors' lateral positions), at the nozzle line.
        tips = boom_scores(self.t_s, self.contact_m[:, -2:],
                           np.array([-1.0, 1.0]) * np.abs(self.y_m).max(), self.target_m)
        out.update({'tip_rmsd_m': tips.rmsd_m, 'tip_f10': tips.f10})
        out['cylinder_speed_limit_m_s'] = dict(zip(LOOPS, self.speed_limits_m_s))
        out['max_cylinder_speed_m_s'] = dict(zip(LOOPS, self.max_speeds_m_s))
        return out


def run_crossing(surface, speed_kmh, controller, duration_s, seed=0, target_m=TARGET_M,
                 rest_height_m=None, crossing=None, terrain='', turn_radius_m=None,
                 limits=BoomHydraulics(), roll_sensing='heights', layout='three',
                 controller_config=None, sensor_noise_m=SENSOR_NOISE_M, dose=True):
    """One crossing of ``surface`` at ``speed_kmh`` with ``controller`` (a
    :data:`CONTROLLERS` name) for ``duration_s`` [s]: a :class:`FieldRun`.

    seed: the sensors' (the terrain's own seed is the surface's); target_m: the target
    height [m], set from the start; rest_height_m: the boom centre's height over level
    ground with the cylinders at 0 [m] (default the target; another value is a target step
    at t = 0); crossing: a :class:`Crossing` of the same surface, speed and duration to
    reuse (the vehicle and the ground tables); terrain: the name recorded with the run;
    turn_radius_m: None straight, else the turn's radius [m] (:class:`Crossing`; a
    ``crossing`` given is used as it is); limits: the hydraulics' (BoomHydraulics), the
    plant's and the controllers' alike; roll_sensing: the full controller's ('imu': with
    the two IMUs of :func:`make_imus`; recorded as 'heights' for the other controllers,
    which have no roll loop); layout: the :data:`SENSOR_LAYOUTS` name (a ``crossing``
    given must be of a boom of that layout); controller_config: the full controller's
    settings over the layout's (:func:`make_controller`); sensor_noise_m: the sensors'
    white noise [m]; dose: False leaves out the flow loop and the dose (``flow_lpm`` and
    ``dose`` None, no :meth:`FieldRun.as_dict`: for a cost that needs the heights only).
    """
    if controller not in CONTROLLERS:
        raise ValueError(f'controller must be one of {CONTROLLERS}, got {controller!r}')
    boom = make_boom(seed, target_m if rest_height_m is None else rest_height_m, limits,
                     layout, sensor_noise_m)
    if crossing is None:
        crossing = Crossing(surface, speed_kmh, duration_s, boom,
                            turn_radius_m=turn_radius_m)
    if controller != 'full':
        roll_sensing = 'heights'
    ctrl = make_controller(controller, boom.sensor_y_m, limits, roll_sensing, layout,
                           controller_config)
    trace = simulate_full_boom(ctrl, boom, duration_s, plant_period_s=STEP_S,
                               targets={0.0: target_m}, mount=crossing.mount,
                               ground=crossing.ground,
                               imus=make_imus(seed) if roll_sensing == 'imu' else None)
    t = trace.plant['t_s']
    heights = trace.plant['nozzle_m']
    contact = np.hstack([heights, np.array(boom.tip_heights_m)])
    scores = boom_scores(t, heights, boom.nozzle_y_m, target_m, contact_heights_m=contact)
    flow = dose_profile = None
    if dose:
        flow = rate_loop_flows(speed_kmh, duration_s, t, heights.shape[1], seed)
        dose_profile = applied_dose(t, heights, boom.nozzle_y_m, flow, crossing.speed_m_s,
                                    target_m,
                                    nozzle_speed_ratio=crossing.speed_ratio(boom.nozzle_y_m))
    return FieldRun(terrain, float(speed_kmh), controller, int(seed), float(duration_s),
                    float(target_m), t, heights, contact, boom.nozzle_y_m, scores,
                    dose_profile, flow,
                    crossing, trace, 'straight' if crossing.turn_radius_m is None else 'turn',
                    crossing.turn_radius_m,
                    tuple(float(x) for x in boom.speed_limits_m_s().max(axis=1)),
                    tuple(float(x) for x in boom.max_speeds_m_s), roll_sensing, layout)


def path_radius(terrain, path, turn_radius_m=TURN_RADIUS_M):
    """The Crossing's ``turn_radius_m`` of a :data:`PATHS` name on a :data:`TERRAINS`
    name: None straight; the radius [m] in a turn, which is run on the random field only
    (the ridge's placement and timing are a straight crossing's)."""
    if path not in PATHS:
        raise ValueError(f'path must be one of {PATHS}, got {path!r}')
    if path == 'straight':
        return None
    if terrain != 'random':
        raise ValueError(f'a turn is run on the random field (the ridge is placed and timed '
                         f'for a straight crossing), got terrain {terrain!r}')
    return float(turn_radius_m)


def run_field(terrain, speed_kmh, controller, seed=0, duration_s=None, target_m=TARGET_M,
              crossing=None, path='straight', turn_radius_m=TURN_RADIUS_M, flow_scale=1.0,
              roll_sensing='heights', layout='three', controller_config=None,
              sensor_noise_m=SENSOR_NOISE_M):
    """One crossing of a :data:`TERRAINS` name (:func:`field_surface` of ``seed``) for
    ``duration_s`` (default :func:`default_duration_s`) on a :data:`PATHS` name (a 'turn'
    of ``turn_radius_m`` [m], > 0 right, on the random field), the hydraulics' flows times
    ``flow_scale``, the full controller's ``roll_sensing`` and ``controller_config``, the
    sensors' ``layout`` and ``sensor_noise_m``: a :class:`FieldRun`."""
    radius = path_radius(terrain, path, turn_radius_m)
    surface = field_surface(terrain, seed)
    if duration_s is None:
        duration_s = default_duration_s(terrain, speed_kmh)
    return run_crossing(surface, speed_kmh, controller, duration_s, seed, target_m,
                        crossing=crossing, terrain=terrain, turn_radius_m=radius,
                        limits=BoomHydraulics().flows_scaled(flow_scale),
                        roll_sensing=roll_sensing, layout=layout,
                        controller_config=controller_config, sensor_noise_m=sensor_noise_m)


#: The terrains ``--table`` runs unless told others.
TABLE_TERRAINS = ('random', 'ridge')


def field_table(speeds_kmh=SPEEDS_KMH, terrains=TABLE_TERRAINS, controllers=CONTROLLERS,
                seed=0, duration_s=None, target_m=TARGET_M, path='straight',
                turn_radius_m=TURN_RADIUS_M, flow_scale=1.0, runs=1,
                roll_sensing='heights', layout='three', controller_config=None,
                sensor_noise_m=SENSOR_NOISE_M):
    """Every controller on every terrain at every speed on ``path`` (:func:`run_field`),
    one crossing shared by the controllers of a terrain, speed and seed, the hydraulics'
    flows times ``flow_scale``, ``runs`` times (seeds ``seed`` to ``seed + runs - 1``: the
    sensors' noise, and the random and undulating terrains): a list of
    :meth:`FieldRun.as_dict` (:func:`summarise_runs` gives each condition's mean and
    spread); the full controller's ``roll_sensing`` and ``controller_config``; the
    sensors' ``layout`` and ``sensor_noise_m``."""
    if runs < 1:
        raise ValueError(f'runs must be >= 1, got {runs!r}')
    limits = BoomHydraulics().flows_scaled(flow_scale)
    radii = {terrain: path_radius(terrain, path, turn_radius_m) for terrain in terrains}
    rows = []
    for terrain in terrains:
        for v in speeds_kmh:
            d = default_duration_s(terrain, v) if duration_s is None else duration_s
            for k in range(seed, seed + runs):
                surface = field_surface(terrain, k)
                crossing = Crossing(surface, v, d, make_boom(k, target_m, layout=layout,
                                                             sensor_noise_m=sensor_noise_m),
                                    turn_radius_m=radii[terrain])
                for name in controllers:
                    rows.append(run_crossing(surface, v, name, d, k, target_m,
                                             crossing=crossing, terrain=terrain,
                                             limits=limits,
                                             roll_sensing=roll_sensing, layout=layout,
                                             controller_config=controller_config,
                                             sensor_noise_m=sensor_noise_m).as_dict())
    return rows


#: The figures :func:`summarise_runs` gives the mean and spread of.
SUMMARY_KEYS = ('rmsd_m', 'tip_rmsd_m', 'f10', 'tip_f10', 'min_height_m', 'tilt_rms_m',
                'min_tyre_load_kn')


def summarise_runs(rows):
    """Each condition's runs (rows of :func:`field_table` with the same terrain, speed,
    controller, target and path) in one dict: the setting, ``runs`` and ``seeds``, for
    each of :data:`SUMMARY_KEYS` ``<key>_mean`` and ``<key>_spread`` (half the range of
    the runs, max - min over 2, as three runs give it), ``min_height_m_min`` (the lowest
    nozzle over the runs), ``runs_with_contact`` and ``ground_contacts`` (summed)."""
    groups = {}
    for r in rows:
        key = (r['terrain'], r['speed_kmh'], r['controller'], r['target_m'], r['path'],
               r['roll_sensing'], r['sensors'])
        groups.setdefault(key, []).append(r)
    out = []
    for (terrain, v, name, target, path, roll, layout), rs in groups.items():
        d = {'terrain': terrain, 'speed_kmh': v, 'controller': name, 'target_m': target,
             'path': path, 'roll_sensing': roll, 'sensors': layout, 'runs': len(rs),
             'seeds': [r['seed'] for r in rs]}
        for k in SUMMARY_KEYS:
            x = np.array([r[k] for r in rs], float)
            d[f'{k}_mean'] = float(x.mean())
            d[f'{k}_spread'] = float(0.5 * (x.max() - x.min()))
        d['min_height_m_min'] = float(min(r['min_height_m'] for r in rs))
        d['runs_with_contact'] = sum(r['ground_contacts'] > 0 for r in rs)
        d['ground_contacts'] = int(sum(r['ground_contacts'] for r in rs))
        out.append(d)
    return out
