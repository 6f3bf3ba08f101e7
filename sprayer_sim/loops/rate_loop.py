"""A field pass without ROS: the rate supervisor on the physical sprayer plant, with the
timing of the node graph, scored by the dose that lands on the field.

At t_k = k Ts: the plant advances with the duty of t_(k-1) and publishes its flowmeter and
pressure readings; the pass commands the sections of t_k (the plant's valves switch after
their latency) and the vehicle reports its speed and pose; the supervisor controls from the
newest inputs stamped before t_k (``msg_defs``' timing rule) and every second reports its
health, whose WARN and ERROR messages are the pass's alarms.

**Booking.** Each interval [t_(k-1), t_k] goes to the as-applied record with the section
states that held during it: a section the plant switched within it (at its command time
plus its latency, on the plant's sub-step) is booked for the part it was open, at its flow
at the interval's end if it ended open, else at its start; a section open throughout at its
flow at the end; and these flows are scaled so that the interval holds what the plant's
nozzles passed over it (its integral over the sub-steps). With a prescription map every
strip is scored against the map under it
(:class:`~sprayer_control.rate.as_applied.AsAppliedRecord`). The pass's section schedule is
where the nozzles must spray: the sections are commanded ahead of it by their latency and
the lines' refill (:class:`~sprayer_sim.scenarios.field_pass.LeadSchedule`), a refilling
line passes nothing until it is full, and a section laying nothing where the schedule has
it on lays a dry strip (:func:`book_interval`).

**The need** (:class:`PassNeed`): the flow the open nozzles must pass, the rate under the
open width (:func:`~sprayer_control.rate.supervisor.open_width_rates`, what the rate
controller commands) times the speed and the open width; the trace's ratio and the recovery
times are against it, and the ideal (:mod:`sprayer_sim.loops.ideal`) aims at it.

:func:`run_field_pass` is what ``sprayer-field-pass`` and the demo run; the same
:class:`~sprayer_control.rate.supervisor.RateSupervisor` runs in the ``rate_controller``
node.
"""

from dataclasses import dataclass, field
import math

import numpy as np

from sprayer_control.commissioning.design_rules import check_window, design_for
from sprayer_control.common.health import OK
from sprayer_control.common.params import merged
from sprayer_control.flow.controller import FlowController
from sprayer_control.flow.model import LOOP_DELAY
from sprayer_control.flow.schedule import DesignSchedule, OperatingPointSchedule, open_widths
from sprayer_control.flow.supervisor import FlowSupervisor
from sprayer_control.rate.application import flow_lpm, RATE_CONSTANT
from sprayer_control.rate.as_applied import AsAppliedRecord
from sprayer_control.rate.baseline_pi import BaselineFlowController
from sprayer_control.rate.feedforward import valve_map_of
from sprayer_control.rate.prescription import PrescriptionMap
from sprayer_control.rate.supervisor import (flow_config, open_width_rates, RATE_LOOP_PARAMS,
                                             RateSupervisor)
from sprayer_sim.plants.sprayer import linearised_model, load_sprayer, SprayerPlant, SprayerSpec
from sprayer_sim.scenarios.field_pass import LeadSchedule, standard_pass
from sprayer_sim.scenarios.schedule import to_ns

#: The controllers a pass compares.
CONTROLLERS = ('gpc_preview', 'gpc', 'baseline_pi')
#: The ideal a pass is read against (:mod:`sprayer_sim.loops.ideal`): the valve limited only
#: by its travel rate, causal and with the known future.
IDEALS = ('ideal', 'ideal_preview')
#: Flowmeter noise of a pass [l/min] (seed 000's HIL ran with white noise on the meter).
PASS_NOISE_STD_LPM = 0.1
#: Recovery: back within this band of the target flow [%] ...
RECOVERY_BAND_PCT = 5.0
#: ... and staying there for this long [s].
RECOVERY_HOLD_S = 1.0


def design_speed_kmh(spec, rate_lha):
    """The speed the flow GPC is designed at [km/h]: the middle of the nozzles' window."""
    lo, hi = spec.nozzle.speed_window_kmh(rate_lha, spec.layout.spacing_m)
    return (lo + hi) / 2.0


