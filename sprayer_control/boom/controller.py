"""Boom-height cascade controller (seed 001), discrete and ROS-free.

Outer loop: PID with a filtered derivative, ``Cb = Kp + Ki/s + Kd s/(Tf s + 1)``, on the
boom height [m]; its output is the cylinder position reference [m]. Inner loop: P on the
cylinder position, ``v = Kph (x_ref - x)`` [V], limited to the servo-valve range.

* The derivative acts on the measurement, so a setpoint change gives no derivative kick;
  it is the Tustin discretisation of ``Kd s/(Tf s + 1)`` (scipy.signal.cont2discrete).
* Anti-windup of the outer integrator against the valve limits: 'back_calculation' (the
  integrator tracks the reference the saturated inner loop can follow, with time
  constant ``tracking_time_s``), 'conditional' (it stops while the valve is saturated and
  the error pushes further into saturation) or 'none'.
* Gain changes are bumpless: the integrator absorbs the change of the proportional term.
* Losing the height (no valid reading for ``height_hold_s``) holds: the cylinder
  reference never goes below the cylinder (the boom is not lowered) and a descending
  cylinder is braked (``brake_gain``). After ``height_timeout_s`` it is a fault: the boom
  is raised by ``safe_raise_m`` of cylinder at ``safe_raise_speed_m_s``, still never
  lowered. A valid reading re-engages the PID bumplessly. Without a cylinder position the
  valve is stopped (0 V).
* A not-tracking flag: the height has been off the setpoint by more than
  ``tracking_tolerance_m`` for ``tracking_delay_s``.
* The hydraulics' real limits (0: none, the seed's unbounded cylinder): the valve's full
  flow moves the cylinder at most at ``cylinder_speed_up_m_s`` / ``cylinder_speed_down_m_s``,
  the steady speed of a command of that speed over ``speed_gain_m_s_v`` (the valve's
  effective saturation, far inside ±10 V), and the cylinder reference is kept within its
  end stops [``stroke_min_m``, ``stroke_max_m``]. The anti-windup acts on both: it tracks
  the reference the limited cylinder can follow, ``x + v_eff / Kph``. The command itself
  is limited by the valve's range only (braking against a motion is not a flow the valve
  delivers); a step says which limit acted (``BoomStep.limit``).
* A dropout's hold does not ratchet the boom up: when a valid height returns after a hold
  the PID resumes with its integrator as it was (only the derivative restarts), so a
  descent the hold stopped is taken up again; after a fault raise or the operator's
  override the PID engages from the reference held (the raise is kept).
* Too close (``step(..., too_close=True)``: the sensor reads closer than its minimum range,
  REP 117 -Inf): the boom is at most ``height_min_m`` up, so the PID runs on that bound (it
  raises as hard as it would at that height) and the cylinder reference rises at least at
  ``too_close_raise_speed_m_s`` from the reference in use (or the cylinder, if higher):
  raised at once, never lowered, until a height is read again.
"""

from dataclasses import dataclass, field, fields
from enum import Enum
import math

from scipy import signal

from sprayer_control.boom.model import SEED_KPH, SEED_PID, speed_gain_m_s_v
from sprayer_control.common.params import merged, ParamSpec, Reconfigurable


class AntiWindup(str, Enum):
    """How the outer integrator is kept from winding up against the valve limits."""

    BACK_CALCULATION = 'back_calculation'
    CONDITIONAL = 'conditional'
    NONE = 'none'


ANTI_WINDUP = tuple(a.value for a in AntiWindup)

