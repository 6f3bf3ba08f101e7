"""The algebra of a sprayer's liquid circuit, shared by the simulated plant and the controller
(docs/sprayer.md).

A positive-displacement pump delivers ``Q_p``; a relief valve caps the line pressure at
``pump_max_pressure_bar``; a motorised three-way valve at position ``x`` (0-1) opens its boom
port ``G_b = g_b Φ(x)`` and closes its return port ``G_r = g_r Φ(1 - x)``, Φ the port's
inherent characteristic (:func:`port_opening`); the boom port feeds the manifold, whose
conductance ``K_m`` is the open nozzles' (plus, in 'bypass' plumbing, the compensating
orifices of the closed sections). Orifices: ``Q = G sqrt(Δp)``, G in l/min per sqrt(bar).
The flow split is in closed form (:func:`flow_split`):

    G_eq = G_b K_m / sqrt(G_b² + K_m²),   sqrt(p_line) = min(Q_p / (G_eq + G_r), sqrt(p_relief))
    Q_boom = G_eq sqrt(p_line),   Q_return = G_r sqrt(p_line),   p_boom = (Q_boom / K_m)²

No ROS and no simulator here: the simulator (:mod:`sprayer_sim.plants.sprayer`) integrates the
valve, meter and sections around this algebra, and a controller computes from the same
:class:`Circuit` (the simulator's spec is one) where the valve must stand for a need
(:func:`operating_position`) and the valve's small-signal gain (:func:`meter_gain`).
"""

import dataclasses
from dataclasses import dataclass
import functools
import math

import numpy as np
from scipy import optimize

from sprayer_control.rate.sections import BoomLayout

PLUMBINGS = ('inline', 'bypass')

#: How the pump is driven: at a constant speed, or by the engine (its flow proportional to
#: the engine's speed).
PUMP_DRIVES = ('constant', 'engine')

#: The valve ports' inherent flow characteristics (IEC 60534-2-4's ideal linear and equal
#: percentage, each rescaled to shut at zero travel; :func:`port_opening`).
CHARACTERISTICS = ('linear', 'equal_percentage')


def port_opening(h, characteristic='linear', rangeability=50.0):
    """A port's relative flow coefficient Φ (0 shut, 1 fully open) at relative travel ``h``
    (0-1, clipped).

    'linear': ``Φ = h``. 'equal_percentage': ``Φ = (R^h - 1) / (R - 1)`` with R the
    ``rangeability``: the ideal equal-percentage characteristic of IEC 60534-2-4,
    ``Φ0 exp(n h)`` with its nominal slope ``n = ln(1/Φ0)``, here ``Φ0 = 1/R``, shifted down
    by Φ0 and rescaled so that the port
    shuts at h = 0 and is fully open at h = 1; each step of travel raises the flow
    coefficient by a nearly equal percentage, the slope at full travel is R times the slope
    at closure.
    """
    h = min(max(float(h), 0.0), 1.0)
    if characteristic == 'linear':
        return h
    if characteristic == 'equal_percentage':
        return math.expm1(h * math.log(rangeability)) / (rangeability - 1.0)
    raise ValueError(f'valve characteristic must be one of {CHARACTERISTICS}, got '
                     f'{characteristic!r}')


def port_slope(h, characteristic='linear', rangeability=50.0):
    """dΦ/dh of :func:`port_opening` at relative travel ``h`` (0-1, clipped)."""
    h = min(max(float(h), 0.0), 1.0)
    if characteristic == 'linear':
        return 1.0
    if characteristic == 'equal_percentage':
        ln_r = math.log(rangeability)
        return ln_r * math.exp(h * ln_r) / (rangeability - 1.0)
    raise ValueError(f'valve characteristic must be one of {CHARACTERISTICS}, got '
                     f'{characteristic!r}')