#: Seed 000's weights (N2 20, Nu 3, λ 1, δ 15, no T), for studies made on them.
SEED_WEIGHTS = {'n1': 1, 'n2': 20, 'nu': 3, 'lambda': 1.0, 'delta': 15.0, 't_filter': (1.0,)}

#: Boom pressures at which the valve's gain is tabulated and the design checked, as
#: fractions of the nozzles' window from its lower to its upper end.
WINDOW_POINTS = np.linspace(0.0, 1.0, 9)


def window_nozzle_flows(spec):
    """Flows per nozzle across the nozzles' pressure window [l/min], shape
    (len(WINDOW_POINTS),), ascending."""
    lo, hi = spec.nozzle.p_min_bar, spec.nozzle.p_max_bar
    return np.array([spec.nozzle.flow_lpm(lo + f * (hi - lo)) for f in WINDOW_POINTS])


def valve_gain_table(spec, model):
    """(flows per nozzle [l/min], the valve's gain there relative to ``model``'s B) over
    the nozzles' window, every section open: the plant's own linearisations' static
    gains."""
    flows = window_nozzle_flows(spec)
    gains = [float(np.sum(linearised_model(spec, q * spec.layout.nozzles).b) /
                   np.sum(model.b)) for q in flows]
    return flows, np.array(gains)


def sprayer_config(spec, rate_lha=200.0, design_flow_lpm=None, feedforward=True, **changes):
    """The rate loop's parameters for a sprayer ``spec``: its boom, nozzles and gate, and the
    flow GPC designed by the package's rules (:func:`~sprayer_control.commissioning.
    design_rules.design_for`, for the pass's flowmeter noise) from the plant's own
    linearisation at ``design_flow_lpm`` (default: ``rate_lha`` at :func:`design_speed_kmh`
    over the whole boom), one sample of loop delay added. With ``feedforward`` the valve is
    driven by the circuit's own static map (:func:`valve_map_of`), the GPC correcting it
    (one design: the map carries the valve's gain); without, the design is scheduled on
    the operating point (the valve's gain over the nozzles' window,
    :func:`valve_gain_table`). ``changes`` override any parameter."""
    if design_flow_lpm is None:
        design_flow_lpm = flow_lpm(rate_lha, design_speed_kmh(spec, rate_lha),
                                   spec.layout.width_m)
    model = linearised_model(spec, design_flow_lpm)
    designed = design_for(model.with_delay(LOOP_DELAY), PASS_NOISE_STD_LPM).params()
    flows, gains = valve_gain_table(spec, model)
    config = {
        'sample_time_s': spec.sample_time_s, 'model_a': model.a, 'model_b': model.b,
        'model_delay': model.delay + LOOP_DELAY,
        'n1': designed['n1'], 'n2': designed['n2'], 'nu': designed['nu'],
        'lambda': designed['lambda'], 'delta': designed['delta'],
        't_filter': tuple(designed['t_filter']),
        'schedule': 'fixed' if feedforward else 'operating_point',
        'schedule_nozzle_flow_lpm': tuple(flows.tolist()),
        'schedule_valve_gain': tuple(gains.tolist()),
        'max_setpoint_lpm': spec.meter_max_lpm, 'max_flow_lpm': 2.0 * spec.meter_max_lpm,
        'target_rate_lha': rate_lha, 'nozzle_type': spec.nozzle.name,
        'nozzle_p_min_bar': spec.nozzle.p_min_bar, 'nozzle_p_max_bar': spec.nozzle.p_max_bar,
        'section_nozzles': tuple(float(n) for n in spec.layout.sections),
        'nozzle_spacing_m': spec.layout.spacing_m,
        'width_basis': 'full' if spec.plumbing == 'bypass' and not spec.return_metering
        else 'open',
        'line_max_pressure_bar': spec.line_max_pressure_bar,
        'speed_source': 'odometry',
        'preview_meter_lag_s': spec.meter_lag_s,
        'feedforward': bool(feedforward), 'valve_full_travel_s': spec.valve_full_travel_s,
        'section_latency_s': spec.section_open_latency_s,
        'valve_position_source': 'sensor' if spec.valve_position_sensor else 'estimate',
        'valve_travel_rad': spec.valve_travel_rad,
        **valve_map_of(spec).params(),
    }
    config.update(changes)
    return config


