"""The sprayer's liquid circuit as a physical plant: pump, motorised three-way valve and its
position sensor, flowmeter, section valves and their lines, nozzles (docs/sprayer.md).

Not a transfer function: a nonlinear continuous-time model integrated over fixed internal
sub-steps and sampled every ``sample_time_s``. The circuit, from the tank:

* a positive-displacement pump delivers ``Q_p`` whatever the pressure (constant, or in
  proportion to the engine's speed); a relief valve caps the line pressure at
  ``pump_max_pressure_bar``, at or below the weakest part's rating;
* the motorised three-way valve: the H-bridge duty Dv [%] drives the motor through a dead
  zone, its speed follows ``τ_m ω' = ω_cmd(Dv) - ω``; the plunger angle θ integrates ω
  between its stops 0 and ``valve_travel_rad`` (it holds where it is at duty 0). Its
  position ``x = θ / travel`` opens the boom port ``G_b(x) = g_b Φ(x)`` and closes the
  return port ``G_r(x) = g_r Φ(1 - x)``, Φ the ports' characteristic (linear or equal
  percentage; orifices, ``Q = G sqrt(Δp)``, l/min per sqrt(bar)); a position sensor may
  read θ;
* the flowmeter between valve and manifold, then the manifold and its section valves;
  each open nozzle passes the shared :class:`~sprayer_control.rate.nozzles.NozzleType`'s
  orifice law at the boom pressure, once its section's line has refilled after opening.

The flow split is solved in closed form each sub-step by the ROS-free
:mod:`sprayer_control.rate.circuit`, which a controller shares. With ``K_m`` the manifold's
conductance (the open nozzles, plus in 'bypass' plumbing the compensating orifices of the
closed sections), the valve's boom port and the manifold are orifices in series,
``G_eq = G_b K_m / sqrt(G_b² + K_m²)``, in parallel with the return port, so

    sqrt(p_line) = Q_p / (G_eq + G_r),   Q_boom = G_eq sqrt(p_line),
    Q_return = G_r sqrt(p_line),          p_boom = (Q_boom / K_m)²,

unless that ``p_line`` exceeds the relief setting: then ``p_line`` is the setting and the
relief valve returns the rest. Mass balance: ``Q_p = Q_nozzles + Q_refill + Q_bypass +
Q_return + Q_relief``.

The flowmeter reports its input through a first-order lag ``τ_f`` and a processing delay
of whole samples, then the range and noise of
:class:`~sprayer_sim.sensors.flowmeter.Flowmeter`.
"""

import dataclasses
from dataclasses import dataclass
import math
import os

import numpy as np
from scipy import signal

from sprayer_control.common.files import read_yaml
from sprayer_control.common.params import from_file_value, ParamSpec
from sprayer_control.flow.model import PolyModel, PolySimulator, SEED_FLOW_MODEL
# The circuit's algebra lives in the ROS-free core, shared with the controller; re-exported
# here so that the plant's users keep one import.
from sprayer_control.rate.circuit import (  # noqa: F401 (re-exported)
    as_states as _as_states, CHARACTERISTICS, Circuit, flow_split, FlowSplit, meter_gain,
    operating_position, PLUMBINGS, port_opening, port_slope, PUMP_DRIVES, with_characteristic)
from sprayer_control.rate.nozzles import nozzle_type
from sprayer_control.rate.sections import BoomLayout
from sprayer_sim.sensors.flowmeter import Flowmeter

#: Folder of the shipped sprayer configurations.
SPRAYERS_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'sprayers')

#: The sprayer used when none is named: seed 000's rig.
DEFAULT_SPRAYER = 'seed_rig'

