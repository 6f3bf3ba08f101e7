"""The valve feedforward: the circuit's static map, the move centred on a planned change,
and the dose with and without the valve's position sensor and with the map 15 % wrong."""

import dataclasses

import numpy as np
import pytest

from sprayer_control.rate.application import flow_lpm
from sprayer_control.rate.circuit import flow_split, operating_position
from sprayer_control.rate.feedforward import (FeedforwardFlowController, ValveFeedforward,
                                              ValveMap, valve_map_of)
from sprayer_control.rate.section_control import SwitchPlan
from sprayer_sim.loops.rate_loop import make_supervisor, run_field_pass, sprayer_config
from sprayer_sim.plants.sprayer import load_sprayer
from sprayer_sim.scenarios.field_pass import FieldPass


@pytest.mark.parametrize('sprayer', ['seed_rig', 'field_24m'])
def test_the_map_is_the_circuits_operating_position(sprayer):
    # Second method: the circuit's own root finding on its flow split.
    spec = load_sprayer(sprayer)
    vmap = valve_map_of(spec)
    layout = spec.layout
    for count in (layout.count, 1):
        states = tuple(i < count for i in range(layout.count))
        n = layout.open_nozzles(states)
        for p_bar in (1.0, 3.0, 5.0):
            q = n * spec.nozzle.flow_lpm(p_bar)
            x = operating_position(spec, q, states)
            assert vmap.position_for(q, n) == pytest.approx(x, abs=2e-3)
            assert vmap.flow(x, n) == pytest.approx(
                flow_split(spec, x, states).meter_true_lpm, rel=2e-3)
    assert vmap.flow(0.5, 0) == 0.0
    params = vmap.params()
    again = ValveMap(params['valve_map_position'], params['valve_map_open_nozzles'],
                     params['valve_map_flow_lpm'])
    assert again.position_for(20.0, layout.nozzles) == vmap.position_for(20.0, layout.nozzles)


def test_a_map_that_is_not_a_map_is_refused():
    with pytest.raises(ValueError, match='non-decreasing'):
        ValveMap((0.0, 0.5, 1.0), (4,), (0.0, 10.0, 5.0))
    with pytest.raises(ValueError, match='one flow per pair'):
        ValveMap((0.0, 1.0), (4, 8), (0.0, 10.0))


def test_a_planned_step_is_met_by_a_move_centred_on_it():
    # A linear map: position = flow / 100. A valve of 10 s full travel at Ts 0.5 s moves
    # 0.05 per sample; a step of the need from 30 to 60 l/min (0.3 of travel, 6 samples)
    # s samples ahead starts 3 samples before it: the target leaves 0.3 only when
    # 0.6 - 2 R s > 0.3 (hand computation of the backward limit at twice the rate).
    vmap = ValveMap((0.0, 1.0), (10,), (0.0, 100.0))
    ff = ValveFeedforward(vmap, 0.5, 10.0)
    for s in range(1, 8):
        needs = np.where(np.arange(12) >= s, 60.0, 30.0)
        expected = max(0.3, 0.6 - 2 * 0.05 * s)
        assert ff.target(needs, np.full(12, 10)) == pytest.approx(expected)
    # An instant with every section closed keeps the nearest open one's position.
    assert ff.target(np.full(4, 30.0), [10, 0, 0, 0]) == pytest.approx(0.3)
    assert ff.target(np.full(4, 30.0), [0, 0, 0, 0]) is None
    # The duty reaches the target in one sample within its bounds, and drives into a stop.
    assert ff.duty(0.32, 0.3) == pytest.approx(40.0)
    assert ff.duty(0.9, 0.3) == 100.0 and ff.duty(1.0, 0.99) == 100.0


def test_the_rate_loop_runs_the_feedforward_core_object():
    spec = load_sprayer('seed_rig')
    sup = make_supervisor(sprayer_config(spec), 'gpc_preview')
    assert isinstance(sup.controller, FeedforwardFlowController)
    assert sup.schedule is None
    off = make_supervisor(sprayer_config(spec, feedforward=False), 'gpc_preview')
    assert not isinstance(off.controller, FeedforwardFlowController)


