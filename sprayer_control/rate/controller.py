"""The rate controller's policy: a dose [l/ha] at a ground speed over the open sections is
the flow loop's setpoint, every control period, with the nozzles' window, the line's pressure
gate and the minimum-flow floor.

ROS-free. :class:`RateController` turns (target rate, speed, section states, pressure) into a
:class:`RateTarget`; the :class:`~sprayer_control.rate.supervisor.RateSupervisor` conditions
the inputs, runs the flow law on the target and reports the health. Units: l/ha, km/h, m,
l/min and bar, as the names say.
"""

from dataclasses import dataclass
import math

import numpy as np

from sprayer_control.common.params import merged, ParamSpec
from sprayer_control.rate.application import flow_lpm, MAX_RATE_LHA
from sprayer_control.rate.nozzles import nozzle_type, NOZZLES, safe_speed_window_kmh
from sprayer_control.rate.sections import BoomLayout

RATE_PARAMS = (
    ParamSpec('target_rate_lha', 200.0, 'Target application rate when no prescription map '
              'and no rate/target message says otherwise [l/ha].', lo=0.0, hi=MAX_RATE_LHA),
    ParamSpec('nozzle_type', 'ARAG 11005', 'Nozzle type (the orifice law\'s flow at its rating '
              'pressure).', choices=tuple(sorted(NOZZLES))),
    ParamSpec('nozzle_p_min_bar', 1.0, 'Nozzle pressure window, lower end [bar].', lo=0.01,
              hi=100.0),
    ParamSpec('nozzle_p_max_bar', 5.0, 'Nozzle pressure window, upper end [bar].', lo=0.01,
              hi=100.0),
    ParamSpec('section_nozzles', (4.0, 3.0, 3.0, 4.0), 'Nozzles per boom section, left to '
              'right (whole numbers).', read_only=True),
    ParamSpec('nozzle_spacing_m', 0.5, 'Nozzle spacing: the width each nozzle covers [m].',
              lo=0.01, hi=10.0, read_only=True),
    ParamSpec('width_basis', 'open', 'Width the target flow is computed on: open (the open '
              'sections; inline plumbing, or bypass with return-flow metering) or full (the '
              'whole boom: bypass sections without return-flow metering, where the flowmeter '
              'sees the closed sections\' share).', choices=('open', 'full')),
    ParamSpec('regulation_min_speed_kmh', 1.5, 'Regulation off below this ground speed: the '
              'valve holds its position [km/h].', lo=0.0, hi=100.0),
    ParamSpec('min_flow_per_nozzle_lpm', 0.0, 'Minimum-flow floor per open nozzle [l/min] '
              '(0: none); the pressure gate still applies.', lo=0.0, hi=100.0),
    ParamSpec('line_max_pressure_bar', 8.0, 'Pressure gate: the setpoint is capped so that '
              'the boom pressure stays at or below this [bar].', lo=0.01, hi=1000.0),
    ParamSpec('preview', True, 'Give the flow GPC the setpoints ahead when they are known '
              '(planned speed, section schedule, prescription zones ahead on the path).'),
)


def layout_from_config(config):
    """The :class:`BoomLayout` of a parameter dict (``section_nozzles``, ``nozzle_spacing_m``)."""
    return BoomLayout(tuple(config['section_nozzles']), config['nozzle_spacing_m'])


def nozzle_from_config(config):
    """The :class:`NozzleType` of a parameter dict, with its window."""
    return nozzle_type(config['nozzle_type'], config['nozzle_p_min_bar'],
                       config['nozzle_p_max_bar'])


@dataclass(frozen=True)
class RateTarget:
    """What the rate layer asks of the flow loop at one instant.

    flow_lpm: the flow setpoint [l/min], None when regulation is off (the valve holds);
    rate_lha / speed_kmh / width_m: what it was computed from; nozzles: open nozzles;
    demand_lpm: the flow the rate needs before the floor and the gate [l/min];
    limit: None, 'floor' (raised to the minimum flow) or 'gate' (capped by the pressure gate);
    window: None inside the nozzles' window, else 'too_fast' or 'too_slow';
    speed_window_kmh: (lowest, highest) speed that keeps the nozzles in their window at this
    rate, None when not spraying; off: why regulation is off ('speed', 'reversing',
    'sections', 'no_speed'), None when on.
    """

    flow_lpm: float
    rate_lha: float
    speed_kmh: float
    width_m: float
    nozzles: int
    demand_lpm: float = 0.0
    limit: str = None
    window: str = None
    speed_window_kmh: tuple = None
    off: str = None