BOOM_CONTROLLER_PARAMS = (
    ParamSpec('sample_time_s', 0.01,
              'Control period [s]: 12.8 samples per period of the 7.8 Hz boom mode, twice '
              'the sensor rate.', lo=1e-4, hi=1.0, read_only=True),
    ParamSpec('kp', SEED_PID[0], 'Outer PID proportional gain [m of cylinder / m of height].',
              lo=0.0, hi=100.0),
    ParamSpec('ki', SEED_PID[1], 'Outer PID integral gain [1/s].', lo=0.0, hi=100.0),
    ParamSpec('kd', SEED_PID[2], 'Outer PID derivative gain [s].', lo=0.0, hi=100.0),
    ParamSpec('tf_s', SEED_PID[3], 'Derivative filter time constant Tf [s] (> 0).', lo=1e-4,
              hi=100.0),
    ParamSpec('kph', SEED_KPH, 'Inner loop proportional gain on the cylinder [V/m].',
              lo=1e-6, hi=1e4),
    ParamSpec('valve_min_v', -10.0, 'Servo-valve command lower limit [V].', lo=-100.0,
              hi=100.0),
    ParamSpec('valve_max_v', 10.0, 'Servo-valve command upper limit [V].', lo=-100.0,
              hi=100.0),
    ParamSpec('anti_windup', 'back_calculation',
              'Outer integrator anti-windup: back_calculation, conditional or none.',
              choices=ANTI_WINDUP),
    ParamSpec('tracking_time_s', 0.5, 'Back-calculation tracking time constant [s].',
              lo=1e-4, hi=1e3),
    ParamSpec('height_setpoint_m', 1.0,
              'Target boom height above the ground or canopy [m] until a setpoint arrives.',
              lo=0.0, hi=10.0),
    ParamSpec('min_setpoint_m', 0.3, 'Setpoints below this are clamped to it [m].', lo=0.0,
              hi=10.0),
    ParamSpec('max_setpoint_m', 2.5, 'Setpoints above this are clamped to it [m].', lo=0.0,
              hi=10.0),
    ParamSpec('height_hold_s', 0.06, 'No valid height for this long: hold, never lowering '
              '(three missed readings) [s].', lo=0.0, hi=60.0),
    ParamSpec('height_timeout_s', 0.5, 'No valid height for this long: fault, raise the boom; '
              '/diagnostics ERROR [s].', lo=0.0, hi=3600.0),
    ParamSpec('cylinder_timeout_s', 0.05, 'A cylinder position older than this is stale: the '
              'valve stops (0 V) [s].', lo=0.0, hi=60.0),
    ParamSpec('height_min_m', 0.2, 'Heights below this are implausible and discarded, whatever '
              'the message\'s min_range [m].', lo=0.0, hi=100.0),
    ParamSpec('height_max_m', 3.0, 'Heights above this are implausible and discarded, whatever '
              'the message\'s max_range [m].', lo=0.0, hi=100.0),
    ParamSpec('height_max_rate_m_s', 10.0, 'A height that differs from the last accepted one by '
              'more than this per second is discarded (a true jump is taken once that much time '
              'has passed) [m/s]; 0 for no rate rule.', lo=0.0, hi=1e4),
    ParamSpec('height_frame_id', 'boom_height_sensor', 'Only Range messages with this '
              'header.frame_id are heights.'),
    ParamSpec('height_radiation_type', 'ultrasound', 'Only Range messages of this radiation '
              'type are heights.', choices=('ultrasound', 'infrared')),
    ParamSpec('cylinder_min_m', -1.0, 'Cylinder positions below this are implausible and '
              'discarded [m].', lo=-100.0, hi=100.0),
    ParamSpec('cylinder_max_m', 1.0, 'Cylinder positions above this are implausible and '
              'discarded [m].', lo=-100.0, hi=100.0),
    ParamSpec('max_stamp_skew_s', 0.5, 'Readings stamped further than this in the future are '
              'discarded [s].', lo=0.0, hi=3600.0),
    ParamSpec('safe_raise_m', 0.05, 'Cylinder travel of the fault raise [m] (x 10 at the '
              'sensor).', lo=0.0, hi=1.0),
    ParamSpec('safe_raise_speed_m_s', 0.01, 'Cylinder speed of the fault raise [m/s].',
              lo=1e-6, hi=1.0),
    ParamSpec('brake_gain', 60.0, 'While holding, valve voltage per unit of descending '
              'cylinder speed [V s/m]: 60 stops a 0.25 m/s descent in about 20 ms.', lo=0.0,
              hi=1e4),
    ParamSpec('cylinder_speed_up_m_s', 0.0, 'Highest extending (raising) cylinder speed the '
              'valve\'s full flow gives [m/s]; 0: none (the seed\'s unbounded cylinder).',
              lo=0.0, hi=100.0, read_only=True),
    ParamSpec('cylinder_speed_down_m_s', 0.0, 'Highest retracting cylinder speed the '
              'valve\'s full flow gives [m/s]; 0: none.', lo=0.0, hi=100.0, read_only=True),
    ParamSpec('speed_gain_m_s_v', speed_gain_m_s_v(), 'Steady cylinder speed per volt of '
              'valve command [m/s/V] (seed 001: Kux Kq / K1).', lo=1e-6, hi=1e3, read_only=True),
    ParamSpec('stroke_min_m', -1.0, 'The cylinder\'s lower end stop [m]: the reference is '
              'kept within the stroke.', lo=-100.0, hi=100.0, read_only=True),
    ParamSpec('stroke_max_m', 1.0, 'The cylinder\'s upper end stop [m].', lo=-100.0,
              hi=100.0, read_only=True),
    ParamSpec('too_close_raise_speed_m_s', 0.05, 'Cylinder speed of the raise when the sensor '
              'reads closer than its minimum range (REP 117 -Inf) [m/s] (x 10 at the '
              'sensor).', lo=1e-6, hi=10.0),
    ParamSpec('tracking_tolerance_m', 0.25, 'Not-tracking alarm: height off the setpoint by '
              'more than this [m]...', lo=0.0, hi=10.0),
    ParamSpec('tracking_delay_s', 2.0, '...for longer than this [s].', lo=0.0, hi=3600.0),
)