@pytest.fixture(scope='module')
def feedback_only():
    return run_field_pass('seed_rig', 'gpc_preview', changes={'feedforward': False}).figures


@pytest.mark.parametrize('sprayer, position, map_error, within_10', [
    ('seed_rig', 'sensor', 0.0, 96.0),
    ('seed_rig', 'estimate', 0.0, 96.0),
    ('seed_rig', 'sensor', 0.15, 95.0),
    ('seed_rig', 'estimate', -0.15, 93.5),
    ('field_24m', 'sensor', 0.0, 90.5),
    ('field_24m', 'estimate', 0.15, 89.0),
])
def test_the_dose_with_and_without_the_sensor_and_with_a_wrong_map(
        sprayer, position, map_error, within_10, feedback_only):
    # The standard pass (noise seed 0); field_24m has no sensor: one is fitted here. Its
    # ideal (the valve limited only by its travel, with the known future) lands 92 %
    # within 10 % (the return leg's zone edge under one valve's boom).
    spec = load_sprayer(sprayer)
    if position == 'sensor':
        spec = dataclasses.replace(spec, valve_position_sensor=True)
    f = run_field_pass(spec, 'gpc_preview', map_error=map_error,
                       changes={'valve_position_source': position}).figures
    assert f['within_10_pct'] >= within_10, f
    assert abs(f['volume_error_pct']) <= 1.0, f
    if sprayer == 'seed_rig':
        assert f['within_10_pct'] >= feedback_only['within_10_pct'] + 10.0


def test_regulation_resumes_from_what_the_meter_shows():
    # While it does not regulate (no setpoint) the feedforward takes the meter at rest at
    # its reading: a meter still showing 2 l/min with every section closed (settling after
    # they closed) is no error of the map when regulation starts at that reading, so the
    # first regulated step adds no correction (the map's target alone moves the valve).
    spec = load_sprayer('seed_rig')
    ctrl = make_supervisor(sprayer_config(spec), 'gpc_preview').controller
    n = spec.layout.nozzles
    for _ in range(10):
        ctrl.set_context(np.zeros(12), np.zeros(12), 0.67)
        ctrl.step(None, 2.0)
    ctrl.set_context(np.full(12, 18.67), np.full(12, n), 0.67)
    ctrl.step(18.67, 2.0)
    assert ctrl.correction_lpm == pytest.approx(0.0, abs=1e-9)
    assert ctrl.target == pytest.approx(ctrl.feedforward.target(np.full(12, 18.67),
                                                                np.full(12, n)))


def test_without_a_sensor_the_valve_is_taken_to_be_set_for_the_planned_work():
    # field_24m has no position sensor. At the first regulated instant of a start the
    # needs ahead ramp from 44.8 l/min (5.6 km/h) to 64 l/min (8 km/h at 200 l/ha over
    # 24 m): the first estimate is where the map puts the last of them, the working point
    # the valve was left set for (where the pass's valve starts), not the first one.
    spec = load_sprayer('field_24m')
    ctrl = make_supervisor(sprayer_config(spec), 'gpc_preview').controller
    assert ctrl.position is None
    needs = np.concatenate([np.linspace(44.8, 64.0, 5), np.full(15, 64.0)])
    ctrl.set_context(needs, np.full(20, 48), None, 48)
    step = ctrl.step(44.8, 0.0)
    start = ctrl.position - step.duty_pct / 100.0 * ctrl.feedforward.full_rate
    assert start == pytest.approx(operating_position(spec, 64.0, (True,) * 6), abs=2e-3)