class RateController:
    """Target rate × ground speed × active width → the flow setpoint.

    config: values by :data:`RATE_PARAMS` name (missing ones take their defaults). Raises
    ValueError with the reason for an invalid one.
    """

    def __init__(self, config=None):
        self.config = self.check(config or {})
        self.layout = layout_from_config(self.config)
        self.nozzle = nozzle_from_config(self.config)

    @staticmethod
    def check(config):
        """The merged configuration, validated (ValueError with the reason)."""
        c = merged(RATE_PARAMS, {k: v for k, v in dict(config).items()
                                 if k in {s.name for s in RATE_PARAMS}})
        layout_from_config(c)
        nozzle_from_config(c)
        return c

    def target(self, rate_lha, speed_kmh, states, pressure_bar=None, flow_lpm_=None):
        """The :class:`RateTarget` for ``rate_lha`` [l/ha] at ``speed_kmh`` [km/h, negative
        reversing; None: unknown] with section ``states`` (one bool per section);
        ``pressure_bar`` and ``flow_lpm_``: the measured boom pressure and flow, for the
        pressure gate (None when unknown).

        Reversing at ``regulation_min_speed_kmh`` or more, regulation is off ('reversing'):
        the valve holds, as below the threshold going forward, and is in place when the
        vehicle drives on."""
        c, layout = self.config, self.layout
        nozzles = layout.open_nozzles(states)
        width = (layout.width_m if c['width_basis'] == 'full' else
                 nozzles * layout.spacing_m)
        if speed_kmh is None:
            return RateTarget(None, rate_lha, math.nan, width, nozzles, off='no_speed')
        speed = float(speed_kmh)
        if nozzles == 0:
            return RateTarget(None, rate_lha, speed, width, 0, off='sections')
        window_kmh = (self.nozzle.speed_window_kmh(rate_lha, layout.spacing_m)
                      if rate_lha > 0.0 else None)
        if speed < c['regulation_min_speed_kmh']:
            off = 'reversing' if speed <= -c['regulation_min_speed_kmh'] and speed < 0 else \
                'speed'
            return RateTarget(None, rate_lha, speed, width, nozzles,
                              speed_window_kmh=window_kmh, off=off)
        demand = flow_lpm(rate_lha, speed, width)
        window = None
        if window_kmh is not None:
            if speed > window_kmh[1]:
                window = 'too_fast'
            elif speed < window_kmh[0]:
                window = 'too_slow'
        # With the full-width basis the metered flow also feeds the closed sections'
        # compensating orifices, which pass what their nozzles would.
        metered = layout.nozzles if c['width_basis'] == 'full' else nozzles
        flow, limit = self.limits(demand, metered, pressure_bar, flow_lpm_)
        return RateTarget(flow, rate_lha, speed, width, nozzles, demand, limit, window,
                          window_kmh)

    def limits(self, demand_lpm, nozzles, pressure_bar=None, flow_lpm_=None):
        """(setpoint, limit): ``demand_lpm`` raised to the floor, then capped by the gate.

        The gate caps the setpoint at the flow the open nozzles pass at the line's maximum
        pressure (orifice law) and, when the measured boom pressure is above it, at the
        measured flow scaled to that pressure, so a line that reads high is brought down
        even when the nozzles are worn or plugged.
        """
        c = self.config
        flow, limit = demand_lpm, None
        floor = c['min_flow_per_nozzle_lpm'] * nozzles
        if flow < floor:
            flow, limit = floor, 'floor'
        p_max = c['line_max_pressure_bar']
        cap = nozzles * self.nozzle.flow_lpm(p_max)
        if pressure_bar is not None and flow_lpm_ is not None and pressure_bar > p_max:
            cap = min(cap, flow_lpm_ * math.sqrt(p_max / pressure_bar))
        if flow > cap:
            flow, limit = cap, 'gate'
        return flow, limit

    def future_flows(self, rates_lha, speeds_kmh, states_ahead, lead=False):
        """Setpoints ahead [l/min] from what is known of the next samples: rates [l/ha],
        speeds [km/h] and section states, one of each per sample (same length); a sample
        where regulation will be off (sections off, too slow) takes the last setpoint
        before it: the valve will hold there, so the law must not aim at 0 and leave the
        valve closed for when the sections open again. None when the first is off; with
        ``lead``, the samples before the first that is on take its setpoint (the valve set
        ahead for it), None when none is."""
        out, last = [], None
        for rate, speed, states in zip(rates_lha, speeds_kmh, states_ahead):
            value = self.target(rate, speed, states).flow_lpm
            value = last if value is None else value
            if value is None and not lead:
                return None
            out.append(value)
            last = value
        if lead and out and last is not None:
            first = next(v for v in out if v is not None)
            out = [first if v is None else v for v in out]
        return np.asarray(out, dtype=float) if out and last is not None else None

    def window_message(self, target):
        """The operator's sentence when ``target`` is outside the nozzles' window, else None:
        'speed too high for ARAG 11005 at 200 l/ha: at most 15.2 km/h' (the limits rounded on
        the safe side: :func:`~sprayer_control.rate.nozzles.safe_speed_window_kmh`)."""
        if target.window is None:
            return None
        lo, hi = safe_speed_window_kmh(*target.speed_window_kmh)
        name, rate = self.nozzle.name, target.rate_lha
        if target.window == 'too_fast':
            return f'speed too high for {name} at {rate:g} l/ha: at most {hi:.1f} km/h'
        return f'speed too low for {name} at {rate:g} l/ha: at least {lo:.1f} km/h'
