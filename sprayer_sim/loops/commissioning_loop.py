"""Commissioning on the simulated sprayer: record an excitation test, identify, design,
and close the loop with the design, without ROS.

The timing is the flow loop's (:mod:`sprayer_sim.loops.flow_loop`): at t_k the plant
advances with the duty of t_(k-1), and the controller acts on the measurement of t_(k-1).
"""

from dataclasses import dataclass

import numpy as np

from sprayer_control.commissioning.design_rules import design_for
from sprayer_control.flow.excitation import ExcitationConfig
from sprayer_control.commissioning.experiment import read_csv
from sprayer_control.commissioning.identification import alternatives, identify, plant_ellipsoid
from sprayer_control.common.params import merged
from sprayer_control.flow.controller import FlowController
from sprayer_control.flow.model import LOOP_DELAY
from sprayer_control.flow.supervisor import FLOW_SUPERVISOR_PARAMS
from sprayer_sim.loops.excitation_loop import PhysicalSprayer, run_excitation
from sprayer_sim.plants.sprayer import linearised_model, load_sprayer, SprayerPlant


@dataclass(frozen=True)
class StepRun:
    """A closed-loop setpoint step on the sprayer plant, arrays of shape (n,) at the control
    instants: t_s [s], setpoint_lpm, flow_lpm (the true flow through the meter), duty_pct;
    iae: ∫|setpoint - flow| dt [l]; overshoot_pct: above the step's final setpoint, in % of
    the step."""

    t_s: np.ndarray
    setpoint_lpm: np.ndarray
    flow_lpm: np.ndarray
    duty_pct: np.ndarray
    iae: float
    overshoot_pct: float


def step_run(spec, config, flow_lpm=15.0, step_lpm=3.0, step_at_s=3.0, duration_s=30.0,
             noise_std_lpm=0.0, seed=0, sections_open=None):
    """The flow controller of ``config`` (flow_controller parameters) on ``spec``'s plant
    (a :class:`~sprayer_sim.plants.sprayer.SprayerSpec` or a name), at rest at ``flow_lpm``
    [l/min], the setpoint stepping by ``step_lpm`` at ``step_at_s`` for ``duration_s`` [s],
    flowmeter noise std ``noise_std_lpm`` [l/min]. Returns a :class:`StepRun`."""
    spec = load_sprayer(spec) if isinstance(spec, str) else spec
    plant = SprayerPlant(spec, noise_std_lpm, seed, sections_open=sections_open)
    plant.set_operating_point(flow_lpm)
    # The meter's range bounds the setpoints and the plausible readings, as in the rate loop.
    controller = FlowController({'max_setpoint_lpm': spec.meter_max_lpm,
                                 'max_flow_lpm': 2.0 * spec.meter_max_lpm, **config})
    ts = spec.sample_time_s
    n = int(round(duration_s / ts))
    t = ts * np.arange(1, n + 1)
    setpoint = np.where(t >= step_at_s, flow_lpm + step_lpm, flow_lpm)
    measured = plant.sample.meter_lpm
    duty = 0.0
    flow, duties = np.empty(n), np.empty(n)
    for k in range(n):
        sample = plant.step(duty)
        duty = controller.step(setpoint[k], measured).duty_pct
        measured = sample.meter_lpm
        flow[k], duties[k] = sample.meter_true_lpm, duty
    err = setpoint - flow
    iae = float(np.trapezoid(np.abs(err), t) / 60.0)
    after = t >= step_at_s
    peak = np.max((flow[after] - (flow_lpm + step_lpm)) * np.sign(step_lpm))
    return StepRun(t_s=t, setpoint_lpm=setpoint, flow_lpm=flow, duty_pct=duties, iae=iae,
                   overshoot_pct=max(0.0, 100.0 * peak / abs(step_lpm)))


def exact_model(spec, flow_lpm, sections_open=None):
    """``spec``'s exact linearisation at ``flow_lpm`` as the flow controller's design model
    (one sample of loop delay added)."""
    spec = load_sprayer(spec) if isinstance(spec, str) else spec
    return linearised_model(spec, flow_lpm, sections_open).with_delay(LOOP_DELAY)