def window_cases(spec, config):
    """(label, the design the rate loop runs there, the plant's linearisation there with
    the loop delay) at every operating point of the nozzles' window (:data:`WINDOW_POINTS`)
    and every open width of the boom (the first sections open), for
    :func:`~sprayer_control.commissioning.design_rules.check_window`."""
    config = merged(RATE_LOOP_PARAMS, dict(config))
    parts = FlowController.prepare(flow_config(config))
    schedule = DesignSchedule.from_config(config, parts, spec.layout.sections)
    layout = spec.layout
    for q in window_nozzle_flows(spec):
        for n in open_widths(layout.sections):
            states = first_sections(layout, n)
            if states is None:
                continue
            nozzles = layout.open_nozzles(states)
            if isinstance(schedule, OperatingPointSchedule):
                design = schedule.parts(schedule.index(schedule.gain(q, nozzles))).design
            elif schedule is not None:
                design = schedule.parts(nozzles).design
            else:
                design = parts.design
            try:
                plant = linearised_model(spec, q * nozzles, states).with_delay(LOOP_DELAY)
            except ValueError:
                continue                  # beyond the valve's reach with these sections
            yield (f'{q:.3g} l/min per nozzle with {nozzles} of {layout.nozzles} nozzles '
                   f'open', design, plant)


def first_sections(layout, nozzles):
    """The section states with the first sections open that open ``nozzles`` nozzles, or
    None when no such prefix does."""
    total = 0
    for i, n in enumerate(layout.sections):
        total += int(n)
        if total == nozzles:
            return tuple(j <= i for j in range(layout.count))
    return None


def check_pass_design(spec, config):
    """Raise ValueError with the reason when the rate loop's design for ``spec`` is not
    stable with margin at every operating point of the window (:func:`window_cases`)."""
    _, failures = check_window(window_cases(spec, config))
    if failures:
        raise ValueError(f'{spec.name}: the flow design is refused: ' + '; '.join(failures[:3])
                         + (f' (and {len(failures) - 3} more)' if len(failures) > 3 else ''))


def make_supervisor(config, controller, start_ns=0, prescription=None, plan=None):
    """The :class:`RateSupervisor` of ``controller`` (a :data:`CONTROLLERS` name) for
    ``config``: the GPC with or without preview (and with the config's ``schedule``), or the
    baseline PI behind the same supervisor (its error is relative to the target, its own
    normalisation: the schedule is fixed)."""
    if controller not in CONTROLLERS:
        raise ValueError(f'unknown controller {controller!r}; choose one of {CONTROLLERS}')
    config = merged(RATE_LOOP_PARAMS, dict(config, preview=controller == 'gpc_preview'))
    flow = None
    if controller == 'baseline_pi':
        config['schedule'] = 'fixed'
        flow = FlowSupervisor(controller=BaselineFlowController(flow_config(config)),
                              start_ns=start_ns)
    return RateSupervisor(config, start_ns, flow=flow, prescription=prescription, plan=plan)


class PassNeed:
    """What a pass asks of the sprayer ``spec`` along the pass ``fp``: at an instant and with
    section states, the rate under the open width [l/ha] and the flow the open nozzles must
    pass for it [l/min]. ``prescription``: the map (None: ``rate_lha`` everywhere)."""

    def __init__(self, spec, fp, rate_lha, prescription=None):
        self.layout, self.fp = spec.layout, fp
        self.rate_lha, self.prescription = float(rate_lha), prescription

    def rates_lha(self, times_s, states):
        """The rate under the open width at each of ``times_s`` with the states of each
        (a list), shape (m,)."""
        times = np.asarray(times_s, dtype=float).reshape(-1)
        if self.prescription is None:
            return np.full(times.size, self.rate_lha)
        poses = self.fp.poses(times)
        return open_width_rates(self.prescription, self.layout, poses[:, :2], poses[:, 2],
                                states)

    def flows_lpm(self, times_s, states):
        """The flow the nozzles open in ``states`` must pass at each of ``times_s``, shape
        (m,) [l/min] (0 with none open)."""
        times = np.asarray(times_s, dtype=float).reshape(-1)
        widths = np.array([self.layout.active_width_m(s) for s in states], dtype=float)
        speeds = self.fp.speed_kmh(times)
        return self.rates_lha(times, states) * speeds * widths / RATE_CONSTANT