#: Every key of a sprayer YAML file (dotted: group.key), its type by its default (seed 000's
#: rig) and its range. All are required: a sprayer never inherits the rig's values silently.
SPRAYER_KEYS = (
    ParamSpec('nozzle', 'ARAG 11005', 'Nozzle type, a name of sprayer_control.rate.nozzles.'),
    ParamSpec('window.p_min_bar', 1.0, 'Nozzle pressure window, lower end [bar].',
              lo=0.0, hi=100.0),
    ParamSpec('window.p_max_bar', 5.0, 'Nozzle pressure window, upper end [bar].',
              lo=0.0, hi=100.0),
    ParamSpec('sections', (4.0, 3.0, 3.0, 4.0), 'Nozzles per section, left to right.'),
    ParamSpec('spacing_m', 0.5, 'Nozzle spacing [m].', lo=0.0, hi=10.0),
    ParamSpec('plumbing', 'inline', 'Section plumbing: inline or bypass.', choices=PLUMBINGS),
    ParamSpec('return_metering', False, 'Bypass only: the flowmeter reading excludes the '
              'compensating return of closed sections.'),
    ParamSpec('pump.flow_lpm', 42.0, 'Positive-displacement pump flow [l/min].',
              lo=0.0, hi=1e4),
    ParamSpec('pump.max_pressure_bar', 20.0, 'Relief valve setting, at or below '
              'line_max_pressure_bar [bar].', lo=0.0, hi=1e3),
    ParamSpec('pump.drive', 'constant', 'constant (the flow whatever the engine does) or '
              'engine (the flow proportional to the engine speed).', choices=PUMP_DRIVES),
    ParamSpec('pump.rated_engine_rpm', 1800.0, 'Engine speed at which an engine-driven '
              'pump delivers flow_lpm [rpm].', lo=0.0, hi=1e5),
    ParamSpec('valve.travel_rad', 94.2, 'Plunger travel, closed to open [rad].',
              lo=0.0, hi=1e4),
    ParamSpec('valve.full_travel_s', 7.0, 'Full travel at 100 % duty [s].', lo=0.0, hi=1e3),
    ParamSpec('valve.motor_lag_s', 0.1, 'Motor speed first-order time constant [s].',
              lo=0.0, hi=100.0),
    ParamSpec('valve.dead_zone_pct', 0.0, "The drive's dead zone: a duty of at most this "
              'magnitude does not move the motor [%].', lo=0.0, hi=99.0),
    ParamSpec('valve.boom_conductance', 150.0, 'Boom port fully open, g_b '
              '[l/min per sqrt(bar)].', lo=0.0, hi=1e5),
    ParamSpec('valve.return_conductance', 60.0, 'Return port fully open, g_r '
              '[l/min per sqrt(bar)].', lo=0.0, hi=1e5),
    ParamSpec('valve.characteristic', 'linear', "The ports' inherent flow characteristic: "
              'linear or equal_percentage.', choices=CHARACTERISTICS),
    ParamSpec('valve.rangeability', 50.0, 'R of the equal-percentage characteristic (> 1).',
              lo=1.0, hi=1e4),
    ParamSpec('valve.reference_flow_lpm', 15.0, 'Nozzle flow, every section open, at which '
              'return_conductance was set; with_characteristic keeps the valve position '
              'there [l/min].', lo=0.0, hi=1e4),
    ParamSpec('valve.position_sensor', True, "The plunger has a position sensor (seed 000's "
              'encoder), published on valve/position.'),
    ParamSpec('valve.position_noise_rad', 0.0, "The position sensor's white noise, "
              'standard deviation [rad].', lo=0.0, hi=100.0),
    ParamSpec('valve.position_resolution_rad', 0.0, "The position sensor's quantum (0: "
              'none) [rad].', lo=0.0, hi=100.0),
    ParamSpec('boom.refill_l_per_nozzle', 0.0, "Volume a section's line takes in after its "
              'valve opens before its nozzles spray, per nozzle of the section [l].',
              lo=0.0, hi=100.0),
    ParamSpec('meter.min_lpm', 5.0, 'Flowmeter range, lower end [l/min].', lo=0.0, hi=1e4),
    ParamSpec('meter.max_lpm', 100.0, 'Flowmeter range, upper end [l/min].', lo=0.0, hi=1e4),
    ParamSpec('meter.below_range', 'pass', 'Below the range: pass or zero.',
              choices=Flowmeter.BELOW_RANGE),
    ParamSpec('meter.lag_s', 0.5, 'Flowmeter first-order time constant [s].',
              lo=0.0, hi=100.0),
    ParamSpec('meter.delay_s', 0.3, 'Flowmeter processing delay, whole samples [s].',
              lo=0.0, hi=100.0),
    ParamSpec('latency.section_open_s', 0.3, 'Section valve opening latency [s].',
              lo=0.0, hi=100.0),
    ParamSpec('latency.section_close_s', 0.3, 'Section valve closing latency [s].',
              lo=0.0, hi=100.0),
    ParamSpec('sample_time_s', 0.3, 'Sample period of the plant and flowmeter [s].',
              lo=1e-3, hi=60.0),
    ParamSpec('substep_s', 0.01, 'Internal integration step, divides sample_time_s [s].',
              lo=1e-5, hi=60.0),
    ParamSpec('line_max_pressure_bar', 20.0, 'Highest pressure the line may see, for the '
              "controller's pressure gate [bar].", lo=0.0, hi=1e3),
)


def _whole_multiple(value, unit, tol=1e-9):
    """``value / unit`` as an int if it is a whole number (to ``tol``), else None."""
    n = value / unit
    return int(round(n)) if abs(n - round(n)) <= tol * max(1.0, abs(n)) else None


@dataclass(frozen=True)
class SprayerSpec(Circuit):
    """A sprayer's liquid circuit, as parsed from its YAML file (:func:`load_sprayer`): the
    hydraulic :class:`~sprayer_control.rate.circuit.Circuit` (the part a controller shares)
    plus the valve's drive, the flowmeter, the section valves' latencies and the sampling.

    Flows [l/min], pressures [bar], angles [rad], times [s], conductances
    [l/min per sqrt(bar)]; meter_delay_s is a whole number of samples and substep_s divides
    sample_time_s.
    """

    valve_position_sensor: bool
    valve_position_noise_rad: float
    valve_position_resolution_rad: float
    refill_l_per_nozzle: float
    meter_min_lpm: float
    meter_max_lpm: float
    meter_below_range: str
    meter_lag_s: float
    meter_delay_s: float
    section_open_latency_s: float
    section_close_latency_s: float
    sample_time_s: float
    substep_s: float
    line_max_pressure_bar: float

    def __post_init__(self):
        super().__post_init__()
        for field in ('sample_time_s', 'substep_s', 'line_max_pressure_bar'):
            value = getattr(self, field)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{self.name}: {field} must be finite and > 0, got {value}')
        for field in ('meter_lag_s', 'meter_delay_s', 'section_open_latency_s',
                      'section_close_latency_s', 'meter_min_lpm', 'valve_position_noise_rad',
                      'valve_position_resolution_rad', 'refill_l_per_nozzle'):
            value = getattr(self, field)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f'{self.name}: {field} must be finite and >= 0, got {value}')
        if self.pump_max_pressure_bar > self.line_max_pressure_bar:
            # The relief is what bounds the pressure physically: set above the weakest
            # component's rating it would let the line burst it.
            raise ValueError(f'{self.name}: the relief setting {self.pump_max_pressure_bar} bar '
                             f'is above the line rating {self.line_max_pressure_bar} bar')
        if not self.meter_min_lpm < self.meter_max_lpm:
            raise ValueError(f'{self.name}: the meter range must have min < max, got '
                             f'{self.meter_min_lpm}..{self.meter_max_lpm} l/min')
        if _whole_multiple(self.meter_delay_s, self.sample_time_s) is None:
            raise ValueError(f'{self.name}: meter delay {self.meter_delay_s} s is not a whole '
                             f'number of samples of {self.sample_time_s} s')
        if _whole_multiple(self.sample_time_s, self.substep_s) is None:
            raise ValueError(f'{self.name}: substep_s {self.substep_s} s does not divide '
                             f'sample_time_s {self.sample_time_s} s')

    @property
    def meter_delay_samples(self):
        """The flowmeter's processing delay [samples]."""
        return _whole_multiple(self.meter_delay_s, self.sample_time_s)

    @property
    def substeps(self):
        """Internal integration steps per sample."""
        return _whole_multiple(self.sample_time_s, self.substep_s)


