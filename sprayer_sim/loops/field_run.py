"""A whole field without ROS: the vehicle drives the field's plan
(:func:`~sprayer_sim.scenarios.field_plan.plan_field`) with its turns, the section control
core switches the sections, and the rate supervisor drives the physical sprayer's valve, the
timing of :func:`sprayer_sim.loops.rate_loop.drive_pass` (the same booking and scoring).

At each section instant (every :data:`SECTION_PERIOD_S`, the ``section_controller`` node's
default period) the section core
(:class:`~sprayer_control.rate.section_control.SectionControl`) paints the coverage up to the
pose then and decides the states to command, ``automatic`` by its look-ahead or ``manual``
(the operator: every section on along the headland legs and passes, off at the turns and
the detours, each switch issued a valve latency ahead, as an override of the same core;
automatic or not, the master switch is off on the transits across the field); the
plant's valves get each command at its own instant. At each rate instant t (the sprayer's
sample time) the supervisor gets the pose, the speed, each command issued since the last
rate instant stamped when it was issued (as the node receives the section controller's
messages) and,
with ``section_plan``, the commands ahead (``SectionControl.plan``, the
:class:`~sprayer_control.rate.section_control.SwitchPlan` the ``section_controller`` node
publishes: each switch at the time it is commanded, a latency before it takes effect, the
schedule the supervisor's preview reads,
:meth:`~sprayer_control.rate.supervisor.RateSupervisor.needs_ahead`).
"""

import math

import numpy as np

from sprayer_control.common.params import defaults
from sprayer_control.rate.application import flow_lpm

from sprayer_control.rate.coverage import CoverageMap
from sprayer_control.rate.guidance import GuidancePath
from sprayer_control.rate.section_control import SECTION_CONTROL_PARAMS, SectionControl
from sprayer_sim.loops.ideal import horizon_pass, ideal_passes
from sprayer_sim.loops.rate_loop import (control_step, drive_pass, ideal_figures,
                                         make_supervisor, pass_instants, PASS_NOISE_STD_LPM,
                                         PassNeed, sprayer_config, start_plant)
from sprayer_sim.plants.sprayer import load_sprayer, SprayerSpec
from sprayer_sim.scenarios.field_plan import FieldDrive, plan_for
from sprayer_sim.scenarios.schedule import to_ns

#: Section modes of a field run.
SECTION_MODES = ('auto', 'manual')
#: Default cell of the coverage raster of a field run [m].
FIELD_RESOLUTION_M = 0.5
#: The ideal section control's decision step [s] (:func:`ideal_coverage`).
IDEAL_STEP_S = 0.02
_NODE_DEFAULTS = defaults(SECTION_CONTROL_PARAMS)
#: The section control's ``overlap_pct`` in a field run [%]: the ``section_controller``
#: node's default.
FIELD_OVERLAP_PCT = _NODE_DEFAULTS['overlap_pct']
#: The section control's period in a field run [s]: the node's default ``sample_time_s``
#: (the rate loop keeps the sprayer's own).
SECTION_PERIOD_S = _NODE_DEFAULTS['sample_time_s']


class FieldRun:
    """A finished run: ``figures`` (dict), ``result`` (the
    :class:`~sprayer_sim.loops.rate_loop.PassResult`), ``coverage`` (the
    :class:`~sprayer_control.rate.coverage.CoverageMap`), ``drive`` (the
    :class:`~sprayer_sim.scenarios.field_plan.FieldDrive`)."""

    def __init__(self, figures, result, coverage, drive):
        self.figures, self.result, self.coverage, self.drive = figures, result, coverage, drive


def spray_latencies_s(spec, rate_lha, speed_kmh):
    """(open, close) [s]: from a section's command to its nozzles spraying and stopping. A
    section that opens sprays once its valve has opened (its latency) and its line has
    refilled (``refill_l_per_nozzle`` at the flow a nozzle passes at ``rate_lha`` and
    ``speed_kmh``): the look-ahead and the coverage's valve model use these, so the dry strip
    of the refill lies over the covered side of the edge."""
    nozzle_lpm = flow_lpm(rate_lha, speed_kmh, spec.layout.spacing_m)
    refill_s = 60.0 * spec.refill_l_per_nozzle / nozzle_lpm if nozzle_lpm > 0.0 else 0.0
    return spec.section_open_latency_s + refill_s, spec.section_close_latency_s