@dataclass(frozen=True)
class Circuit:
    """The hydraulic part of a sprayer and its regulating valve: what the flow split and the
    valve's motion need.

    name: for messages; nozzle: the :class:`~sprayer_control.rate.nozzles.NozzleType`;
    layout: the :class:`~sprayer_control.rate.sections.BoomLayout`; plumbing: 'inline' or
    'bypass'; return_metering: bypass only, the meter excludes the compensating returns;
    pump_flow_lpm: the pump's flow [l/min] (with the 'engine' drive: at
    ``pump_rated_engine_rpm``); pump_max_pressure_bar: the relief valve's setting [bar];
    pump_drive: one of :data:`PUMP_DRIVES`; pump_rated_engine_rpm: the engine speed at which
    an engine-driven pump delivers ``pump_flow_lpm`` [rpm]; valve_travel_rad: the plunger's
    travel [rad]; valve_full_travel_s: its full travel at 100 % duty [s]; valve_motor_lag_s:
    the motor speed's time constant [s]; valve_dead_zone_pct: the drive's dead zone, duty
    whose magnitude is at or below it does not move the motor [%]; valve_boom_conductance
    g_b, valve_return_conductance g_r: the ports fully open [l/min per sqrt(bar)];
    valve_characteristic: one of :data:`CHARACTERISTICS`; valve_rangeability: R of the
    equal-percentage characteristic (> 1); valve_reference_flow_lpm: the nozzle flow, every
    section open, at which ``valve_return_conductance`` was set [l/min]
    (:func:`with_characteristic` keeps the valve's position there).
    """

    name: str
    nozzle: object
    layout: BoomLayout
    plumbing: str
    return_metering: bool
    pump_flow_lpm: float
    pump_max_pressure_bar: float
    pump_drive: str
    pump_rated_engine_rpm: float
    valve_travel_rad: float
    valve_full_travel_s: float
    valve_motor_lag_s: float
    valve_dead_zone_pct: float
    valve_boom_conductance: float
    valve_return_conductance: float
    valve_characteristic: str
    valve_rangeability: float
    valve_reference_flow_lpm: float

    def __post_init__(self):
        if self.plumbing not in PLUMBINGS:
            raise ValueError(f'{self.name}: plumbing must be one of {PLUMBINGS}, got '
                             f'{self.plumbing!r}')
        if self.return_metering and self.plumbing != 'bypass':
            raise ValueError(f'{self.name}: return_metering applies to bypass plumbing only')
        if self.pump_drive not in PUMP_DRIVES:
            raise ValueError(f'{self.name}: pump drive must be one of {PUMP_DRIVES}, got '
                             f'{self.pump_drive!r}')
        if self.valve_characteristic not in CHARACTERISTICS:
            raise ValueError(f'{self.name}: valve characteristic must be one of '
                             f'{CHARACTERISTICS}, got {self.valve_characteristic!r}')
        if not (math.isfinite(self.valve_rangeability) and self.valve_rangeability > 1.0):
            raise ValueError(f'{self.name}: valve_rangeability must be finite and > 1, got '
                             f'{self.valve_rangeability}')
        for field in ('pump_flow_lpm', 'pump_max_pressure_bar', 'pump_rated_engine_rpm',
                      'valve_travel_rad', 'valve_full_travel_s', 'valve_boom_conductance',
                      'valve_return_conductance', 'valve_reference_flow_lpm'):
            value = getattr(self, field)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{self.name}: {field} must be finite and > 0, got {value}')
        if not (math.isfinite(self.valve_motor_lag_s) and self.valve_motor_lag_s >= 0.0):
            raise ValueError(f'{self.name}: valve_motor_lag_s must be finite and >= 0, got '
                             f'{self.valve_motor_lag_s}')
        if not (math.isfinite(self.valve_dead_zone_pct)
                and 0.0 <= self.valve_dead_zone_pct < 100.0):
            raise ValueError(f'{self.name}: valve_dead_zone_pct must be in [0, 100), got '
                             f'{self.valve_dead_zone_pct}')

    # -- the valve ------------------------------------------------------------------------

    def opening(self, h):
        """Φ of this valve's ports at relative travel ``h`` (:func:`port_opening`)."""
        return port_opening(h, self.valve_characteristic, self.valve_rangeability)

    def opening_slope(self, h):
        """dΦ/dh of this valve's ports at relative travel ``h``."""
        return port_slope(h, self.valve_characteristic, self.valve_rangeability)

    @property
    def valve_max_speed_rad_s(self):
        """Plunger speed at 100 % duty [rad/s]."""
        return self.valve_travel_rad / self.valve_full_travel_s

    @property
    def valve_duty_gain(self):
        """Plunger speed per % of duty beyond the dead zone [rad/s per %]."""
        return self.valve_max_speed_rad_s / (100.0 - self.valve_dead_zone_pct)

    def plunger_speed_rad_s(self, duty_pct):
        """The plunger speed the drive settles to at duty ``duty_pct`` [%] (clipped to ±100)
        [rad/s]: 0 within the dead zone ``d``, beyond it ``ω_max (|Dv| - d) / (100 - d)``
        with the duty's sign, so that 100 % still gives the full-travel speed."""
        duty = min(max(float(duty_pct), -100.0), 100.0)
        beyond = max(abs(duty) - self.valve_dead_zone_pct, 0.0)
        return math.copysign(beyond * self.valve_duty_gain, duty) if beyond > 0.0 else 0.0

    # -- the pump -------------------------------------------------------------------------

    def pump_flow(self, engine_rpm=None):
        """The pump's flow [l/min] at ``engine_rpm`` (None: the rated speed): constant with
        the 'constant' drive, ``pump_flow_lpm · rpm / pump_rated_engine_rpm`` with 'engine'."""
        if self.pump_drive == 'constant' or engine_rpm is None:
            return self.pump_flow_lpm
        rpm = float(engine_rpm)
        if not (math.isfinite(rpm) and rpm >= 0.0):
            raise ValueError(f'{self.name}: engine speed must be finite and >= 0, got '
                             f'{engine_rpm}')
        return self.pump_flow_lpm * rpm / self.pump_rated_engine_rpm