def test_the_expected_reading_steps_with_a_section_switch():
    # The valve stands at x (its sensor says so) where the seed rig's 14 nozzles pass F;
    # every section opens at instant k0, so the nozzles' flow steps from 0 to F there. The
    # meter (lag tau, the reading D samples late) shows F (1 - exp(-(k - D - k0) Ts / tau))
    # at instant k (hand computation). Handed exactly that, the feedforward finds no error
    # of the map: its correction stays 0 (a step taken for a ramp between the instants,
    # or the switch one sample late, reads as an error of a few l/min).
    spec = load_sprayer('seed_rig')
    ctrl = make_supervisor(sprayer_config(spec), 'gpc_preview').controller
    n, x, k0 = spec.layout.nozzles, 0.6723, 10
    f = ctrl.feedforward.map.flow(x, n)
    ts, tau, d = spec.sample_time_s, spec.meter_lag_s, ctrl.delay
    for k in range(40):
        reading = f * (1.0 - np.exp(-(k - d - k0) * ts / tau)) if k - d >= k0 else 0.0
        ctrl.set_context(np.full(12, f), np.full(12, n if k + 1 >= k0 else 0), x,
                         n if k >= k0 else 0)
        ctrl.step(f, reading)
        assert ctrl.correction_lpm == pytest.approx(0.0, abs=1e-9), k


def test_the_sections_are_known_from_when_they_were_commanded():
    # A command stamped at t1 reaches the loop at its next instant t2 (inputs stamped
    # before the instant); the valves switch a latency after t1, so the states in force
    # are those commanded at t1, not at t2.
    spec = load_sprayer('seed_rig')
    sup = make_supervisor(sprayer_config(spec), 'gpc_preview')
    ts = int(spec.sample_time_s * 1e9)
    off, on = (False,) * 4, (True,) * 4
    for k, states in enumerate((off, off, on, on), start=1):
        sup.on_sections(k * ts, k * ts, states)
        sup.on_speed(k * ts, k * ts, 8.0 / 3.6)
        sup.control(k * ts)
    assert sup.commanded_at(2 * ts) == off
    assert sup.commanded_at(3 * ts) == on


@pytest.mark.parametrize('sprayer, off_s, use_plan', [
    ('seed_rig', 1.2, True), ('seed_rig', 2.0, True), ('field_24m', 2.0, True),
    ('field_24m', 2.0, False)])
def test_a_boom_reopened_before_the_meter_settles_is_no_error_of_the_map(
        sprayer, off_s, use_plan):
    # The whole boom off for 1.2 s or 2 s (a headland turn) at 12 km/h: the meter (1 s lag)
    # still shows the flow decaying when the sections reopen. The flow is known all along
    # (none while closed, the valve held while the valves close: field_24m's take 0.6 s,
    # two samples, after the loop has stopped regulating), so the feedforward finds no
    # error of the map: the dose after the reopening is on target as the ideal's (the
    # valve limited only by its travel) is. Had the meter been taken at rest at its
    # reading, the GPC would correct the rest of its decay as an error and lay up to 20 %
    # short for seconds (85 % and 93 % within ±10 % on the seed rig, 90 % on field_24m,
    # with the schedule known ahead or, closing, only from the commands issued).
    spec = load_sprayer(sprayer)
    on, off = (True,) * spec.layout.count, (False,) * spec.layout.count
    fp = FieldPass(((0.0, 12.0), (30.0, 12.0)), ((12.0, off), (12.0 + off_s, on)), on)
    f = run_field_pass(spec, 'gpc_preview', scenario=fp, initial_speed_kmh=12.0,
                       ideal=True, use_plan=use_plan).figures
    assert f['ideal_within_10_pct'] >= 99.0
    assert f['within_10_pct'] >= 99.5