@dataclass(frozen=True, kw_only=True)
class BoomTuning:
    """Validated controller settings, by keyword; the fields are the
    :data:`BOOM_CONTROLLER_PARAMS` of the same names (units in the names), and ``config``
    the whole parameter dict they came from."""

    sample_time_s: float
    kp: float
    ki: float
    kd: float
    tf_s: float
    kph: float
    valve_min_v: float
    valve_max_v: float
    anti_windup: AntiWindup
    tracking_time_s: float
    height_setpoint_m: float
    min_setpoint_m: float
    max_setpoint_m: float
    height_hold_s: float
    height_timeout_s: float
    cylinder_timeout_s: float
    safe_raise_m: float
    safe_raise_speed_m_s: float
    brake_gain: float
    tracking_tolerance_m: float
    tracking_delay_s: float
    cylinder_speed_up_m_s: float = 0.0
    cylinder_speed_down_m_s: float = 0.0
    speed_gain_m_s_v: float = 0.42
    stroke_min_m: float = -1.0
    stroke_max_m: float = 1.0
    too_close_raise_speed_m_s: float = 0.05
    config: dict = field(default=None, compare=False, repr=False)

    def __post_init__(self):
        for name, value in self.__dict__.items():
            if isinstance(value, float) and math.isnan(value):
                raise ValueError(f'{name} is NaN')
        if not (self.sample_time_s > 0 and self.tf_s > 0 and self.kph > 0 and
                self.tracking_time_s > 0):
            raise ValueError('sample_time_s, tf_s, kph and tracking_time_s must be > 0')
        if min(self.kp, self.ki, self.kd) < 0:
            raise ValueError('PID gains must be >= 0')
        if not self.valve_min_v < 0.0 < self.valve_max_v:
            raise ValueError(f'valve limits must satisfy valve_min_v < 0 < valve_max_v, got '
                             f'[{self.valve_min_v}, {self.valve_max_v}]')
        if not self.min_setpoint_m <= self.max_setpoint_m:
            raise ValueError(f'min_setpoint_m ({self.min_setpoint_m}) must not exceed '
                             f'max_setpoint_m ({self.max_setpoint_m})')
        if not self.min_setpoint_m <= self.height_setpoint_m <= self.max_setpoint_m:
            raise ValueError(f'height_setpoint_m ({self.height_setpoint_m}) must be within '
                             f'[min_setpoint_m, max_setpoint_m] = [{self.min_setpoint_m}, '
                             f'{self.max_setpoint_m}]')
        if not self.height_hold_s <= self.height_timeout_s:
            raise ValueError(f'height_hold_s ({self.height_hold_s}) must not exceed '
                             f'height_timeout_s ({self.height_timeout_s})')
        if not self.stroke_min_m < self.stroke_max_m:
            raise ValueError(f'stroke_min_m ({self.stroke_min_m}) must be below stroke_max_m '
                             f'({self.stroke_max_m})')
        if self.anti_windup not in ANTI_WINDUP:
            raise ValueError(f'anti_windup must be one of {ANTI_WINDUP}')
        object.__setattr__(self, 'anti_windup', AntiWindup(self.anti_windup))

    @classmethod
    def from_config(cls, config):
        """The tuning of a parameter dict (missing names take their defaults)."""
        c = merged(BOOM_CONTROLLER_PARAMS, dict(config))
        return cls(**{f.name: c[f.name] for f in fields(cls) if f.name != 'config'}, config=c)

    @property
    def command_limits_v(self):
        """(lowest, highest) valve command [V]: the valve's range, narrowed to the
        cylinder's speed limits over its speed gain where they are set."""
        lo, hi = self.valve_min_v, self.valve_max_v
        if self.cylinder_speed_down_m_s > 0:   # the steady speeds: the effective limits
            lo = max(lo, -self.cylinder_speed_down_m_s / self.speed_gain_m_s_v)
        if self.cylinder_speed_up_m_s > 0:
            hi = min(hi, self.cylinder_speed_up_m_s / self.speed_gain_m_s_v)
        return lo, hi

    def derivative_filter(self):
        """(b0, b1, a1) of the Tustin ``Kd s/(Tf s + 1)``:
        D(k) = b0 u(k) + b1 u(k-1) - a1 D(k-1)."""
        num, den, _ = signal.cont2discrete(([self.kd, 0.0], [self.tf_s, 1.0]),
                                           self.sample_time_s, method='bilinear')
        num = num.ravel() / den[0]
        return float(num[0]), float(num[1]), float(den[1] / den[0])