@dataclass(frozen=True)
class FlowSplit:
    """The algebraic flow split at one valve position and section state (module doc):
    pressures [bar], flows [l/min], section_flow_lpm a tuple of one per section (what each
    open section takes from the manifold), and meter_true_lpm what passes the flowmeter (see
    ``return_metering``)."""

    line_pressure_bar: float
    boom_pressure_bar: float
    section_flow_lpm: tuple
    nozzle_flow_lpm: float
    bypass_flow_lpm: float
    return_flow_lpm: float
    relief_flow_lpm: float
    meter_true_lpm: float


def as_states(layout, states):
    """``states`` as a tuple of bools; ValueError for a wrong count or a non-boolean."""
    states = tuple(states)
    for s in states:
        if not (isinstance(s, (bool, np.bool_)) or (isinstance(s, (int, np.integer))
                                                    and s in (0, 1))):
            raise ValueError(f'section states must be booleans, got {s!r}')
    return layout.check_states(states)


@functools.lru_cache(maxsize=4096)
def _nozzle_counts(sections, states, bypass):
    """(nozzles open, nozzles on the manifold, (open, nozzles) of each section) of a boom
    of ``sections`` with section ``states`` (tuples); ``bypass``: the closed sections'
    compensating orifices stay on the manifold. A simulated pass asks this at every
    sub-step for the few states it switches between."""
    n_open = sum(n for n, on in zip(sections, states) if on)
    return n_open, sum(sections) if bypass else n_open, tuple(zip(states, sections))


def conductances(circuit, x, states):
    """(G_b, G_r, K_m, K_open): valve ports at position ``x`` (0-1), the manifold and the
    open nozzles [l/min per sqrt(bar)]."""
    k = circuit.nozzle.conductance
    n_open, n_manifold, _ = _nozzle_counts(circuit.layout.sections, tuple(states),
                                           circuit.plumbing == 'bypass')
    return (circuit.valve_boom_conductance * circuit.opening(x),
            circuit.valve_return_conductance * circuit.opening(1.0 - x),
            k * n_manifold, k * n_open)


def series(g_b, k_m):
    """Conductance of two orifices in series [l/min per sqrt(bar)]."""
    return 0.0 if g_b == 0.0 or k_m == 0.0 else g_b * k_m / math.hypot(g_b, k_m)


def flow_split(circuit, x, states, pump_flow_lpm=None):
    """The circuit's flows and pressures at valve position ``x`` (0-1) with the actual
    section ``states`` (tuple of bools) and the pump delivering ``pump_flow_lpm`` [l/min]
    (default: ``circuit.pump_flow_lpm``): a :class:`FlowSplit`, in closed form."""
    g_b, g_r, k_m, _ = conductances(circuit, x, states)
    g_eq = series(g_b, k_m)
    q_p = circuit.pump_flow_lpm if pump_flow_lpm is None else pump_flow_lpm
    p_max = circuit.pump_max_pressure_bar
    g_total = g_eq + g_r
    root = q_p / g_total if g_total > 0.0 else math.inf
    relief_open = root * root > p_max
    if relief_open:
        root = math.sqrt(p_max)
    p_line = root * root
    if k_m == 0.0:
        # No manifold outlet: a dead-headed boom sits at the line pressure (or 0 with the
        # boom port shut).
        p_boom = p_line if g_b > 0.0 else 0.0
    else:
        p_boom = (g_eq / k_m) ** 2 * p_line
    # Each outlet by its own orifice law at the pressure it sees.
    per_nozzle = circuit.nozzle.flow_lpm(p_boom)
    each = _nozzle_counts(circuit.layout.sections, tuple(states),
                          circuit.plumbing == 'bypass')[2]
    section = tuple([n * per_nozzle if on else 0.0 for on, n in each])
    nozzles = math.fsum(section)
    bypass = 0.0
    if circuit.plumbing == 'bypass':
        bypass = math.fsum([n * per_nozzle for on, n in each if not on])
    q_return = g_r * root
    # The relief valve returns what the open orifices cannot pass at its setting.
    relief = q_p - g_total * root if relief_open else 0.0
    if circuit.plumbing == 'bypass' and not circuit.return_metering:
        meter = nozzles + bypass
    else:
        meter = nozzles
    return FlowSplit(p_line, p_boom, section, nozzles, bypass, q_return, relief, meter)