def test_with_every_section_closed_the_valve_is_set_for_the_planned_opening():
    # One section of four sprays from 8 s (the valve moves to its position), every section
    # closes at 12 s and all four open at 14 s, the schedule known ahead (the plan). While
    # closed nothing flows, so the valve can move freely: at the opening it stands where
    # the whole boom passes 200 l/ha at 12 km/h (the circuit's own operating position,
    # second method), and the dose lands as the ideal with the known future's does. A valve
    # held where the one section left it travels for a second after the opening (94 %).
    spec = load_sprayer('seed_rig')
    on, off, one = (True,) * 4, (False,) * 4, (True, False, False, False)
    fp = FieldPass(((0.0, 12.0), (30.0, 12.0)), ((8.0, one), (12.0, off), (14.0, on)), on)
    r = run_field_pass(spec, 'gpc_preview', scenario=fp, initial_speed_kmh=12.0, ideal=True)
    x_on = operating_position(spec, flow_lpm(200.0, 12.0, spec.layout.width_m), on)
    # The valves open a latency and the line's refill ahead of the schedule (13.5 s).
    opened = int(np.flatnonzero((r.trace.t_s > 12.0) & (r.trace.open_sections == 4))[0])
    assert 13.0 < r.trace.t_s[opened] < 14.0
    assert r.trace.valve_position[opened] == pytest.approx(x_on, abs=0.02)
    f = r.figures
    assert f['within_10_pct'] >= 98.0
    assert f['within_10_pct'] >= f['ideal_preview_within_10_pct'] - 0.5


ON, THREE = (True,) * 4, (True, True, True, False)


def _seed_rig_after_three_instants():
    """The seed rig's preview supervisor after three instants with every section on at
    8 km/h: (its spec, the supervisor, its sample time [ns])."""
    spec = load_sprayer('seed_rig')
    sup = make_supervisor(sprayer_config(spec), 'gpc_preview')
    ts = int(round(spec.sample_time_s * 1e9))
    for k in (1, 2, 3):
        sup.on_sections(k * ts, k * ts, ON)
        sup.on_speed(k * ts, k * ts, 8.0 / 3.6)
        sup.control(k * ts)
    return spec, sup, ts


class _SwitchingPlan:
    """A plan of the section states ``before`` until ``switch_s`` [s], ``after`` from then,
    and no speeds."""

    def __init__(self, switch_s, before, after):
        self.switch_s, self.before, self.after = switch_s, before, after

    def speeds_kmh(self, times_s):
        return None

    def sections(self, times_s):
        return [self.before if t < self.switch_s - 1e-6 else self.after for t in times_s]


def test_a_command_issued_at_this_instant_is_the_plans_to_tell():
    # A section command reaches the loop at its next instant (inputs stamped before the
    # instant); the planned switches, handed over now, hold the command issued at this
    # one. The seed rig's valves switch one sample (0.3 s) after their command, so the
    # flow needed at the next instant is for the sections commanded now: the plan's,
    # not those the loop was last told.
    spec = load_sprayer('seed_rig')
    sup = make_supervisor(sprayer_config(spec), 'gpc_preview')
    ts_s = spec.sample_time_s
    ts = int(round(ts_s * 1e9))
    on, three = (True,) * 4, (True, True, True, False)

    sup.plan = _SwitchingPlan(3 * ts_s, on, three)    # every section until 3 Ts
    for k in (1, 2, 3):
        sup.on_sections(k * ts, k * ts, on if k < 3 else three)
        sup.on_speed(k * ts, k * ts, 8.0 / 3.6)
        sup.control(k * ts)
    assert sup.commanded_at(3 * ts) == on          # what the loop has been told
    flows, states = sup.needs_ahead(3 * ts, 8.0, 200.0, 4, spec.section_open_latency_s)
    assert list(states) == [three] * 4
    # 200 l/ha at 8 km/h over the three sections' 5 m (10 of 14 nozzles at 0.5 m).
    assert flows == pytest.approx(np.full(4, flow_lpm(200.0, 8.0, 10 * 0.5)))