def known_sprayers():
    """Names of the shipped sprayer configurations (files in :data:`SPRAYERS_DIR`)."""
    return sorted(f[:-5] for f in os.listdir(SPRAYERS_DIR) if f.endswith('.yaml'))


def _flatten(data, prefix=''):
    flat = {}
    for key, value in data.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            flat.update(_flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


def spec_from_dict(data, name='sprayer'):
    """A :class:`SprayerSpec` from a nested dict laid out like the YAML files (groups
    window, pump, valve, boom, meter, latency). Raises ValueError naming the key for an unknown,
    missing or wrongly typed key or a value out of range."""
    if not isinstance(data, dict):
        raise ValueError(f'{name}: a sprayer file must hold a mapping, got '
                         f'{type(data).__name__}')
    flat = _flatten(data)
    keys = {k.name: k for k in SPRAYER_KEYS}
    unknown = sorted(set(flat) - set(keys))
    if unknown:
        raise ValueError(f'{name}: unknown key(s) {unknown}; known: {sorted(keys)}')
    missing = [k for k in keys if k not in flat]
    if missing:
        raise ValueError(f'{name}: missing key(s) {missing}')
    v = {}
    for key, spec in keys.items():
        value = from_file_value(spec, flat[key])
        try:
            spec.check(value)
        except ValueError as exc:
            raise ValueError(f'{name}: {exc}') from None
        v[key] = value
    try:
        nozzle = nozzle_type(v['nozzle'], v['window.p_min_bar'], v['window.p_max_bar'])
        layout = BoomLayout(tuple(v['sections']), v['spacing_m'])
    except ValueError as exc:
        raise ValueError(f'{name}: {exc}') from None
    return SprayerSpec(
        name=name, nozzle=nozzle, layout=layout, plumbing=v['plumbing'],
        return_metering=v['return_metering'], pump_flow_lpm=v['pump.flow_lpm'],
        pump_max_pressure_bar=v['pump.max_pressure_bar'], pump_drive=v['pump.drive'],
        pump_rated_engine_rpm=v['pump.rated_engine_rpm'],
        valve_travel_rad=v['valve.travel_rad'], valve_full_travel_s=v['valve.full_travel_s'],
        valve_motor_lag_s=v['valve.motor_lag_s'], valve_dead_zone_pct=v['valve.dead_zone_pct'],
        valve_boom_conductance=v['valve.boom_conductance'],
        valve_return_conductance=v['valve.return_conductance'],
        valve_characteristic=v['valve.characteristic'],
        valve_rangeability=v['valve.rangeability'],
        valve_reference_flow_lpm=v['valve.reference_flow_lpm'],
        valve_position_sensor=v['valve.position_sensor'],
        valve_position_noise_rad=v['valve.position_noise_rad'],
        valve_position_resolution_rad=v['valve.position_resolution_rad'],
        refill_l_per_nozzle=v['boom.refill_l_per_nozzle'],
        meter_min_lpm=v['meter.min_lpm'], meter_max_lpm=v['meter.max_lpm'],
        meter_below_range=v['meter.below_range'], meter_lag_s=v['meter.lag_s'],
        meter_delay_s=v['meter.delay_s'], section_open_latency_s=v['latency.section_open_s'],
        section_close_latency_s=v['latency.section_close_s'],
        sample_time_s=v['sample_time_s'], substep_s=v['substep_s'],
        line_max_pressure_bar=v['line_max_pressure_bar'])


def load_sprayer(name_or_path=DEFAULT_SPRAYER):
    """The :class:`SprayerSpec` of a shipped sprayer (by name, e.g. 'seed_rig',
    'field_24m') or of a YAML file (a path); a :class:`SprayerSpec` comes back as it is (so
    that whatever loads a sprayer by name also runs a variant, e.g. of
    :func:`with_characteristic`). Raises ValueError naming the known sprayers when there is
    no such file, and naming the key when the file is wrong."""
    if isinstance(name_or_path, SprayerSpec):
        return name_or_path
    text = str(name_or_path)
    if os.sep in text or text.endswith(('.yaml', '.yml')):
        path, name = text, os.path.splitext(os.path.basename(text))[0]
    else:
        path, name = os.path.join(SPRAYERS_DIR, text + '.yaml'), text
    if not os.path.exists(path):
        raise ValueError(f'no sprayer file {path!r}; known sprayers: {known_sprayers()}')
    return spec_from_dict(read_yaml(path), name)


@dataclass(frozen=True)
class SprayerSample:
    """The circuit at one sample instant.

    t_s: time [s]; duty_pct: the (clipped) duty held over the sample just ended [%];
    nozzle_flow_lpm: true flow out of the nozzles [l/min]; section_flow_lpm: out of each
    section's nozzles, tuple of ``layout.count`` [l/min] (0 while the section's line
    refills); refill_flow_lpm: into the lines of sections still refilling after they opened
    [l/min]; bypass_flow_lpm: through the compensating orifices of closed sections back to
    the tank [l/min]; return_flow_lpm: the valve's return port [l/min]; relief_flow_lpm:
    through the relief valve [l/min]; pump_flow_lpm [l/min]; engine_speed_rpm: the engine
    speed the pump ran at (None: the rated speed, or a constant-speed pump) [rpm];
    line_pressure_bar: at the pump and valve inlet; boom_pressure_bar: the boom's pressure
    sensor [bar]; peak_line_pressure_bar, peak_boom_pressure_bar: the highest over the
    sample's sub-steps [bar]; meter_true_lpm: what flows through the flowmeter [l/min] (see
    ``return_metering``); meter_lpm, meter_status: the flowmeter's reading and its status
    ('ok', 'below_range', 'above_range'); valve_angle_rad: plunger angle θ [rad];
    valve_position: θ / travel, 0 (boom closed) to 1 (return closed); valve_position_rad:
    the plunger's position sensor's reading [rad] (None without a sensor); section_states:
    the actual (not commanded) section valve states, tuple of bools.
    """

    t_s: float
    duty_pct: float
    nozzle_flow_lpm: float
    section_flow_lpm: tuple
    refill_flow_lpm: float
    bypass_flow_lpm: float
    return_flow_lpm: float
    relief_flow_lpm: float
    pump_flow_lpm: float
    engine_speed_rpm: object
    line_pressure_bar: float
    boom_pressure_bar: float
    peak_line_pressure_bar: float
    peak_boom_pressure_bar: float
    meter_true_lpm: float
    meter_lpm: float
    meter_status: str
    valve_angle_rad: float
    valve_position: float
    valve_position_rad: object
    section_states: tuple

    @property
    def mass_balance_lpm(self):
        """Pump flow minus every outflow [l/min]: 0 up to round-off."""
        return self.pump_flow_lpm - (self.nozzle_flow_lpm + self.refill_flow_lpm
                                     + self.bypass_flow_lpm + self.return_flow_lpm
                                     + self.relief_flow_lpm)


#: The outlets :attr:`SprayerPlant.volumes_l` integrates, and the pump.
VOLUMES = ('pump', 'nozzles', 'refill', 'bypass', 'return', 'relief')


class SprayerPlant:
    """The liquid circuit of ``spec`` (:class:`SprayerSpec`), stepped one sample at a time.

    ``step(duty_pct)`` holds the valve duty [%] (clipped to ±100) over one sample and
    returns the :class:`SprayerSample` at its end. ``command_sections`` switches section
    valves after their latency; ``set_engine_speed`` sets the speed an engine-driven pump
    runs at. Starts at rest at valve position ``position0`` (0-1) with the sections
    ``sections_open`` (default: all open, their lines full) and the meter settled.
    noise_std_lpm, seed: the flowmeter's white noise [l/min] and the seed of the meter's and
    the position sensor's noise.
    """

    def __init__(self, spec, noise_std_lpm=0.0, seed=0, position0=0.0, sections_open=None):
        if not isinstance(spec, SprayerSpec):
            raise ValueError(f'spec must be a SprayerSpec, got {type(spec).__name__}')
        if not (math.isfinite(position0) and 0.0 <= position0 <= 1.0):
            raise ValueError(f'position0 must be in [0, 1], got {position0}')
        self.spec = spec
        self._last_split = None           # (spec, (x, states, pump flow), its FlowSplit)
        self.meter = Flowmeter(spec.meter_min_lpm, spec.meter_max_lpm, spec.meter_below_range,
                               noise_std_lpm, seed)
        self._position_rng = np.random.default_rng([int(seed), 1])
        n = spec.layout.count
        self._states = ((True,) * n if sections_open is None
                        else _as_states(spec.layout, sections_open))
        self._pending = [None] * n        # per section: (target state, switch time [s])
        self._refill = [0.0] * n          # per section: volume still to fill [l]
        self._filled_s = [None] * n       # per section: when its line was last filled [s]
        self._k = 0                       # samples since the start
        self._omega = 0.0                 # motor (plunger) speed [rad/s]
        self._theta = position0 * spec.valve_travel_rad
        self._engine_rpm = None
        self._engine_schedule = None
        #: Volumes since the start [l], by :data:`VOLUMES`: what the pump delivered and
        #: what left by each outlet (left-rectangle sums over the sub-steps).
        self.volumes_l = dict.fromkeys(VOLUMES, 0.0)
        #: Per section, what its nozzles passed since the start [l] (the same sums).
        self.section_volumes_l = [0.0] * n
        self._settle_meter()
        self._duty = 0.0
        self.sample = self._sample(self.meter.measure(self._delayed[0]))

    @classmethod
    def from_spec(cls, spec, noise_std_lpm=0.0, seed=0, **kwargs):
        """The plant of ``spec``: a :class:`SprayerSpec` or a name or path for
        :func:`load_sprayer`."""
        if not isinstance(spec, SprayerSpec):
            spec = load_sprayer(spec)
        return cls(spec, noise_std_lpm, seed, **kwargs)

    # -- state --------------------------------------------------------------------------

    @property
    def t_s(self):
        """Plant time [s]: samples stepped times the sample time."""
        return self._k * self.spec.sample_time_s

    @property
    def section_states(self):
        """The actual section valve states, tuple of bools."""
        return self._states

    @property
    def valve_position(self):
        """Plunger position θ / travel, 0-1."""
        return self._theta / self.spec.valve_travel_rad

    @property
    def pump_flow_lpm(self):
        """The pump's present flow [l/min]."""
        return self.spec.pump_flow(self._engine_rpm)

    @property
    def refilling(self):
        """Per section: True while its line is still refilling, tuple of bools."""
        return tuple(r > 0.0 for r in self._refill)

    @property
    def line_filled_s(self):
        """Per section, the instant its line was last filled after an opening [s] (within
        the sub-step, as the inflow reached the volume; the opening itself without a
        refill volume), or None if it has not opened since the start."""
        return tuple(self._filled_s)

    @property
    def pending_switches(self):
        """Per section, the switch commanded and not yet made, (state, due instant [s]), or
        None; the plant makes it at the first internal sub-step at or after the instant."""
        return tuple(self._pending)

    def _settle_meter(self):
        """The flowmeter's lag and delay line at rest at the present flow."""
        q = self._split(self.valve_position, self._states).meter_true_lpm
        self._meter_lag = q
        self._delayed = [q] * (self.spec.meter_delay_samples + 1)

    def set_operating_point(self, nozzle_flow_lpm):
        """Put the plant at rest (motor stopped, meter settled, lines full) where the nozzles
        pass ``nozzle_flow_lpm`` [l/min] with the present sections and pump flow; return the
        valve position. Raises ValueError if the valve cannot reach it."""
        x = operating_position(self.spec, nozzle_flow_lpm, self._states, self.pump_flow_lpm)
        self._theta = x * self.spec.valve_travel_rad
        self._omega = 0.0
        self._refill = [0.0] * self.spec.layout.count
        self._settle_meter()
        self.sample = self._sample(self.meter.measure(self._delayed[0]))
        return x

    # -- the algebraic split ------------------------------------------------------------

    def _split(self, x, states):
        # A sub-step starts where the one before ended: flow_split is a function of the
        # spec, the position, the sections and the pump flow alone, so the last one is kept.
        key = (x, states, self.pump_flow_lpm)
        if self._last_split is None or self._last_split[0] is not self.spec or \
                self._last_split[1] != key:
            self._last_split = (self.spec, key, flow_split(self.spec, *key))
        return self._last_split[2]

    # -- inputs -------------------------------------------------------------------------

    def set_engine_speed(self, rpm):
        """The engine speed an engine-driven pump runs at from now on: a number [rpm] held
        until set again, a schedule (a callable of the plant time [s] returning rpm,
        evaluated at every internal sub-step), or None for the rated speed. A
        constant-speed pump ignores it (its flow stays ``pump_flow_lpm``); the sample
        reports it all the same."""
        self._engine_schedule = rpm if callable(rpm) else None
        self._engine_rpm = None if callable(rpm) else self._checked_rpm(rpm)
        if self._engine_schedule is not None:
            self._engine_at(self.t_s)

    @staticmethod
    def _checked_rpm(rpm):
        if rpm is None:
            return None
        value = float(rpm)
        if not (math.isfinite(value) and value >= 0.0):
            raise ValueError(f'engine speed must be finite and >= 0, got {rpm}')
        return value

    def _engine_at(self, t_s):
        """The engine speed of the schedule, if any, at ``t_s`` [s]."""
        if self._engine_schedule is not None:
            self._engine_rpm = self._checked_rpm(self._engine_schedule(t_s))

    def command_sections(self, states, t_s=None):
        """Command the section valves to ``states`` (one bool per section, True = open) at
        time ``t_s`` [s] (default: now). A section whose command differs from its actual
        state switches at ``t_s`` plus its opening or closing latency (at the first internal
        sub-step from then); a command back to the actual state before then cancels the
        switch, and a repeated command keeps the earlier switching time."""
        states = _as_states(self.spec.layout, states)
        if t_s is None:
            t_s = self.t_s
        if not math.isfinite(t_s):
            raise ValueError(f'command time must be finite, got {t_s}')
        for i, target in enumerate(states):
            if target == self._states[i]:
                self._pending[i] = None
            elif self._pending[i] is None or self._pending[i][0] != target:
                latency = (self.spec.section_open_latency_s if target
                           else self.spec.section_close_latency_s)
                self._pending[i] = (target, float(t_s) + latency)

    def _apply_switches(self, t_s):
        """Switch the sections whose switching time has come by ``t_s``; a section that
        opens must refill its line first."""
        if self._pending.count(None) == len(self._pending):
            return                      # nothing commanded (most sub-steps)
        eps = 1e-9 * self.spec.substep_s
        if not any(p is not None and p[1] <= t_s + eps for p in self._pending):
            return
        states = list(self._states)
        for i, p in enumerate(self._pending):
            if p is not None and p[1] <= t_s + eps:
                states[i] = p[0]
                self._pending[i] = None
                self._refill[i] = (self.spec.layout.sections[i] * self.spec.refill_l_per_nozzle
                                   if p[0] else 0.0)
                if p[0] and self._refill[i] <= 0.0:
                    self._filled_s[i] = t_s
        self._states = tuple(states)

    def _account(self, split, h, t_s):
        """Book one sub-step of ``h`` [s] from ``t_s`` [s] at ``split``: the volumes, and
        the refilling sections' lines take their inflow until full (the rest of the
        sub-step's inflow leaves by the nozzles)."""
        vol = self.volumes_l
        to_l = h / 60.0
        vol['pump'] += self.pump_flow_lpm * to_l
        vol['bypass'] += split.bypass_flow_lpm * to_l
        vol['return'] += split.return_flow_lpm * to_l
        vol['relief'] += split.relief_flow_lpm * to_l
        refill, sections = self._refill, self.section_volumes_l
        nozzles = vol['nozzles']
        for i, q in enumerate(split.section_flow_lpm):
            v = q * to_l
            if refill[i] > 0.0:
                filled = min(v, refill[i])
                refill[i] -= filled
                vol['refill'] += filled
                if refill[i] <= 0.0:
                    self._filled_s[i] = t_s + h * filled / v
                v -= filled
            nozzles += v
            sections[i] += v
        vol['nozzles'] = nozzles

    def step(self, duty_pct):
        """Hold the valve duty ``duty_pct`` [%] (clipped to ±100) over one sample; return
        the :class:`SprayerSample` at its end. Raises ValueError for a non-finite duty."""
        try:
            duty = float(duty_pct)
        except (TypeError, ValueError):
            raise ValueError(f'valve duty must be a number, got {duty_pct!r}') from None
        if not math.isfinite(duty):
            raise ValueError(f'valve duty must be finite, got {duty_pct}')
        duty = min(max(duty, -100.0), 100.0)
        spec = self.spec
        h, n = spec.substep_s, spec.substeps
        travel = spec.valve_travel_rad
        # The drive: the dead zone swallows small duties, the motor settles to this speed.
        w_cmd = spec.plunger_speed_rad_s(duty)
        tau_m, tau_f = spec.valve_motor_lag_s, spec.meter_lag_s
        em = math.exp(-h / tau_m) if tau_m > 0.0 else 0.0
        ef = math.exp(-h / tau_f) if tau_f > 0.0 else 0.0
        t0 = self.t_s
        peak_line = peak_boom = 0.0
        for i in range(n):
            self._apply_switches(t0 + i * h)
            self._engine_at(t0 + i * h)
            split0 = self._split(self._theta / travel, self._states)
            self._account(split0, h, t0 + i * h)
            u0 = split0.meter_true_lpm
            # Motor and plunger: exact for the duty held over the sub-step.
            dw = self._omega - w_cmd
            theta = self._theta + w_cmd * h + dw * tau_m * (1.0 - em)
            omega = w_cmd + dw * em
            if theta <= 0.0 or theta >= travel:
                # At a stop the plunger stands and the motor stalls.
                theta = min(max(theta, 0.0), travel)
                omega = 0.0
            self._theta, self._omega = theta, omega
            split1 = self._split(theta / travel, self._states)
            u1 = split1.meter_true_lpm
            peak_line = max(peak_line, split0.line_pressure_bar, split1.line_pressure_bar)
            peak_boom = max(peak_boom, split0.boom_pressure_bar, split1.boom_pressure_bar)
            # Meter lag: exact for its input varying linearly over the sub-step.
            if tau_f > 0.0:
                slope_tau = (u1 - u0) * tau_f / h
                self._meter_lag = u1 + (self._meter_lag - u0) * ef - slope_tau * (1.0 - ef)
            else:
                self._meter_lag = u1
        self._k += 1
        self._apply_switches(self.t_s)
        self._engine_at(self.t_s)
        self._duty = duty
        # The processing delay: the reading now is the lagged flow of d samples ago.
        self._delayed.append(self._meter_lag)
        del self._delayed[0]
        self.sample = self._sample(self.meter.measure(self._delayed[0]), peak_line, peak_boom)
        return self.sample

    def _position_reading(self):
        """The position sensor's reading of θ [rad]: noise, then the quantum; None without
        a sensor."""
        spec = self.spec
        if not spec.valve_position_sensor:
            return None
        theta = self._theta
        if spec.valve_position_noise_rad > 0.0:
            theta += spec.valve_position_noise_rad * float(self._position_rng.standard_normal())
        if spec.valve_position_resolution_rad > 0.0:
            q = spec.valve_position_resolution_rad
            theta = q * math.floor(theta / q + 0.5)
        return theta

    def _sample(self, reading, peak_line=None, peak_boom=None):
        split = self._split(self.valve_position, self._states)
        refilling = self.refilling
        section = tuple(0.0 if r else q for q, r in zip(split.section_flow_lpm, refilling))
        refill = math.fsum(q for q, r in zip(split.section_flow_lpm, refilling) if r)
        return SprayerSample(
            t_s=self.t_s, duty_pct=self._duty, nozzle_flow_lpm=math.fsum(section),
            section_flow_lpm=section, refill_flow_lpm=refill,
            bypass_flow_lpm=split.bypass_flow_lpm, return_flow_lpm=split.return_flow_lpm,
            relief_flow_lpm=split.relief_flow_lpm, pump_flow_lpm=self.pump_flow_lpm,
            engine_speed_rpm=self._engine_rpm, line_pressure_bar=split.line_pressure_bar,
            boom_pressure_bar=split.boom_pressure_bar,
            peak_line_pressure_bar=max(split.line_pressure_bar, peak_line or 0.0),
            peak_boom_pressure_bar=max(split.boom_pressure_bar, peak_boom or 0.0),
            meter_true_lpm=split.meter_true_lpm, meter_lpm=reading.flow_lpm,
            meter_status=reading.status, valve_angle_rad=self._theta,
            valve_position=self.valve_position, valve_position_rad=self._position_reading(),
            section_states=self._states)

    def linearised_model(self, flow_lpm, sections_open=None):
        """:func:`linearised_model` of this plant's spec at its present pump flow."""
        return linearised_model(self.spec, flow_lpm, sections_open, self.pump_flow_lpm)


# -- the linearisation -----------------------------------------------------------------

def linear_state_space(spec, flow_lpm, sections_open=None, pump_flow_lpm=None):
    """The small-signal dynamics at the operating point ``flow_lpm`` (nozzle flow [l/min])
    with the pump delivering ``pump_flow_lpm`` (default: its nominal flow) as the continuous
    state space ``(A, B, C, D)``: duty beyond the drive's dead zone [%] to the flowmeter's
    lagged reading [l/min], states (motor speed [rad/s] if it lags, θ [rad], meter lag
    [l/min] if it lags); the processing delay is not in it."""
    states = (True,) * spec.layout.count if sections_open is None else _as_states(
        spec.layout, sections_open)
    x = operating_position(spec, flow_lpm, states, pump_flow_lpm)
    gain = meter_gain(spec, x, states, pump_flow_lpm)  # dQ_meter/dθ [l/min per rad]
    k_u = spec.valve_duty_gain                          # rad/s per % duty
    tau_m, tau_f = spec.valve_motor_lag_s, spec.meter_lag_s
    names = (['omega'] if tau_m > 0.0 else []) + ['theta'] + (['q'] if tau_f > 0.0 else [])
    n = len(names)
    a, b, c = np.zeros((n, n)), np.zeros((n, 1)), np.zeros((1, n))
    i = {name: j for j, name in enumerate(names)}
    if tau_m > 0.0:
        a[i['omega'], i['omega']] = -1.0 / tau_m
        b[i['omega'], 0] = k_u / tau_m
        a[i['theta'], i['omega']] = 1.0
    else:
        b[i['theta'], 0] = k_u
    if tau_f > 0.0:
        a[i['q'], i['theta']] = gain / tau_f
        a[i['q'], i['q']] = -1.0 / tau_f
        c[0, i['q']] = 1.0
    else:
        c[0, i['theta']] = gain
    return a, b, c, np.zeros((1, 1))


def linearised_model(spec, flow_lpm, sections_open=None, pump_flow_lpm=None):
    """The exact linearisation of ``spec``'s plant at the operating point ``flow_lpm``
    (nozzle flow [l/min]) with ``sections_open`` (default: all) and the pump delivering
    ``pump_flow_lpm`` (default: its nominal flow): duty [%] beyond the drive's dead zone to
    the flowmeter reading [l/min], sampled with a zero-order hold at ``sample_time_s``, the
    meter's processing delay as whole samples. A
    :class:`~sprayer_control.flow.model.PolyModel` for designing a GPC."""
    a, b, c, _ = linear_state_space(spec, flow_lpm, sections_open, pump_flow_lpm)
    ad, bd, cd, _, _ = signal.cont2discrete((a, b, c, np.zeros((1, 1))), spec.sample_time_s,
                                            method='zoh')
    # C adj(zI - A) B = det(zI - A + B C) - det(zI - A) (D = 0): the numerator without
    # the ill-conditioned division of ss2tf; its z^n coefficient is exactly 0, the
    # sampling delay.
    den = np.poly(ad)
    num = np.poly(ad - bd @ cd) - den
    num[0] = 0.0
    return PolyModel(a=den, b=num, delay=spec.meter_delay_samples,
                     sample_time_s=spec.sample_time_s)


# -- anchoring to seed 000 and the gain change with sections ------------------------------

#: Seed 000's operating point: 15 l/min through the boom, every section open.
SEED_FLOW_LPM = 15.0


def nrmse_fit(y, y_hat):
    """NRMSE fit [%] of ``y_hat`` to ``y`` (1-D arrays of equal length):
    ``100 (1 - ||y - y_hat|| / ||y - mean(y)||)``."""
    y, y_hat = np.asarray(y, dtype=float), np.asarray(y_hat, dtype=float)
    if y.shape != y_hat.shape or y.ndim != 1:
        raise ValueError(f'y and y_hat must be 1-D of one length, got {y.shape}, '
                         f'{y_hat.shape}')
    return 100.0 * (1.0 - np.linalg.norm(y - y_hat) / np.linalg.norm(y - np.mean(y)))


def small_signal_step(spec, flow_lpm=SEED_FLOW_LPM, step_pct=2.0, duration_s=18.0,
                      sections_open=None):
    """The nonlinear plant's response to a duty step of ``step_pct`` [%] beyond the drive's
    dead zone (the duty held is ``step_pct`` plus the dead zone, with its sign) from rest
    at the operating point ``flow_lpm`` [l/min] (noise-free): (t [s], reading minus its
    equilibrium [l/min]), arrays of ``duration_s / Ts`` samples, sample k after k steps."""
    plant = SprayerPlant(spec, sections_open=sections_open)
    plant.set_operating_point(flow_lpm)
    y0 = plant.sample.meter_lpm
    n = int(round(duration_s / spec.sample_time_s))
    duty = step_pct + math.copysign(spec.valve_dead_zone_pct, step_pct)
    y = np.array([plant.step(duty).meter_lpm - y0 for _ in range(n)])
    return spec.sample_time_s * np.arange(1, n + 1), y


def model_step(model, step_pct, samples):
    """A :class:`PolyModel`'s response to a step of ``step_pct`` from rest, sample k after
    k steps (as :func:`small_signal_step`)."""
    sim = PolySimulator(model)
    return np.array([sim.step(step_pct) for _ in range(samples)])


def seed_anchor_fit(spec=None, step_pct=2.0, duration_s=18.0):
    """How closely ``spec``'s plant (default: the seed rig) reproduces SEED_FLOW_MODEL at
    seed 000's operating point: a duty step of ``step_pct`` [%] for ``duration_s`` [s]
    from rest at 15 l/min, every section open. Returns (fit [%], t [s], plant response,
    seed model response [l/min]); the fit is :func:`nrmse_fit` of the plant to the seed."""
    spec = load_sprayer(DEFAULT_SPRAYER) if spec is None else spec
    if not math.isclose(spec.sample_time_s, SEED_FLOW_MODEL.sample_time_s):
        raise ValueError(f'the seed model is sampled at {SEED_FLOW_MODEL.sample_time_s} s, '
                         f'{spec.name} at {spec.sample_time_s} s')
    t, y = small_signal_step(spec, SEED_FLOW_LPM, step_pct, duration_s)
    y_seed = model_step(SEED_FLOW_MODEL, step_pct, len(t))
    return nrmse_fit(y_seed, y), t, y, y_seed


@dataclass(frozen=True)
class GainChange:
    """The loop gain with every section open and with only ``few_open`` open, at the same
    per-nozzle flow. nozzle_*_lpm: the nozzles' flow; meter_*_lpm: what the flowmeter then
    reads, the controller's target [l/min]; position_*: valve position (0-1); gain_*:
    dQ_meter/dθ [l/min per rad]; normalised_*: the gain divided by the target, as a PI on
    the error relative to the target sees it [1/rad]."""

    plumbing: str
    return_metering: bool
    few_open: tuple
    nozzle_all_lpm: float
    nozzle_few_lpm: float
    meter_all_lpm: float
    meter_few_lpm: float
    position_all: float
    position_few: float
    gain_all: float
    gain_few: float

    @property
    def normalised_all(self):
        """Gain over target, every section open [1/rad]."""
        return self.gain_all / self.meter_all_lpm

    @property
    def normalised_few(self):
        """Gain over target, ``few_open`` open [1/rad]."""
        return self.gain_few / self.meter_few_lpm

    @property
    def raw_ratio(self):
        """Raw gain with few sections / with all."""
        return self.gain_few / self.gain_all

    @property
    def normalised_ratio(self):
        """Normalised gain with few sections / with all."""
        return self.normalised_few / self.normalised_all


def section_gain_change(spec=None, flow_lpm=SEED_FLOW_LPM, few_open=None):
    """The gain change when sections close, at the same per-nozzle flow: a
    :class:`GainChange`. spec: default the seed rig; flow_lpm: nozzle flow with every
    section open [l/min]; few_open: the sections left open (default: only the first, i.e.
    3 of the seed rig's 4 closed)."""
    spec = load_sprayer(DEFAULT_SPRAYER) if spec is None else spec
    layout = spec.layout
    all_open = (True,) * layout.count
    few = ((True,) + (False,) * (layout.count - 1) if few_open is None
           else _as_states(layout, few_open))
    flow_few = flow_lpm * layout.open_nozzles(few) / layout.nozzles
    x_all = operating_position(spec, flow_lpm, all_open)
    x_few = operating_position(spec, flow_few, few)
    return GainChange(spec.plumbing, spec.return_metering, few, flow_lpm, flow_few,
                      flow_split(spec, x_all, all_open).meter_true_lpm,
                      flow_split(spec, x_few, few).meter_true_lpm, x_all, x_few,
                      meter_gain(spec, x_all, all_open), meter_gain(spec, x_few, few))


@dataclass(frozen=True)
class WindowTravel:
    """Where the nozzles' pressure window lies in the valve's travel, every section open:
    position_lo / position_hi (0-1) and gain_lo / gain_hi (dQ_meter/dθ [l/min per rad]) at
    the window's lower and upper pressure; gain_ref at ``valve_reference_flow_lpm``."""

    position_lo: float
    position_hi: float
    gain_lo: float
    gain_hi: float
    gain_ref: float

    @property
    def travel_pct(self):
        """Share of the valve's travel the window spans [%]."""
        return 100.0 * (self.position_hi - self.position_lo)

    @property
    def gain_ratio(self):
        """The valve's gain at the window's top over its gain at the bottom."""
        return self.gain_hi / self.gain_lo


def window_travel(spec):
    """The :class:`WindowTravel` of ``spec``'s valve. Raises ValueError if the window lies
    outside the valve's reach."""
    states = (True,) * spec.layout.count
    lo, hi = (q * spec.layout.nozzles for q in spec.nozzle.flow_window_lpm())
    x_lo, x_hi = (operating_position(spec, q, states) for q in (lo, hi))
    x_ref = operating_position(spec, spec.valve_reference_flow_lpm, states)
    return WindowTravel(x_lo, x_hi, meter_gain(spec, x_lo, states),
                        meter_gain(spec, x_hi, states), meter_gain(spec, x_ref, states))


def main():
    """Print the seed anchoring fit, the linearised seed-rig model, the gain change when
    3 of its 4 sections close for each plumbing, and where the nozzles' window lies in the
    valve's travel with each characteristic."""
    spec = load_sprayer(DEFAULT_SPRAYER)
    fit, *_ = seed_anchor_fit(spec)
    print(f'seed anchoring fit ({spec.name}, 15 l/min, +2 % duty for 18 s): {fit:.1f} %')
    m = linearised_model(spec, SEED_FLOW_LPM)
    print(f'linearised at 15 l/min: a = {np.round(m.a, 5).tolist()}, '
          f'b = {np.round(m.b, 6).tolist()}, delay = {m.delay}')
    print('3 of 4 sections closed (the first left open), same per-nozzle flow:')
    for plumbing, metering in (('inline', False), ('bypass', False), ('bypass', True)):
        g = section_gain_change(dataclasses.replace(spec, plumbing=plumbing,
                                                    return_metering=metering))
        label = plumbing + (', return metering' if metering else '')
        print(f'  {label}: target {g.meter_all_lpm:.2f} -> {g.meter_few_lpm:.2f} l/min, '
              f'dQ/dθ {g.gain_all:.4f} -> {g.gain_few:.4f} l/min/rad (x{g.raw_ratio:.2f}), '
              f'normalised {g.normalised_all:.5f} -> {g.normalised_few:.5f} 1/rad '
              f'(x{g.normalised_ratio:.2f})')
    print('the nozzles\' 1-5 bar window in the valve\'s travel, every section open:')
    for name in known_sprayers():
        for characteristic in CHARACTERISTICS:
            v = with_characteristic(load_sprayer(name), characteristic)
            w = window_travel(v)
            print(f'  {name}, {characteristic} (R {v.valve_rangeability:g}, g_r '
                  f'{v.valve_return_conductance:.1f}): x {w.position_lo:.3f}-'
                  f'{w.position_hi:.3f} ({w.travel_pct:.0f} % of the travel), dQ/dθ '
                  f'{w.gain_lo:.3f} -> {w.gain_hi:.3f} l/min/rad (x{w.gain_ratio:.2f}), '
                  f'{w.gain_ref:.3f} at {v.valve_reference_flow_lpm:g} l/min')


if __name__ == '__main__':
    main()