def sprayer_flow_config(spec):
    """The flow_controller parameters a sprayer's own configuration (a
    :class:`~sprayer_sim.plants.sprayer.SprayerSpec` or a name) fixes before it is
    commissioned: its control period, its flowmeter's range (setpoints clamped to its top,
    readings above twice it implausible) and its boom plumbing's working pressure as the
    excitation test's pressure envelope (the flow envelope follows the setpoint)."""
    spec = load_sprayer(spec) if isinstance(spec, str) else spec
    return {'sample_time_s': spec.sample_time_s, 'max_setpoint_lpm': spec.meter_max_lpm,
            'max_flow_lpm': 2.0 * spec.meter_max_lpm,
            'excitation_max_pressure_bar': spec.line_max_pressure_bar}


#: The excitation test of :func:`commission_sprayer`: PRBS ±10 % duty, each bit held 3
#: periods, one period of a 7-bit register (381 periods), as the node's defaults (and its
#: default envelope, the setpoint ± 50 %).
EXCITATION = {'excitation_signal': 'prbs', 'excitation_amplitude_pct': 10.0,
              'excitation_hold_samples': 3, 'excitation_prbs_order': 7}


@dataclass(frozen=True)
class CommissioningRun:
    """One commissioning on a simulated sprayer and its validation.

    status: the excitation test's final state ('done' or 'aborted'); identification:
    the :class:`~sprayer_control.commissioning.identification.Identification` of its log;
    commissioning: the :class:`~sprayer_control.commissioning.design_rules.Commissioning`
    made from it; exact: the plant's exact linearisation (the controller's design model);
    steps: {label: (StepRun with the identified design, StepRun with the reference)} for
    the reference 'same tuning' (the identified design's horizons, weights and T on the
    exact model) and 'own rules' (the rules applied to the exact model).
    """

    status: str
    identification: object
    commissioning: object
    exact: object
    steps: dict


def commission_sprayer(spec, flow_lpm, log_path, noise_std_lpm=0.1, seed=1, step_pct=20.0,
                       excitation=None, check_set=True):
    """Commission ``spec``'s flow loop at ``flow_lpm`` [l/min] as an operator would: the
    flow supervisor regulating with the plant's exact linearisation runs the excitation
    test (``excitation``: parameter overrides of :data:`EXCITATION`) and writes its log to
    ``log_path``; the log is identified and a design made by the rules; then a setpoint
    step of ± ``step_pct`` % closes the loop on the plant with it and with the references.
    Flowmeter noise std ``noise_std_lpm`` [l/min], seeded; ``check_set``: the design checked
    on the plants the record allows as well, as ``sprayer-commission`` does. Returns a
    :class:`CommissioningRun`."""
    spec = load_sprayer(spec) if isinstance(spec, str) else spec
    exact = exact_model(spec, flow_lpm)
    config = {**sprayer_flow_config(spec), 'model_a': exact.a, 'model_b': exact.b,
              'model_delay': exact.delay, 'excitation_log_path': log_path,
              **EXCITATION, **(excitation or {})}
    periods = ExcitationConfig.from_params(merged(FLOW_SUPERVISOR_PARAMS, config)).samples
    rig = PhysicalSprayer(spec, flow_lpm, noise_std_lpm, seed)
    run = run_excitation(config, rig, periods + 40, start_k=20, setpoint_lpm=flow_lpm)
    ident = identify(read_csv(log_path))
    made = design_for(ident.model, ident.noise_std_lpm, alternatives=alternatives(ident),
                      ellipsoid=plant_ellipsoid(ident) if check_set else None)
    own = design_for(exact, ident.noise_std_lpm)
    references = {'same tuning': {**made.params(), 'model_a': exact.a, 'model_b': exact.b,
                                  'model_delay': exact.delay},
                  'own rules': own.params()}
    steps = {}
    for label, reference in references.items():
        steps[label] = tuple(
            tuple(step_run(spec, params, flow_lpm, sign * step_pct / 100.0 * flow_lpm,
                           noise_std_lpm=noise_std_lpm, seed=seed + 1)
                  for params in (made.params(), reference))
            for sign in (1.0, -1.0))
    return CommissioningRun(run.supervisor.excitation.status.state, ident, made, exact, steps)