def test_the_expected_reading_steps_with_a_switch_between_the_instants():
    # As above, but the sections open Ts/3 after instant k0 (a section control stepping
    # every Ts/3): the meter shows F (1 - exp(-((k - D - k0) Ts - Ts/3) / tau)) from k0 + D
    # + 1. Told the nozzles over that interval piece by piece, the feedforward finds no
    # error of the map; the switch taken at k0 or at k0 + 1 reads as one.
    spec = load_sprayer('seed_rig')
    n, x, k0 = spec.layout.nozzles, 0.6723, 10
    ts, tau = spec.sample_time_s, spec.meter_lag_s

    def correction(at_k0):
        ctrl = make_supervisor(sprayer_config(spec), 'gpc_preview').controller
        f, d = ctrl.feedforward.map.flow(x, n), ctrl.delay
        most = 0.0
        for k in range(40):
            t = (k - d - k0) * ts - ts / 3.0
            reading = f * (1.0 - np.exp(-t / tau)) if t > 0.0 else 0.0
            ctrl.set_context(np.full(12, f), np.full(12, n if k >= k0 else 0), x,
                             at_k0 if k == k0 else (n if k > k0 else 0))
            ctrl.step(f, reading)
            most = max(most, abs(ctrl.correction_lpm))
        return most

    assert correction([(0.0, 0), (1.0 / 3.0, n)]) == pytest.approx(0.0, abs=1e-9)
    assert correction(n) > 0.1
    assert correction(0) > 0.1


def test_each_command_of_a_faster_section_control_is_known_from_its_own_stamp():
    # The section control steps every Ts/3 (the node's 0.1 s against the rate loop's
    # 0.3 s): the loop receives three commands between two instants, the switch in the
    # first of them. The valves switch a latency after that one, not after the last
    # received (which holds the same states two periods later).
    spec = load_sprayer('seed_rig')
    sup = make_supervisor(sprayer_config(spec), 'gpc_preview')
    ts = int(round(spec.sample_time_s * 1e9))
    on, three = (True,) * 4, (True, True, True, False)
    sub = ts // 3
    for k in (1, 2, 3):
        for j in (-2, -1, 0):
            stamp = k * ts + j * sub
            sup.on_sections(k * ts, stamp, three if stamp >= ts + sub else on)
        sup.on_speed(k * ts, k * ts, 8.0 / 3.6)
        sup.control(k * ts)
    assert sup.commanded_at(ts) == on
    assert sup.commanded_at(ts + sub) == three      # the switch's own stamp
    assert sup.commanded_at(2 * ts) == three


def test_a_planned_switch_between_the_loops_instants_is_taken_when_it_is_commanded():
    # The plan (the section control's, every Ts/3) commands the switch Ts/3 after this
    # instant (at 1.0 s); valves of 0.4 s follow at 1.4 s: open at the next instant
    # (1.2 s), closed from the one after (1.5 s). Rounded down to this loop's instants (the
    # command taken at 0.9 s, not 1.0 s) the valves would be open at 1.5 s too.
    spec = load_sprayer('field_24m')
    sup = make_supervisor(sprayer_config(spec), 'gpc_preview')
    ts_s = spec.sample_time_s
    ts = int(round(ts_s * 1e9))
    count = spec.layout.count
    on, five = (True,) * count, (True,) * (count - 1) + (False,)
    for k in (1, 2, 3):
        sup.on_sections(k * ts, k * ts, on)
        sup.on_speed(k * ts, k * ts, 12.0 / 3.6)
        sup.control(k * ts)
    sup.plan = SwitchPlan(3 * ts_s, on, [(3 * ts_s + ts_s / 3, five)])
    _, states = sup.needs_ahead(3 * ts, 12.0, 200.0, 4, 0.4)
    assert list(states) == [on, five, five, five]


@pytest.mark.parametrize('after_s, first', [(0.1, 'three'), (0.2, 'on')])
def test_a_switch_between_the_instants_counts_at_the_nearer_one(after_s, first):
    # The plan commands the switch 0.1 s (0.2 s) after this instant (0.9 s); the seed
    # rig's valves follow 0.3 s later, at 1.3 s (1.4 s), between the next two instants
    # (1.2 s, 1.5 s): the flow the valve is set for changes at the nearer one, 1.2 s
    # (1.5 s), not always at the later one.
    spec, sup, ts = _seed_rig_after_three_instants()
    ts_s, on, three = spec.sample_time_s, ON, THREE
    sup.plan = SwitchPlan(3 * ts_s, on, [(3 * ts_s + after_s, three)])
    _, states = sup.needs_ahead(3 * ts, 8.0, 200.0, 3, spec.section_open_latency_s)
    assert list(states) == [on if first == 'on' else three, three, three]