@dataclass
class PassTrace:
    """The pass at the control instants, arrays of shape (n,): t_s [s]; speed_kmh;
    target_lpm (the flow the rate under the commanded open width needs), setpoint_lpm (NaN
    when regulation is off), nozzle_lpm (true), measured_lpm [l/min]; duty_pct;
    pressure_bar (boom); open_sections (actual valves open, int); rate_lha (the rate under
    the open width); ratio: nozzle flow / the flow the rate needs with the sections actually
    open (NaN when none is); valve_position: the plunger's, 0-1."""

    t_s: np.ndarray
    speed_kmh: np.ndarray
    target_lpm: np.ndarray
    setpoint_lpm: np.ndarray
    nozzle_lpm: np.ndarray
    measured_lpm: np.ndarray
    duty_pct: np.ndarray
    pressure_bar: np.ndarray
    open_sections: np.ndarray
    rate_lha: np.ndarray
    ratio: np.ndarray
    valve_position: np.ndarray


@dataclass
class PassResult:
    """A pass: its ``trace``, the ``record`` (AsAppliedRecord), the ``alarms`` (one dict per
    diagnostic raised: t_s, level, message), the ``recovery`` table (one dict per event:
    t_s, kind, label, recovery_s), the figures, and the parts that ran."""

    sprayer: str
    controller: str
    trace: PassTrace
    record: object
    alarms: list
    recovery: list
    figures: dict = field(default_factory=dict)
    scenario: object = None
    spec: object = None
    #: Each section's true flow at each control instant of the trace, (n, sections) [l/min].
    section_flow_lpm: np.ndarray = None
    #: The actual section states at each control instant, (n, sections) bool.
    section_states: np.ndarray = None
    #: The ideal's passes by name (:data:`IDEALS`) when computed, else empty.
    ideal: dict = field(default_factory=dict)
    #: The plant's volumes over the pass by outlet [l] (``SprayerPlant.volumes_l``).
    plant_volumes_l: dict = field(default_factory=dict)
    #: With figures averaged over seeds: each seed's own figures, in the seeds' order.
    seed_figures: list = field(default_factory=list)


def switch_instant_s(due_s, t0_s, t1_s, substep_s):
    """When the plant makes a section switch due at ``due_s`` within the sample [t0, t1]:
    the first internal sub-step at or after it (t0 when already due) [s]."""
    i = math.ceil((due_s - t0_s) / substep_s - 1e-6)
    return t0_s if i <= 0 else min(t1_s, t0_s + i * substep_s)