@dataclass
class BoomStep:
    """One control instant: valve command [V], cylinder reference [m], whether the valve
    command was limited, the setpoint and height used [m], and the mode ('control',
    'hold_no_height', 'fault_raise', 'too_close_raise', 'stop_no_cylinder'); ``limit``:
    which real limit acted on the command, None, 'speed' (the valve's flow, or its voltage
    range) or 'stroke' (an end stop)."""

    voltage_v: float
    cylinder_ref_m: float
    saturated: bool
    setpoint_m: float
    height_m: float
    mode: str
    limit: str = None

    #: The cascade is explicit: no solver iterations, no solver status.
    iterations = None
    status = None


class BoomController(Reconfigurable):
    """The cascade; ``config`` is a dict of :data:`BOOM_CONTROLLER_PARAMS` values."""

    def __init__(self, config=None):
        self.tuning = self.prepare(config or {})
        self._coeffs = self.tuning.derivative_filter()
        self.setpoint_m = self.tuning.height_setpoint_m
        self._i = 0.0           # integral term [m]
        self._d = 0.0           # derivative term [m]
        self._y_prev = None
        self._e = 0.0
        self._x_prev = None
        self._raise_to = None
        self._off_steps = 0
        self.mode = 'control'
        self.not_tracking = False
        self.cylinder_ref_m = 0.0
        self.voltage_v = 0.0

    @staticmethod
    def prepare(config):
        """Validate ``config`` (raise ValueError) and return its :class:`BoomTuning`."""
        return BoomTuning.from_config(config)

    def apply(self, tuning):
        """Switch to new settings between two steps, bumplessly."""
        old = self.tuning
        # The integrator takes over the change of the proportional term.
        self._i += (old.kp - tuning.kp) * self._e
        self.tuning = tuning
        if tuning.height_setpoint_m != old.height_setpoint_m:
            self.setpoint_m = tuning.height_setpoint_m
        else:                  # the setpoint in use obeys new limits at once
            self.set_setpoint(self.setpoint_m)
        self._coeffs = tuning.derivative_filter()

    @property
    def config(self):
        """The parameter values in use."""
        return self.tuning.config

    def release(self):
        """The loop stops commanding (the valve is held at 0 V): the next step engages again
        from the cylinder's position, bumplessly."""
        self._y_prev = None
        self._x_prev = None
        self.voltage_v = 0.0
        self.cylinder_ref_m = -math.inf          # none: a hold starts from the cylinder
        self.mode = 'released'

    def shift_measurement(self, delta_m, proportional=False):
        """The height this loop is fed moves by ``delta_m`` [m] between two steps by a
        change of what it is fed, not of the boom: the derivative's memory moves with it
        (no derivative kick), and with ``proportional`` the integrator takes over the
        proportional term's jump (the reference does not jump)."""
        if self._y_prev is None or not math.isfinite(delta_m):
            return
        self._y_prev += delta_m
        if proportional:
            self._i += self.tuning.kp * delta_m

    def set_setpoint(self, height_m):
        """Set the target height [m], clamped to [min_setpoint_m, max_setpoint_m]; return it.

        Raises ValueError for a non-finite value.
        """
        if not math.isfinite(height_m):
            raise ValueError(f'height setpoint must be finite, got {height_m}')
        t = self.tuning
        self.setpoint_m = min(max(float(height_m), t.min_setpoint_m), t.max_setpoint_m)
        return self.setpoint_m

    def step(self, height_m, cylinder_m, height_age_s=0.0, too_close=False):
        """One control instant with the newest valid height [m] and its age [s] and the
        cylinder position [m] (None when absent or stale); ``too_close``: the sensor reads
        closer than its minimum range now (raise at once); returns a :class:`BoomStep`.

        Raises ValueError for a non-finite height, position or age, leaving the controller
        as it was (one NaN in the integrator or the derivative filter would stay there)."""
        for name, value in (('height', height_m), ('cylinder position', cylinder_m),
                            ('height age', height_age_s)):
            if value is not None and not math.isfinite(value):
                raise ValueError(f'{name} must be finite or None, got {value}')
        t = self.tuning
        r = self.setpoint_m
        if cylinder_m is None:
            self.voltage_v = 0.0
            self._x_prev = None
            self.mode = 'stop_no_cylinder'
            return BoomStep(0.0, self.cylinder_ref_m, False, r, height_m, self.mode)
        ts = t.sample_time_s
        lo_v, hi_v = t.command_limits_v         # the flow's, for the anti-windup
        speed = 0.0 if self._x_prev is None else (cylinder_m - self._x_prev) / ts
        self._x_prev = cylinder_m
        brake = 0.0
        if too_close:                       # at most the minimum range up
            height_m, height_age_s = t.config['height_min_m'], 0.0
        if height_m is not None and height_age_s <= t.height_hold_s:
            e = r - height_m
            start = self._y_prev is None
            if start:
                # Start from the cylinder's position, derivative at rest.
                self._i = cylinder_m - t.kp * e
                self._d = 0.0
                self._raise_to = None
            elif self.mode == 'hold_no_height':
                # Resume after a dropout's hold with the integrator as it was: the hold
                # stopped the boom where it was, and re-engaging from there would keep every
                # stopped descent (frequent dropouts would ratchet the boom up).
                self._d = 0.0
            elif self.mode not in ('control', 'too_close_raise'):
                # After a fault raise, or the operator: engage without a jump from the
                # reference held, derivative at rest.
                self._i = self.cylinder_ref_m - t.kp * e
                self._d = 0.0
                self._raise_to = None
            if self.mode not in ('control', 'too_close_raise') or start:
                self._y_prev = height_m
            mode = 'too_close_raise' if too_close else 'control'
            b0, b1, a1 = self._coeffs
            self._d = -b0 * height_m - b1 * self._y_prev - a1 * self._d
            self._y_prev = height_m
            self._e = e
            x_ref = t.kp * e + self._i + self._d
            if too_close:                   # raised at once, at least at the safe rate
                floor = max(self.cylinder_ref_m, cylinder_m) + \
                    t.too_close_raise_speed_m_s * ts
                if floor > x_ref:           # the PID's state keeps the raise
                    self._i += floor - x_ref
                    x_ref = floor
            self._off_steps = self._off_steps + 1 if abs(e) > t.tracking_tolerance_m else 0
        else:
            # Not lowered while the height is unknown: never below the cylinder, descent
            # braked; past the timeout, raised at a safe speed.
            x_ref = max(self.cylinder_ref_m, cylinder_m)
            brake = -t.brake_gain * min(speed, 0.0)
            if height_age_s > t.height_timeout_s:
                mode = 'fault_raise'
                if self._raise_to is None:
                    self._raise_to = x_ref + t.safe_raise_m
                x_ref = min(self._raise_to, self.cylinder_ref_m + t.safe_raise_speed_m_s * ts)
                x_ref = max(x_ref, cylinder_m)
            else:
                mode = 'hold_no_height'
        self.not_tracking = self._off_steps * ts >= t.tracking_delay_s
        # The end stops: the cylinder cannot follow a reference beyond them.
        x_wanted = x_ref
        x_ref = min(max(x_ref, t.stroke_min_m), t.stroke_max_m)
        v = t.kph * (x_ref - cylinder_m) + brake
        v_sat = min(max(v, t.valve_min_v), t.valve_max_v)
        v_eff = min(max(v, lo_v), hi_v)
        saturated = v_eff != v
        limit = 'stroke' if x_ref != x_wanted else 'speed' if saturated else None
        if mode in ('control', 'too_close_raise'):
            if t.anti_windup is AntiWindup.BACK_CALCULATION:
                # The reference the limited cylinder follows: its speed limit and stroke.
                achievable = min(max(cylinder_m + v_eff / t.kph, t.stroke_min_m),
                                 t.stroke_max_m)
                self._i += ts * (t.ki * self._e + (achievable - x_wanted) / t.tracking_time_s)
            elif t.anti_windup is AntiWindup.CONDITIONAL:
                pushing = ((v > hi_v or x_wanted > t.stroke_max_m) and self._e > 0) or \
                    ((v < lo_v or x_wanted < t.stroke_min_m) and self._e < 0)
                if not pushing:
                    self._i += ts * t.ki * self._e
            else:
                self._i += ts * t.ki * self._e
        self.mode = mode
        self.cylinder_ref_m = x_ref
        self.voltage_v = v_sat
        return BoomStep(v_sat, x_ref, saturated, r, height_m, mode, limit)