def meter_gain(circuit, x, states, pump_flow_lpm=None):
    """Exact dQ_meter/dθ at valve position ``x`` (0-1) [l/min per rad] (away from the
    stops), the pump delivering ``pump_flow_lpm`` [l/min] (default: the nominal)."""
    g_b, g_r, k_m, k_open = conductances(circuit, x, states)
    if k_m == 0.0:
        return 0.0
    g_eq = series(g_b, k_m)
    d_gb = circuit.valve_boom_conductance * circuit.opening_slope(x)
    d_geq = d_gb * k_m ** 3 / math.hypot(g_b, k_m) ** 3
    d_gr = -circuit.valve_return_conductance * circuit.opening_slope(1.0 - x)
    q_p = circuit.pump_flow_lpm if pump_flow_lpm is None else pump_flow_lpm
    g_total = g_eq + g_r
    if (q_p / g_total) ** 2 > circuit.pump_max_pressure_bar:
        d_q = d_geq * math.sqrt(circuit.pump_max_pressure_bar)      # relief open
    else:
        d_q = q_p * (d_geq * g_r - g_eq * d_gr) / g_total ** 2
    if circuit.plumbing == 'bypass' and circuit.return_metering:
        d_q *= k_open / k_m
    return d_q / circuit.valve_travel_rad


def operating_position(circuit, nozzle_flow_lpm, sections_open=None, pump_flow_lpm=None):
    """Valve position (0-1) at which the nozzles pass ``nozzle_flow_lpm`` [l/min] with
    ``sections_open`` (default: all) and the pump delivering ``pump_flow_lpm`` [l/min]
    (default: the nominal). Raises ValueError if it lies outside the valve's reach."""
    states = (True,) * circuit.layout.count if sections_open is None else as_states(
        circuit.layout, sections_open)
    if not any(states):
        raise ValueError('no operating point with every section closed')
    q = float(nozzle_flow_lpm)

    def flow(x):
        return flow_split(circuit, x, states, pump_flow_lpm).nozzle_flow_lpm

    lo, hi = flow(0.0), flow(1.0)
    if not (math.isfinite(q) and lo < q < hi):
        raise ValueError(f'{circuit.name}: nozzle flow {nozzle_flow_lpm} l/min is outside the '
                         f"valve's reach {lo:.4g}..{hi:.4g} l/min with sections {states}")
    return optimize.brentq(lambda x: flow(x) - q, 0.0, 1.0, xtol=1e-14, rtol=1e-14)


def with_characteristic(circuit, characteristic, rangeability=None):
    """``circuit`` (any :class:`Circuit`, e.g. a simulator's spec: the same type comes back)
    with its valve ports of ``characteristic`` (one of :data:`CHARACTERISTICS`) and
    ``rangeability`` (default: the circuit's), and the return conductance g_r re-solved so
    that the valve stands where it stood before at the reference flow
    ``valve_reference_flow_lpm`` (every section open): at that position the new ports split
    the pump's flow as the old ones did. Raises ValueError if the reference flow is outside
    the valve's reach."""
    states = (True,) * circuit.layout.count
    ref = circuit.valve_reference_flow_lpm
    x_ref = operating_position(circuit, ref, states)
    changed = dataclasses.replace(
        circuit, valve_characteristic=characteristic,
        valve_rangeability=(circuit.valve_rangeability if rangeability is None
                            else float(rangeability)))
    if characteristic == circuit.valve_characteristic and rangeability is None:
        return changed
    # Below the relief, the boom takes Q_p G_eq / (G_eq + G_r) and G_eq does not depend
    # on g_r, so the g_r that keeps the reference flow at x_ref is in closed form.
    g_b, _, k_m, _ = conductances(changed, x_ref, states)
    g_eq = series(g_b, k_m)
    q_p = circuit.pump_flow_lpm
    g_r_needed = g_eq * (q_p - ref) / ref
    g_r = g_r_needed / changed.opening(1.0 - x_ref)
    changed = dataclasses.replace(changed, valve_return_conductance=g_r)
    got = flow_split(changed, x_ref, states).nozzle_flow_lpm
    if not math.isclose(got, ref, rel_tol=1e-9):
        raise ValueError(f'{circuit.name}: no return conductance keeps {ref} l/min at '
                         f'x = {x_ref:.4f} with {characteristic} ports (relief open)')
    return changed