def book_interval(record, fp, t0_s, t1_s, before, after, pending, substep_s, target=None,
                  volume_l=None, refilling=None, filled_s=None, plan=None,
                  section_volumes_l=None):
    """Book the interval [``t0_s``, ``t1_s``] into ``record`` with the section states that
    held during it (the module's rule). before, after: the plant's samples at its ends
    (:class:`~sprayer_sim.plants.sprayer.SprayerSample`); pending: the plant's pending
    switches at t0 (``SprayerPlant.pending_switches``); target: the dose [l/ha] for a
    record without a map; volume_l: what the nozzles passed over the interval [l] (the
    plant's integral over its sub-steps), to which the booked flows are scaled, their
    shares as the rule gives them (None: as they are).

    With ``refilling`` (per section: its line refilling at t0, ``SprayerPlant.refilling``)
    and ``filled_s`` (per section: when its line was last filled, ``SprayerPlant.
    line_filled_s``, after the interval) a section whose line refills passes nothing until
    it is full, cut at that instant; with ``plan`` (the nozzles' schedule, ``states_at``
    and ``section_events``: the area to be sprayed) such a section and a closed one lay a
    dry strip (0 l/ha) where the plan has them on and nothing where it has them off, and
    the interval is also cut at the plan's switches; without ``plan`` (a section controller
    deciding on the way, whose coverage map has the ground a refilling line leaves dry)
    a refilling line lays nothing and is booked nothing. ``section_volumes_l`` (per section,
    what its nozzles passed over the interval [l]) gives the flow of a section that sprayed
    between the samples but shows none at either (its line refilling at t0, filled within
    the interval, closed by t1): its volume over the time it sprayed. Returns the number of
    pieces booked."""
    s0, s1 = before.section_states, after.section_states
    f0, f1 = before.section_flow_lpm, after.section_flow_lpm
    n = len(s1)
    cuts = {}
    for i, (a, b) in enumerate(zip(s0, s1)):
        if a != b:
            due = pending[i][1] if pending[i] is not None else t0_s
            cuts[i] = switch_instant_s(due, t0_s, t1_s, substep_s)
    # Per section, the stretch of the interval its line was refilling, [start, end).
    dry = {}
    if refilling is not None and filled_s is not None:
        for i in range(n):
            opened = i in cuts and s1[i]
            if not (refilling[i] or opened):
                continue
            start = cuts[i] if opened else t0_s
            # Filled at the interval's start is filled within it: the plant's sub-step
            # clock may put that instant a rounding before the sample's (the line refilling
            # at t0 and full from its first sub-step).
            filled = filled_s[i] is not None and filled_s[i] >= start - 1e-6 * substep_s
            end = max(filled_s[i], start) if filled else math.inf
            if end > start:
                dry[i] = (start, min(end, t1_s))
    plan_cuts = ([t for t, _ in plan.section_events if t0_s < t < t1_s]
                 if plan is not None else [])
    flows = np.array([f1[i] if s1[i] else f0[i] for i in range(n)], dtype=float)
    edges = sorted({t0_s, t1_s, *cuts.values(), *(e for _, e in dry.values()), *plan_cuts})
    pieces = []
    for a, b in zip(edges[:-1], edges[1:]):
        if b - a <= 1e-9 * substep_s:
            continue
        on = [s1[i] if i in cuts and cuts[i] <= a else s0[i] for i in range(n)]
        wet = [on[i] and not (i in dry and dry[i][0] <= a < dry[i][1]) for i in range(n)]
        if plan is not None:
            planned = plan.states_at(a)
            booked = [wet[i] or bool(planned[i]) for i in range(n)]
        elif dry:
            booked = wet
        else:
            booked, wet = on, on
        pieces.append((a, b, booked, wet))
    if section_volumes_l is not None:
        for i in np.flatnonzero(flows == 0.0):
            wet_s = sum(b - a for a, b, _, wet in pieces if wet[i])
            if wet_s > 0.0 and section_volumes_l[i] > 0.0:
                flows[i] = 60.0 * section_volumes_l[i] / wet_s
    if volume_l is not None:
        booked_l = sum(float(np.sum(flows[np.array(wet, dtype=bool)])) * (b - a) / 60.0
                       for a, b, _, wet in pieces)
        if booked_l > 0.0:
            flows = flows * (volume_l / booked_l)
    for a, b, booked, wet in pieces:
        record.add(a, *fp.pose(a), float(fp.speed_ms((a + b) / 2.0)), b - a,
                   np.where(wet, flows, 0.0), target, booked)
    return len(pieces)


