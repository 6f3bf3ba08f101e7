"""Spray-liquid flow plant (seed 000 eq 14): the valve and boom piping as a polynomial model."""

import math

from sprayer_control.common.params import merged, ParamSpec
from sprayer_control.flow.model import PolyModel, PolySimulator, SEED_FLOW_MODEL
from sprayer_sim.sensors.flowmeter import Flowmeter

FLOW_PLANT_PARAMS = (
    ParamSpec('sample_time_s', SEED_FLOW_MODEL.sample_time_s,
              'Plant and flowmeter sample period [s].', lo=1e-3, hi=60.0, read_only=True),
    ParamSpec('model_a', SEED_FLOW_MODEL.a, 'Plant A(z^-1) from z^0 (seed eq 14).',
              read_only=True),
    ParamSpec('model_b', SEED_FLOW_MODEL.b,
              'Plant B(z^-1) from z^0 [l/min per % duty]; must start with 0.', read_only=True),
    ParamSpec('model_delay', SEED_FLOW_MODEL.delay, 'Extra plant dead time [samples].',
              lo=0, hi=100, read_only=True),
    ParamSpec('u_limit_pct', 100.0, 'Valve duty saturation ±limit [%].', lo=1e-6, hi=100.0,
              read_only=True),
    ParamSpec('flow0_lpm', 0.0, 'Initial flow [l/min].', lo=0.0, hi=1e3, read_only=True),
    ParamSpec('flowmeter_min_lpm', 5.0, 'Flowmeter range, lower end [l/min].', lo=0.0,
              hi=1e3, read_only=True),
    ParamSpec('flowmeter_max_lpm', 100.0, 'Flowmeter range, upper end (saturates) [l/min].',
              lo=0.0, hi=1e3, read_only=True),
    ParamSpec('flowmeter_below_range', 'pass',
              'Below the range: pass (reads the value, flagged) or zero (low-flow cut-off).',
              choices=('pass', 'zero'), read_only=True),
    ParamSpec('flowmeter_noise_std_lpm', 0.0, 'Flowmeter white-noise standard deviation '
              '[l/min].', lo=0.0, hi=1e3, read_only=True),
    ParamSpec('flowmeter_seed', 0, 'Seed of the flowmeter noise.', lo=0, hi=2**31 - 1,
              read_only=True),
    ParamSpec('command_timeout_s', 1.0,
              'Valve-driver watchdog: with no command for this long the H-bridge stops '
              '(duty 0: the plunger holds) [s].', lo=1e-3, hi=3600.0, read_only=True),
    ParamSpec('faults', (), 'Injected faults, kind@start-end[:value]: stale, stuck_valve, '
              'dead_zone (%), valve_limit (%), noise_burst (l/min), garbage.',
              read_only=True, array_of=str),
)


#: What a 'garbage' flowmeter sends, in turn [l/min].
GARBAGE_LPM = (math.nan, math.inf, -math.inf, 1e308, -12.0, 5e4)


def faulty_reading(reading_lpm, active, rng):
    """The flowmeter value under the active faults: None when stale (nothing published)."""
    if 'stale' in active:
        return None
    if 'garbage' in active:
        return GARBAGE_LPM[int(rng.integers(len(GARBAGE_LPM)))]
    if 'noise_burst' in active:
        return max(0.0, reading_lpm + active['noise_burst'].value * float(rng.standard_normal()))
    return reading_lpm


class FlowPlant:
    """The valve-and-boom flow response: a :class:`~sprayer_control.flow.model.PolyModel` run
    one sample at a time, its input (valve PWM duty Dv [%]) saturated at ±``u_limit_pct``.

    The model is linear: the plunger travel limits (0-94.2 rad) are not modelled.
    """

    def __init__(self, model=SEED_FLOW_MODEL, u_limit_pct=100.0, flow0_lpm=0.0):
        if not (math.isfinite(u_limit_pct) and u_limit_pct > 0.0):
            raise ValueError(f'u_limit_pct must be > 0, got {u_limit_pct}')
        self.model = model
        self.u_limit_pct = float(u_limit_pct)
        self._sim = PolySimulator(model, y0=flow0_lpm)
        self.flow_lpm = float(flow0_lpm)

    @property
    def sample_time_s(self):
        """Sampling period of the model [s]."""
        return self.model.sample_time_s

    def step(self, duty_pct):
        """Advance one sample with ``duty_pct`` [%] held over it; return the flow [l/min]."""
        if not math.isfinite(duty_pct):
            raise ValueError(f'valve duty must be finite, got {duty_pct}')
        u = min(max(float(duty_pct), -self.u_limit_pct), self.u_limit_pct)
        self.flow_lpm = self._sim.step(u)
        return self.flow_lpm


def flow_rig_from_config(config=None):
    """The (FlowPlant, Flowmeter) pair of a parameter dict keyed by FLOW_PLANT_PARAMS names."""
    c = merged(FLOW_PLANT_PARAMS, dict(config or {}))
    model = PolyModel(c['model_a'], c['model_b'], c['model_delay'], c['sample_time_s'])
    plant = FlowPlant(model, c['u_limit_pct'], c['flow0_lpm'])
    meter = Flowmeter(c['flowmeter_min_lpm'], c['flowmeter_max_lpm'], c['flowmeter_below_range'],
                      c['flowmeter_noise_std_lpm'], c['flowmeter_seed'])
    return plant, meter