@pytest.mark.parametrize('latency_s, first_three', [(0.4, 1), (0.5, 2), (0.3, 1), (0.6, 2)])
def test_a_switch_this_loop_commands_counts_at_the_instant_nearer_its_valves(
        latency_s, first_three):
    # A plan in time (not the section control's instants): the switch planned at 1.0 s
    # goes out with this loop's next instant, 1.2 s, and the valves follow a latency later:
    # at 1.6 s (0.4 s) the nearer instant ahead of this one (0.9 s) is 1.5 s, at 1.7 s
    # (0.5 s) 1.8 s; valves of a whole number of periods switch on an instant, 1.5 s
    # (0.3 s) and 1.8 s (0.6 s). Rounded down to the grid before the latency, 0.4 s
    # valves would count at 1.8 s.
    _, sup, ts = _seed_rig_after_three_instants()
    sup.plan = _SwitchingPlan(1.0, ON, THREE)          # every section until 1.0 s
    _, states = sup.needs_ahead(3 * ts, 8.0, 200.0, 4, latency_s)
    assert list(states) == [ON] * first_three + [THREE] * (4 - first_three)


@pytest.mark.parametrize('stamp_s, after, nozzles', [
    (1.1, 'off', [0, 0, 0, 0]), (1.0, 'off', [0, 0, 0, 0]), (0.85, 'on', [14] * 4)])
def test_without_anything_ahead_a_switch_counts_at_the_instant_nearer_its_valves(
        stamp_s, after, nozzles):
    # Valves of 0.45 s (not a whole number of the 0.3 s period), nothing known ahead (no
    # plan, no map): the feedforward's fallback. The first section (4 nozzles) sprays;
    # closing everything at 1.1 s (1.0 s) the valves close at 1.55 s (1.45 s), nearer the
    # instant 1.5 s than 1.8 s: from this instant (1.2 s) on, none open at 1.5, 1.8, 2.1,
    # 2.4 s, as the needs ahead count it with the same command planned. Opening the whole
    # boom (14 nozzles) at 0.85 s the valves open at 1.3 s, nearer 1.2 s than 1.5 s: all
    # 14 count from this instant. Counted at the instant after the switch, the closing
    # would keep 4 open at 1.5 s and the opening 4 for this instant and every one ahead.
    spec = load_sprayer('seed_rig')
    sup = make_supervisor(sprayer_config(spec, section_latency_s=0.45), 'gpc_preview')
    ts_s = spec.sample_time_s
    ts = int(round(ts_s * 1e9))
    one = (True, False, False, False)
    states = (False,) * 4 if after == 'off' else (True,) * 4
    told = []
    set_context = sup.flow.controller.set_context

    def spy(needs, nozzles, *args):
        told.append(list(nozzles))
        set_context(needs, nozzles, *args)

    sup.flow.controller.set_context = spy
    stamp = int(round(stamp_s * 1e9))
    for k in (1, 2, 3, 4):
        if (k - 1) * ts < stamp <= k * ts:
            sup.on_sections(k * ts, stamp, states)
        sup.on_sections(k * ts, k * ts, one if k * ts < stamp else states)
        sup.on_speed(k * ts, k * ts, 8.0 / 3.6)
        sup.control(k * ts)
    assert told[-1][:4] == nozzles

    # The section control's plan from this instant (the command already received), the
    # whole boom reopened at 2.9 s (valves at 3.35 s, counted at 3.3 s) so that something
    # sprays ahead.
    sup.plan = SwitchPlan(4 * ts_s, states, [(2.9, (True,) * 4)])
    _, ahead = sup.needs_ahead(4 * ts, 8.0, 200.0, 8, 0.45, lead=True)
    assert [spec.layout.open_nozzles(s) for s in ahead] == nozzles + [nozzles[-1]] * 2 + [14] * 2