def drive_pass(spec, fp, plant, need, control, n, name='controller', sections=None):
    """Run ``plant`` (a :class:`SprayerPlant`) over the first ``n`` control instants of the
    pass ``fp`` with ``control(t_ns, commanded_states, sample)`` -> (duty [%], setpoint
    [l/min] or None) at each, booking every interval and scoring against ``need``
    (:class:`PassNeed`); ``sections(t_s)``: the states to command at each instant (default
    the pass's schedule as the nozzles' one, commanded ahead by
    :class:`~sprayer_sim.scenarios.field_pass.LeadSchedule`, and
    booked against it: a section laying nothing where it has the section on lays a dry
    strip; a section controller deciding on the way: its commands, the plant's states
    booked; or a list of ``(t_k, states)``, the commands a section control stepping faster
    than this loop issued since the last instant, each given to the plant at its own time
    (a latency after it, at least a sample: after ``t_s``), the last one the states the
    controller sees). Returns the :class:`PassResult` (figures, alarms and recovery filled
    in by the caller)."""
    ts = spec.sample_time_s
    ts_ns = to_ns(ts)
    plan = None
    if sections is None:
        plan, sections = fp, LeadSchedule(spec, fp, need.rate_lha).states_at
    if need.prescription is not None:
        record, target = AsAppliedRecord(spec.layout, need.prescription), None
    else:
        record, target = AsAppliedRecord(spec.layout), need.rate_lha
    rows, flows, actual, commanded = [], [], [], []
    duty, before = 0.0, plant.sample
    for k in range(1, n + 1):
        t_ns = k * ts_ns
        t = t_ns * 1e-9
        pending = plant.pending_switches
        refilling = plant.refilling
        sprayed_l = plant.volumes_l['nozzles']
        section_l = list(plant.section_volumes_l)
        sample = plant.step(duty)
        book_interval(record, fp, t - ts, t, before, sample, pending, spec.substep_s,
                      target, plant.volumes_l['nozzles'] - sprayed_l, refilling,
                      plant.line_filled_s, plan,
                      [v - v0 for v, v0 in zip(plant.section_volumes_l, section_l)])
        before = sample
        issued = sections(t)
        if isinstance(issued, list):
            for t_k, states in issued:
                plant.command_sections(states, t_k)
        else:
            states = issued
            plant.command_sections(states, t)
        duty, setpoint = control(t_ns, states, sample)
        flows.append(sample.section_flow_lpm)
        actual.append(sample.section_states)
        commanded.append(states)
        rows.append((t, sample.nozzle_flow_lpm, sample.meter_lpm, duty,
                     sample.boom_pressure_bar, sum(sample.section_states),
                     math.nan if setpoint is None else setpoint, sample.valve_position))
    t, nozzle, meter, duty_, pressure, n_open, setpoints, position = (
        np.array(c, dtype=float) for c in zip(*rows))
    need_cmd = need.flows_lpm(t, commanded)
    need_act = need.flows_lpm(t, actual)
    with np.errstate(divide='ignore', invalid='ignore'):
        ratio = np.where(need_act > 0.0, nozzle / need_act, math.nan)
    trace = PassTrace(t, need.fp.speed_kmh(t), need_cmd, setpoints, nozzle, meter, duty_,
                      pressure, n_open, need.rates_lha(t, actual), ratio, position)
    return PassResult(spec.name, name, trace, record, [], [], scenario=fp, spec=spec,
                      section_flow_lpm=np.array(flows, dtype=float),
                      section_states=np.array(actual, dtype=bool),
                      plant_volumes_l=dict(plant.volumes_l))


def pass_setup(sprayer, rate_lha=200.0, zone_rate_lha=150.0, scenario=None):
    """(spec, pass, need) of a pass: the sprayer (a shipped name, a YAML path or a
    :class:`~sprayer_sim.plants.sprayer.SprayerSpec`), ``scenario`` or the standard pass,
    and its :class:`PassNeed` (a map when the pass has zones)."""
    spec = sprayer if isinstance(sprayer, SprayerSpec) else load_sprayer(sprayer)
    fp = (scenario if scenario is not None
          else standard_pass(spec.layout, spec.nozzle, rate_lha, zone_rate_lha))
    # A pass without zones has no map: the target rate everywhere.
    prescription = (PrescriptionMap.from_zones(fp.zone_polygons(), default_rate_lha=rate_lha)
                    if fp.zones else None)
    return spec, fp, PassNeed(spec, fp, rate_lha, prescription)