def master_off(drive, t_s, lookahead_s, is_open, period_s):
    """True where the master switch is off for a section step at ``t_s`` [s] of ``drive``
    (a FieldDrive): off where it is off over all of the step's period ``period_s`` [s] from
    the look-ahead of the switch the valves would make next, ``lookahead_s[not is_open]``
    ({True: opening, False: closing} [s], :func:`spray_latencies_s`; ``is_open``: the valves
    are open, so the next switch closes them). The ROS-free run's rule for each section
    (:func:`set_modes`) and field_drive's master switch for all of them."""
    return drive.master_off_over(t_s + lookahead_s[not is_open], period_s)


def set_modes(core, drive, t_s, sections):
    """The overrides of the step at ``t_s`` [s] on ``core`` (a SectionControl), section by
    section, each looked ahead by the switch its valve would make next (closing if it is
    open, opening if not: a section whose open is pending keeps the opening latency, so a
    switch is not cancelled by the next step looking a shorter latency ahead).
    ``sections`` 'manual': the operator, on where the boom will be over a spraying piece;
    'auto': off where the master switch is off over all of the period that step decides
    (the core's period from the look-ahead), else automatic. Its error is on the sprayed side
    (the sections' own rule is centred on the edge, this is not): the valves close within
    v · period after a master-off piece begins and open within v · period before it ends."""
    for i, actual in enumerate(core.actual):
        if sections == 'manual':
            mode = 'on' if drive.spray_at(t_s + core.lookahead_s[not actual]) else 'off'
        else:
            mode = ('off' if master_off(drive, t_s, core.lookahead_s, actual, core.period_s)
                    else 'auto')
        core.set_override(i, mode)


def section_step(core, drive, t_s, sections, foresight=False):
    """One section instant of ``core`` on ``drive`` at ``t_s`` [s]: the modes
    (:func:`set_modes`) and the step (``foresight``: the strips ahead on the drive's own
    path). Returns the commanded states."""
    x, y, h = drive.pose(t_s)
    set_modes(core, drive, t_s, sections)
    return core.step(t_s, x, y, h, drive.v_m_s,
                     (lambda taus: drive.poses(t_s + taus).T) if foresight else None)


def guide(core, drive, guidance=True):
    """Give ``core`` (a SectionControl) the path ``drive`` follows as its guidance line
    (``guidance``: a machine with autosteer; else none, the arc of the turn rate)."""
    core.guidance = GuidancePath(drive.path_xy) if guidance else None