def pass_instants(spec, fp, duration_s=None):
    """The number of control instants of the pass ``fp`` (or of its first ``duration_s``)."""
    return int(to_ns(fp.duration_s if duration_s is None else duration_s)
               // to_ns(spec.sample_time_s))


def start_plant(spec, fp, rate_lha, initial_speed_kmh, noise_std_lpm=0.0, seed=0):
    """The plant at the pass's start: the valve at rest where ``initial_speed_kmh`` at
    ``rate_lha`` needs it over the whole boom, the sections as the pass starts them and the
    meter settled with them (the sprayer has stood so)."""
    plant = SprayerPlant.from_spec(spec, noise_std_lpm, seed)
    x = plant.set_operating_point(flow_lpm(rate_lha, initial_speed_kmh, spec.layout.width_m))
    return SprayerPlant(spec, noise_std_lpm, seed, position0=x,
                        sections_open=fp.states_at(0.0))


def control_step(sup, t_ns, states, speed_m_s, pose, sample, issued=None):
    """One control instant of the rate supervisor ``sup`` at ``t_ns`` [ns], as the node
    takes its inputs: the commanded section ``states`` (or ``issued``, a list of ``(t_s,
    states)``: each command a faster section control issued since the last instant, each
    stamped when it was, as the node receives them), the ground speed [m/s] and the pose
    (x [m], y [m], heading [rad]) now, then the step, then the plant's ``sample`` (the
    meter, the boom pressure, the valve position where there is a sensor) for the next.
    Returns the :class:`~sprayer_control.rate.supervisor.RateStep`."""
    for t_k, commanded in ([(t_ns * 1e-9, states)] if issued is None else issued):
        sup.on_sections(t_ns, to_ns(t_k), commanded)
    sup.on_speed(t_ns, t_ns, speed_m_s)
    sup.on_pose(t_ns, t_ns, *pose)
    step = sup.control(t_ns)
    sup.on_flow(t_ns, t_ns, sample.meter_lpm)
    sup.on_pressure(t_ns, t_ns, sample.boom_pressure_bar)
    if sample.valve_position_rad is not None:
        sup.on_position(t_ns, t_ns, sample.valve_position_rad)
    return step


def run_field_pass(sprayer='seed_rig', controller='gpc_preview', seed=0, rate_lha=200.0,
                   zone_rate_lha=150.0, noise_std_lpm=PASS_NOISE_STD_LPM, changes=None,
                   use_plan=True, duration_s=None, scenario=None, initial_speed_kmh=8.0,
                   ideal=False, map_error=0.0):
    """Run the standard pass (:func:`~sprayer_sim.scenarios.field_pass.standard_pass`) of
    ``sprayer`` (a shipped name, a YAML path or a SprayerSpec) with ``controller`` (a
    :data:`CONTROLLERS` or :data:`IDEALS` name); ``seed`` the flowmeter noise's;
    ``changes``: parameter overrides; ``use_plan``: the controller knows the planned speeds
    and section schedule (else only the prescription map ahead, as the node does);
    ``duration_s``: stop early; ``scenario``: another
    :class:`~sprayer_sim.scenarios.field_pass.FieldPass` to run instead of the standard
    one; ``initial_speed_kmh``: the valve starts where this speed at the rate needs it;
    ``ideal``: also run the ideal (True, or a dict of its passes already run on the same
    pass) and add its figures (:func:`ideal_figures`); ``map_error``: the feedforward's
    valve map off by this fraction (0.15: 15 % high). Returns the :class:`PassResult`."""
    spec, fp, need = pass_setup(sprayer, rate_lha, zone_rate_lha, scenario)
    n = pass_instants(spec, fp, duration_s)
    if controller in IDEALS:
        from sprayer_sim.loops.ideal import ideal_passes
        result = ideal_passes(spec, fp, need, n, rate_lha, initial_speed_kmh)[controller]
        result.figures = pass_figures(result)
        return result
    changes = dict(changes or {})
    if changes.get('adaptation'):
        # The adaptation sets the duty model itself: it runs on the fixed schedule, on the
        # duty (no feedforward).
        changes.setdefault('schedule', 'fixed')
        changes.setdefault('feedforward', False)
    if map_error:
        changes.update(valve_map_of(spec, map_error).params())
    config = sprayer_config(spec, rate_lha, **changes)
    if controller != 'baseline_pi' and not config['feedforward']:
        # With the feedforward the GPC's plant is its design model at every operating
        # point (the map carries the valve's gain): nothing to check over the window.
        check_pass_design(spec, config)
    sup = make_supervisor(config, controller, prescription=need.prescription,
                          plan=LeadSchedule(spec, fp, rate_lha) if use_plan else None)
    plant = start_plant(spec, fp, rate_lha, initial_speed_kmh, noise_std_lpm, seed)
    alarms, health = [], {'next': 1.0, 'last': None}

    def control(t_ns, states, sample):
        t = t_ns * 1e-9
        step = control_step(sup, t_ns, states, float(fp.speed_ms(t)), fp.pose(t), sample)
        if t + 1e-9 >= health['next']:
            health['next'] += 1.0
            h = sup.health(t_ns)
            key = (h.level, h.message)
            if h.level > OK and key != health['last']:
                alarms.append({'t_s': round(t, 3), 'level': h.level, 'message': h.message})
            health['last'] = key if h.level > OK else None
        return step.duty_pct, step.target.flow_lpm

    result = drive_pass(spec, fp, plant, need, control, n, controller)
    result.alarms = alarms
    result.recovery = recovery_table(result.trace, fp.events)
    if ideal:
        if ideal is True:
            from sprayer_sim.loops.ideal import ideal_passes
            ideal = ideal_passes(spec, fp, need, n, rate_lha, initial_speed_kmh)
        result.ideal = dict(ideal)
    result.figures = pass_figures(result)
    return result


def recovery_s(trace, t_event_s, band_pct=RECOVERY_BAND_PCT, hold_s=RECOVERY_HOLD_S):
    """Time from ``t_event_s`` until the nozzle flow is within ``band_pct`` of what the rate
    needs and stays there for ``hold_s`` [s]; NaN if it never does before the end."""
    t, ratio = trace.t_s, trace.ratio
    ok = np.abs(ratio - 1.0) <= band_pct / 100.0
    for i in np.flatnonzero(t >= t_event_s - 1e-9):
        end = t[i] + hold_s
        if end > t[-1] + 1e-9:
            break
        if ok[i] and np.all(ok[(t >= t[i]) & (t <= end + 1e-9)]):
            return float(t[i] - t_event_s)
    return math.nan


def recovery_table(trace, events):
    """One dict per scenario event: t_s, kind, label, recovery_s (see :func:`recovery_s`)."""
    return [{'t_s': round(e.t_s, 2), 'kind': e.kind, 'label': e.label,
             'recovery_s': recovery_s(trace, e.t_s)} for e in events]


def pass_figures(result):
    """The pass's scores: within_5_pct / within_10_pct (percent of the sprayed area),
    dose_cv_pct, volume_error_pct, outside_window_s (spraying with the boom pressure outside
    the nozzles' window), recovery_mean_s / recovery_max_s over the events (NaN counted
    apart as ``not_recovered``), and the alarms."""
    tr, rec, nozzle = result.trace, result.record, result.spec.nozzle
    ts = float(np.median(np.diff(tr.t_s)))
    spraying = tr.open_sections > 0
    outside = spraying & ((tr.pressure_bar < nozzle.p_min_bar) |
                          (tr.pressure_bar > nozzle.p_max_bar))
    rec_s = np.array([r['recovery_s'] for r in result.recovery], dtype=float)
    done = rec_s[np.isfinite(rec_s)]
    figures = {
        'within_5_pct': rec.within_pct(5.0),
        'within_10_pct': rec.within_pct(10.0),
        'dose_cv_pct': rec.dose_cv_pct(),
        'volume_error_pct': rec.volume_error_pct(),
        'dose_error_m2': rec.dose_error_m2(),
        'outside_window_s': float(np.sum(outside) * ts),
        'recovery_mean_s': float(np.mean(done)) if done.size else math.nan,
        'recovery_max_s': float(np.max(done)) if done.size else math.nan,
        'not_recovered': int(np.sum(~np.isfinite(rec_s))),
        'alarms': list(result.alarms),
    }
    figures.update(ideal_figures(result))
    return figures


def ideal_figures(result):
    """The ideal's figures next to a controller's: ``ideal_within_5_pct``,
    ``ideal_within_10_pct``, ``ideal_dose_cv_pct`` (causal) and the same with
    ``ideal_preview_`` (the known future), and ``gap_10_pts``: the ideal with the same
    knowledge (the known future for a controller with preview) minus the controller's
    within_10_pct [points]. Empty when ``result`` carries no ideal."""
    out = {}
    for name, run in result.ideal.items():
        rec = run.record
        out.update({f'{name}_within_5_pct': rec.within_pct(5.0),
                    f'{name}_within_10_pct': rec.within_pct(10.0),
                    f'{name}_dose_cv_pct': rec.dose_cv_pct()})
    peer = 'ideal_preview' if result.controller == 'gpc_preview' else 'ideal'
    if peer in result.ideal:
        out['gap_10_pts'] = (out[f'{peer}_within_10_pct']
                             - result.record.within_pct(10.0))
    return out