def section_coverage(boundary, sprayer='seed_rig', sections='auto', speed_kmh=12.0,
                     rate_lha=200.0, resolution_m=FIELD_RESOLUTION_M,
                     overlap_pct=FIELD_OVERLAP_PCT, angle_rad=None, step_s=None,
                     foresight=False, guidance=True, obstacle_m=None):
    """The coverage the sections paint on the field's plan, without the plant: what
    :func:`run_field` paints (the coverage is the section core's valve model, whatever the
    rate loop does), every :data:`SECTION_PERIOD_S` over the run's control instants when
    ``step_s`` is None; or every ``step_s`` [s], with ``foresight`` each section's strip
    ahead read on the drive's own future path (:func:`ideal_coverage`); ``guidance``: the
    drive's path is the section control's guidance line (:func:`guide`); ``obstacle_m``: the
    laps round the obstacles that far off them [m] (None: the layout's
    :func:`~sprayer_sim.scenarios.field_plan.obstacle_offset`). Returns the
    :class:`~sprayer_control.rate.coverage.CoverageMap`."""
    spec = sprayer if isinstance(sprayer, SprayerSpec) else load_sprayer(sprayer)
    layout = spec.layout
    drive = FieldDrive(plan_for(boundary, layout, overlap_pct, angle_rad, obstacle_m),
                       speed_kmh, layout.count)
    coverage = CoverageMap.for_boundary(boundary, resolution_m, layout.width_m)
    period = SECTION_PERIOD_S if step_s is None else float(step_s)
    core = SectionControl(layout, coverage, overlap_pct,
                          *spray_latencies_s(spec, rate_lha, speed_kmh), period)
    guide(core, drive, guidance)
    if step_s is None:
        # The run's section instants: up to its last control instant.
        n = int(pass_instants(spec, drive) * to_ns(spec.sample_time_s) // to_ns(period))
    else:
        n = int(drive.duration_s / period)
    period_ns = to_ns(period)
    for k in range(1, n + 1):
        section_step(core, drive, k * period_ns * 1e-9, sections, foresight)
    return coverage


def ideal_coverage(boundary, sprayer='seed_rig', speed_kmh=12.0, rate_lha=200.0,
                   resolution_m=FIELD_RESOLUTION_M, overlap_pct=FIELD_OVERLAP_PCT,
                   angle_rad=None, step_s=IDEAL_STEP_S):
    """The coverage of the same field, plan and sections with the ideal section control:
    the same rule and latencies, but each section's strip ahead read on the drive's own
    future path (perfect foresight, turns included) and decided every ``step_s`` (a switch
    lands within ``step_s`` / 2 of travel of where the rule puts it): the rule's own overlap
    and skip on this plan. The automatic sections' control period lands each switch within
    half a period's travel of the edge either side, overlap or skip: they can overlap less
    than the ideal where they skip more. Returns the
    :class:`~sprayer_control.rate.coverage.CoverageMap`."""
    return section_coverage(boundary, sprayer, 'auto', speed_kmh, rate_lha, resolution_m,
                            overlap_pct, angle_rad, step_s, foresight=True)


def run_field(boundary, sprayer='seed_rig', sections='auto', speed_kmh=12.0, seed=0,
              prescription=None, rate_lha=200.0, controller='gpc_preview', section_plan=True,
              resolution_m=FIELD_RESOLUTION_M, overlap_pct=FIELD_OVERLAP_PCT,
              noise_std_lpm=PASS_NOISE_STD_LPM, angle_rad=None, ideal=False,
              plan_ideal=False, guidance=True):
    """Spray the field ``boundary`` (a shapely Polygon in the local frame, holes:
    obstacles) [m] with ``sprayer`` (a shipped name, a YAML path or a SprayerSpec) at
    ``speed_kmh`` throughout, ``sections`` 'auto' or 'manual', the ``controller`` (a
    rate-loop controller name) at ``rate_lha`` or the ``prescription`` (a PrescriptionMap
    in the same frame); ``section_plan``: the planned switches in the preview; ``seed``: the
    flowmeter noise's; ``ideal``: also drive the same plant with the dose ideal
    (:func:`~sprayer_sim.loops.ideal.ideal_passes`: the valve limited only by its travel
    rate, causal and with the known future) through the same drive and the same section
    commands, its figures beside the controller's (:func:`~sprayer_sim.loops.rate_loop.
    ideal_figures`); ``plan_ideal``: also the ideal re-planned at every instant over its
    horizon (:func:`~sprayer_sim.loops.ideal.horizon_pass`) with every planned switch known
    ('ideal_plan') and with each switch known from its command only ('ideal_no_plan'): what
    the planned switches can add to the dose at best; ``guidance``: the drive's path is the
    section control's guidance line (:func:`guide`). Returns the :class:`FieldRun`."""
    if sections not in SECTION_MODES:
        raise ValueError(f'sections must be one of {SECTION_MODES}, got {sections!r}')
    spec = sprayer if isinstance(sprayer, SprayerSpec) else load_sprayer(sprayer)
    # The commands of the section instants between two rate instants reach the plant at the
    # later one, up to this much after they were issued: a valve must not have acted by then.
    late_s = spec.sample_time_s - SECTION_PERIOD_S
    if min(spec.section_open_latency_s, spec.section_close_latency_s) < late_s - 1e-9:
        raise ValueError(f'{spec.name}: section valve latencies (open '
                         f'{spec.section_open_latency_s:g} s, close '
                         f'{spec.section_close_latency_s:g} s) below {late_s:g} s, the rate '
                         f'period {spec.sample_time_s:g} s less the section period '
                         f'{SECTION_PERIOD_S:g} s: the field run would switch them late')
    layout = spec.layout
    drive = FieldDrive(plan_for(boundary, layout, overlap_pct, angle_rad), speed_kmh,
                       layout.count, rate_lha=rate_lha)
    need = PassNeed(spec, drive, rate_lha, prescription)
    coverage = CoverageMap.for_boundary(boundary, resolution_m, layout.width_m)
    core = SectionControl(layout, coverage, overlap_pct, spray_latencies_s(spec, rate_lha,
                                                                           speed_kmh)[0],
                          spec.section_close_latency_s, SECTION_PERIOD_S)
    guide(core, drive, guidance)
    config = sprayer_config(spec, rate_lha)
    sup = make_supervisor(config, controller, prescription=prescription)
    plant = start_plant(spec, drive, rate_lha, speed_kmh, noise_std_lpm, seed)
    lat = core.lookahead_s
    # Far enough for the GPC's horizon after the valves' latency.
    horizon_s = (config['n2'] + 1) * spec.sample_time_s + max(lat.values())
    v = drive.v_m_s
    commands = []
    period_ns = to_ns(SECTION_PERIOD_S)
    stepped = [0]

    def decide(t):
        # The section instants up to this rate instant, each command at its own time (the
        # valves' latencies are at least the rate loop's period: each takes effect after t).
        issued, t_ns = [], to_ns(t)
        while (stepped[0] + 1) * period_ns <= t_ns:
            stepped[0] += 1
            t_k = stepped[0] * period_ns * 1e-9
            issued.append((t_k, section_step(core, drive, t_k, sections)))
        if not issued:
            issued.append((t, core.commanded))
        if section_plan:
            x, y, h = drive.pose(issued[-1][0])
            sup.plan = core.plan(issued[-1][0], x, y, h, v, horizon_s)
        commands.append(issued)
        return issued

    def control(t_ns, states, sample):
        step = control_step(sup, t_ns, states, v, drive.pose(t_ns * 1e-9), sample,
                            issued=commands[-1])
        return step.duty_pct, step.target.flow_lpm

    n = pass_instants(spec, drive)
    result = drive_pass(spec, drive, plant, need, control, n, controller, sections=decide)
    if ideal:
        ts_ns = to_ns(spec.sample_time_s)
        # The commands replayed at the instants they were issued at (the k-th at k Ts).
        replay = lambda t: commands[int(round(to_ns(t) / ts_ns)) - 1]  # noqa: E731
        result.ideal = ideal_passes(spec, drive, need, n, rate_lha, speed_kmh, replay)
        if plan_ideal:
            # A command reaches the valves a latency later: known that many instants ahead.
            known = int(math.floor(min(spec.section_open_latency_s,
                                       spec.section_close_latency_s)
                                   / spec.sample_time_s + 1e-9))
            for name, ahead in (('ideal_plan', None), ('ideal_no_plan', known)):
                result.ideal[name] = horizon_pass(spec, drive, need, n, rate_lha, speed_kmh,
                                                  replay, result.section_states, ahead,
                                                  name=name)
    summary = coverage.summary()
    rec = result.record
    figures = {
        'sprayer': spec.name, 'sections': sections, 'speed_kmh': float(speed_kmh),
        'section_plan': bool(section_plan), 'guidance': bool(guidance),
        'controller': controller,
        'area_ha': summary['field_m2'] / 1e4,
        'overlap_pct': summary['overlap_pct'], 'skip_pct': summary['skip_pct'],
        'outside_pct': summary['outside_pct'],
        'volume_l': float(result.plant_volumes_l['nozzles']),
        'within_10_pct': rec.within_pct(10.0), 'dose_cv_pct': rec.dose_cv_pct(),
        'duration_s': float(drive.duration_s), 'path_m': drive.length_m,
        'section_switches': int(np.sum(np.any(np.diff(result.section_states, axis=0),
                                              axis=1))),
    }
    figures.update(ideal_figures(result))
    return FieldRun(figures, result, coverage, drive)
