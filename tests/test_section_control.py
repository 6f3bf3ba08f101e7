"""Automatic section control: switches a latency ahead, overlap over sprayed strips, the
coverage saved and restored, the operator's override, the plan ahead, and the node."""

import json
import math

import numpy as np
import pytest
from rclpy.node import Node
from shapely.geometry import Polygon

import msg_defs
from sprayer_control.nodes.rate_controller import RateControllerNode
from sprayer_control.nodes.section_controller import SectionControllerNode
from sprayer_control.rate.coverage import boundary_from_geojson, CoverageMap
from sprayer_control.rate.section_control import (pose_at, SectionControl, SectionSupervisor,
                                                  SwitchPlan)
from sprayer_control.rate.sections import BoomLayout
from sprayer_control.rate.supervisor import RateSupervisor
from sprayer_sim.demos.section_field import cover_field, TRAPEZOID
from sprayer_sim.harness.graph import SimGraph

LAYOUT = BoomLayout((4, 3, 3, 4), 0.5)           # 2, 1.5, 1.5, 2 m: 7 m
FIELD = Polygon([(0.0, -20.0), (50.0, -20.0), (50.0, 20.0), (0.0, 20.0)])
V = 12.0 / 3.6                                    # 12 km/h [m/s]
T = 0.1                                           # control period [s]
RES = 0.25


def _core(overlap_pct=50.0, open_s=0.3, close_s=0.3, field=FIELD):
    coverage = CoverageMap.for_boundary(field, RES, LAYOUT.width_m)
    return SectionControl(LAYOUT, coverage, overlap_pct, open_s, close_s, T)


def _drive(core, x0, x1, y=0.0, heading=0.0, t0=0.0):
    """Drive straight from x0 to x1 (along the heading, 0 or pi); return [(t, x, commanded,
    actual)] at each control instant and the time after."""
    out, t, s = [], t0, 0.0
    length = abs(x1 - x0)
    sign = 1.0 if heading == 0.0 else -1.0
    while s <= length:
        x = x0 + sign * s
        core.step(t, x, y, heading, V)
        out.append((t, x, core.commanded, core.actual))
        t += T
        s += V * T
    return out, t


def _painted_extent(coverage, y):
    """(first, last) x of the painted cells' centres on the row at y [m]."""
    row = coverage.grid.cells(np.array([0.0]), np.array([y]))[0][0]
    cols = np.flatnonzero(coverage.counts[row] > 0)
    x = coverage.grid.x0_m + (cols + 0.5) * RES
    return x.min(), x.max()


@pytest.mark.parametrize('open_s, close_s', [(0.3, 0.3), (0.6, 0.3), (0.3, 0.9)])
def test_switches_land_within_half_a_period_of_travel_of_the_boundary(open_s, close_s):
    """Straight across a field at 12 km/h: each switch is issued its latency ahead (the
    command flips v * latency before the edge, give or take half a control period's travel
    v * T / 2), and the spray starts and stops within v * T / 2 of the west and the east
    edge."""
    core = _core(open_s=open_s, close_s=close_s)
    log, _ = _drive(core, -10.0, 60.0)
    on = next(x for _, x, c, _ in log if all(c))
    off = next(x for _, x, c, _ in log if x > 0 and not any(c))
    assert 0.0 - V * open_s - V * T / 2 <= on <= 0.0 - V * open_s + V * T / 2
    assert 50.0 - V * close_s - V * T / 2 - RES <= off <= 50.0 - V * close_s + V * T / 2 + RES
    first, last = _painted_extent(core.coverage, 0.1)
    assert 0.0 - V * T / 2 - RES <= first <= 0.0 + V * T / 2 + RES
    assert 50.0 - V * T / 2 - RES <= last <= 50.0 + V * T / 2 + RES
    # Without the look-ahead (the valves' latencies not known to the control) the spray
    # lands a latency's travel late: 1 m at 0.3 s, 3 m at 0.9 s.
    late = _core(open_s=0.0, close_s=0.0)
    late.valves.latency = {True: open_s, False: close_s}
    _drive(late, -10.0, 60.0)
    first, last = _painted_extent(late.coverage, 0.1)
    assert last >= 50.0 + V * close_s - RES
    assert first >= V * open_s - V * T - RES


def test_the_switches_are_centred_on_the_edge_over_the_control_periods_phase():
    """A decision every T reaches an edge up to a period after the boom does: from ten
    starts spread evenly over one period's travel (each in the middle of its tenth, so that
    the errors' mean is that of the uniform phase, 0, and not the grid's bias), each
    switch (where the boom is when the valve has made it: its position at the command plus
    v times the latency) lands within
    v * T / 2 of the edge either side, on average on it (the phase is uniform: the mean of
    U[-v T / 2, v T / 2) is 0; a rule that looks the latency ahead, not half a period
    further, lands a close v * T / 2 late and an open v * T / 2 early on average)."""
    open_s, close_s = 0.6, 0.3
    errors = {True: [], False: []}
    for k in range(10):
        core = _core(open_s=open_s, close_s=close_s)
        log, _ = _drive(core, -10.0 + (k + 0.5) * V * T / 10.0, 60.0)
        for (_, _, before, _), (_, x, after, _) in zip(log, log[1:]):
            if after[0] != before[0]:
                edge, lat = (0.0, open_s) if after[0] else (50.0, close_s)
                errors[after[0]].append(x + V * lat - edge)
    for target in (True, False):
        e = np.array(errors[target])
        assert e.size == 10
        assert np.all(np.abs(e) <= V * T / 2 + 1e-9)
        assert abs(e.mean()) <= V * T / 20


def test_a_point_row_edge_closes_each_section_where_its_strip_leaves_the_field():
    """A slanted east edge (x = 40 + y): each section closes on its own, near where the
    edge crosses its centre line (the 50 % rule), within half a period's travel before it
    and a period's travel and half the section's width after it (the section's far side
    reaches the edge later), give or take a cell."""
    field = Polygon([(0.0, -20.0), (20.0, -20.0), (60.0, 20.0), (0.0, 20.0)])
    core = _core(field=field)
    _drive(core, -10.0, 70.0)
    for offset, width in zip(LAYOUT.section_offsets_m(), (2.0, 1.5, 1.5, 2.0)):
        edge = 40.0 + offset
        last = _painted_extent(core.coverage, offset + 0.1)[1]
        assert edge - V * T / 2 - RES <= last <= edge + V * T + width / 2 + RES


def test_an_obstacle_in_the_boundary_closes_the_sections_over_it():
    """A hole in the boundary (a pond from x = 20 to 30 m across the whole boom): the spray
    stops at its near edge and restarts at its far edge, each within a period's travel on
    either side within half a period's travel."""
    pond = [(20.0, -10.0), (30.0, -10.0), (30.0, 10.0), (20.0, 10.0)]
    core = _core(field=Polygon(FIELD.exterior.coords, [pond]))
    _drive(core, -10.0, 60.0)
    row = core.coverage.grid.cells(np.array([0.0]), np.array([0.1]))[0][0]
    x = core.coverage.grid.x0_m + (np.flatnonzero(core.coverage.counts[row] > 0) + 0.5) * RES
    assert x.min() < 20.0 and x.max() > 30.0
    over = x[(x > 15.0) & (x < 35.0)]
    stop, start = over[over < 25.0], over[over > 25.0]
    assert stop.size and 20.0 - V * T / 2 - RES <= stop.max() <= 20.0 + V * T / 2 + RES
    assert start.size and 30.0 - V * T / 2 - RES <= start.min() <= 30.0 + V * T / 2 + RES
    assert np.all(np.diff(x[(x > 0) & (x < 20.0)]) == RES)      # no gap before the pond


@pytest.mark.parametrize('overlap_pct, closed', [(40.0, True), (60.0, False)])
def test_a_second_pass_closes_the_sections_over_the_sprayed_strip(overlap_pct, closed):
    """Pass 1 at y = 0 sprays [-3.5, 3.5); pass 2 at y = 6 spans [2.5, 9.5), so its right
    section ([2.5, 4.5), 2 m) is half over pass 1: it closes with overlap_pct 40 and stays
    open with 60; the other sections stay open. A pass back over pass 1 closes them all."""
    core = _core(overlap_pct=overlap_pct)
    _, t = _drive(core, -10.0, 60.0)
    core.break_track()
    log, t = _drive(core, -10.0, 60.0, y=6.0, t0=t + 2.0)
    inside = [c for _, x, c, _ in log if 5.0 < x < 45.0]
    assert all(c[:3] == (True,) * 3 for c in inside)
    assert all(c[3] is (not closed) for c in inside)
    summary = core.coverage.summary()
    overlap_m2 = summary['overlap_pct'] / 100 * summary['field_m2']
    # Sprayed twice: none (closed), or the 1 m band over 50 m (open); give or take the
    # strips at the field's ends.
    assert overlap_m2 == pytest.approx(0.0 if closed else 50.0, abs=2.0)
    core.break_track()
    log, _ = _drive(core, 60.0, -10.0, heading=math.pi, t0=t + 2.0)
    assert all(not any(c) for _, x, c, _ in log if 5.0 < x < 45.0)


def test_the_coverage_is_saved_and_restored_and_another_grid_refused(tmp_path):
    """A map saved mid-field is restored equal (the counts and the grid), and the restored
    coverage closes the sections over what was sprayed before the restart; a map of another
    resolution or another field is refused, naming the grids."""
    boundary = tmp_path / 'field.geojson'
    boundary.write_text(json.dumps({'type': 'Feature', 'properties': {},
                                    'geometry': FIELD.__geo_interface__}))
    config = {'boundary_file': str(boundary), 'coverage_file': str(tmp_path / 'cov.npz'),
              'sample_time_s': T}
    first = SectionSupervisor(config)
    assert not first.restored
    _drive(first.controller, -10.0, 60.0)
    first.release()
    again = SectionSupervisor(config)
    assert again.restored
    assert np.array_equal(again.controller.coverage.counts, first.controller.coverage.counts)
    assert again.controller.coverage.grid == first.controller.coverage.grid
    log, _ = _drive(again.controller, -10.0, 60.0)
    assert not any(any(c) for _, _, c, _ in log)
    with pytest.raises(ValueError, match='another grid.*0.25 m cells.*not this field.*0.5 m'):
        SectionSupervisor(dict(config, coverage_resolution_m=0.5))
    other = tmp_path / 'other.geojson'
    other.write_text(json.dumps(Polygon([(0, 0), (80, 0), (80, 30)]).__geo_interface__))
    with pytest.raises(ValueError, match='another grid'):
        SectionSupervisor(dict(config, boundary_file=str(other)))


def test_what_the_rule_counts_bad_is_sprayed_or_outside_the_field():
    """The rule's one lookup (sprayed_or_outside) against the map's two (covered, and not
    in_boundary), on points sprayed and not, in the field, in its pond and off the grid."""
    core = _core(field=Polygon([(0, -20), (50, -20), (50, 20), (0, 20)],
                               [[(20, -5), (30, -5), (30, 5), (20, 5)]]))
    _drive(core, -10.0, 25.0)
    coverage = core.coverage
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-30.0, 80.0, (40, 50)), rng.uniform(-40.0, 40.0, (40, 50))
    expected = coverage.covered(x, y) | ~coverage.in_boundary(x, y)
    assert np.array_equal(coverage.sprayed_or_outside(x, y), expected)
    grid = coverage.grid
    off = (x < grid.x0_m) | (y > grid.y0_m + grid.ny * grid.resolution_m)
    pond = (x > 21.0) & (x < 29.0) & (y > -4.0) & (y < 4.0)
    assert off.any() and expected[off].all() and pond.any() and expected[pond].all()
    for sprayed in (True, False):                  # both kinds in the field
        assert ((coverage.covered(x, y) == sprayed) & coverage.in_boundary(x, y)).any()


def test_the_operator_overrides_a_section_and_all_of_them():
    """In the field, section 2 forced off closes it alone; all forced on opens every
    section outside the field; 'auto' gives them back to the rule; a message names them."""
    core = _core()
    log, t = _drive(core, -10.0, 20.0)
    assert log[-1][2] == (True,) * 4
    core.set_override(1, 'off')
    assert core.step(t, 20.5, 0.0, 0.0, V) == (True, False, True, True)
    core.set_override(None, 'on')
    assert core.step(t + T, 70.0, 0.0, 0.0, V) == (True,) * 4        # outside: forced
    core.set_override(None, 'auto')
    assert core.step(t + 2 * T, 70.3, 0.0, 0.0, V) == (False,) * 4
    msg = msg_defs.section_override_msg(msg_defs.section_states_msg(
        _stamp(0), ()).header.stamp, {None: None, 1: False, 3: True})
    assert msg_defs.section_overrides(msg, 4) == {None: 'auto', 1: 'off', 3: 'on'}
    msg.name[0] = 'section_9'
    with pytest.raises(ValueError, match="unknown entry 'section_9'"):
        msg_defs.section_overrides(msg, 4)
    with pytest.raises(ValueError, match='no section 5'):
        core.set_override(4, 'on')
    # Without a pose the automatic sections hold; the operator's switches still apply.
    held = core.step(t + 3 * T, 20.0, 0.0, 0.0, V)
    core.set_override(0, 'off')
    assert core.hold(t + 4 * T) == (False,) + held[1:]


def test_the_planned_switches_reach_the_rate_loops_preview():
    """Approaching the east edge the plan holds the close at the time the boom's strip ends
    there; as the rate loop's plan, a section closing ahead lowers the setpoints after the
    switch by its share of the width."""
    core = _core()
    log, t = _drive(core, -10.0, 40.0)
    x = log[-1][1] + V * T                              # where the boom is at t
    plan = core.plan(t, x, 0.0, 0.0, V, 6.0)
    assert plan.states == (True,) * 4
    assert [states for _, states in plan.switches] == [(False,) * 4]
    # The close is commanded a latency before it takes effect where the strip ahead ends at
    # the edge: x + v (t_sw + latency - t) = 50.
    assert plan.switches[0][0] - t == pytest.approx((50.0 - x) / V - 0.3, abs=T + RES / V)
    assert core.commanded == (True,) * 4                # planned, nothing issued
    rate = RateSupervisor({'speed_source': 'simulated', 'simulated_speed_kmh': 12.0})
    assert rate.future(0, 12.0, 200.0) is None            # nothing known ahead
    rate.plan = SwitchPlan(0.0, (True,) * 4, [(0.9, (True, True, True, False))])
    # The nozzles' needs ahead (the setpoints ahead are those seen through the meter's lag).
    planned = np.asarray(rate.needs_ahead(0, 12.0, 200.0, rate.flow.config['n2'])[0])
    times = rate.flow.config['sample_time_s'] * np.arange(1, len(planned) + 1)
    after = times >= 0.9 - 1e-9
    # Q = R v w / 600: 200 l/ha at 12 km/h over 7 m, then over the 5 m left open.
    assert np.allclose(planned[~after], 200.0 * 12.0 * 7.0 / 600.0)
    assert np.allclose(planned[after], 200.0 * 12.0 * 5.0 / 600.0)
    assert SwitchPlan(0.0, (True,) * 4, [], stale_s=1.0).sections([2.5]) is None
    t_s, states, switches = msg_defs.section_plan(msg_defs.section_plan_msg(
        t, (True,) * 4, plan.switches))
    assert (t_s, states, switches) == (pytest.approx(t), (True,) * 4, plan.switches)
    for bad in ([(math.nan, (False,) * 4)], [(t - 1.0, (False,) * 4)]):
        with pytest.raises(ValueError, match='finite and not before'):
            msg_defs.section_plan(msg_defs.section_plan_msg(t, (True,) * 4, bad))


def test_boundary_files_are_read_and_bad_ones_refused(tmp_path):
    path = tmp_path / 'b.geojson'
    path.write_text(json.dumps({'type': 'FeatureCollection', 'features': [
        {'type': 'Feature', 'properties': {}, 'geometry': FIELD.__geo_interface__}]}))
    assert boundary_from_geojson(path).equals(FIELD)
    path.write_text(json.dumps({'type': 'LineString', 'coordinates': [[0, 0], [1, 1]]}))
    with pytest.raises(ValueError, match='Polygon'):
        boundary_from_geojson(path)
    path.write_text(json.dumps(Polygon([(8.1, 47.1), (8.2, 47.1), (8.2, 47.2)])
                               .__geo_interface__))
    with pytest.raises(ValueError, match='longitude/latitude'):
        boundary_from_geojson(path)


def test_the_field_measure_automatic_against_manual_sections():
    """The demo trapezoid with the seed rig at 12 km/h (docs/section-control.md): automatic
    sections skip and overlap less than the operator's all-at-once switches, within the
    issue's goals (overlap <= 2 %, skip <= 0.5 %, at least 60 % less overlap)."""
    rows = {mode: cover_field(TRAPEZOID, LAYOUT, mode, 12.0, 50.0, 0.3, 0.3)
            for mode in ('manual', 'auto')}
    auto, manual = rows['auto'], rows['manual']
    assert auto['field_m2'] == pytest.approx(TRAPEZOID.area, rel=1e-3)
    assert auto['overlap_pct'] <= 2.0 and auto['skip_pct'] <= 0.5
    assert auto['overlap_pct'] <= 0.4 * manual['overlap_pct']
    assert auto['skip_pct'] < manual['skip_pct']


def _stamp(t_ns):
    return msg_defs.section_states_msg(None, ()).header.stamp if t_ns is None else \
        _time(t_ns)


def _time(t_ns):
    from builtin_interfaces.msg import Time
    sec, nsec = divmod(int(t_ns), 10 ** 9)
    return Time(sec=sec, nanosec=nsec)


class _Injector(Node):
    def __init__(self, **kwargs):
        super().__init__('injector', **kwargs)
        self.odom = msg_defs.publisher(self, msg_defs.VEHICLE_ODOMETRY)
        self.override = msg_defs.publisher(self, msg_defs.SECTION_OVERRIDE)
        self.plan = msg_defs.publisher(self, msg_defs.SECTION_PLAN)


def test_the_node_publishes_section_states_and_the_plan(tmp_path):
    """On the running node: inside the field moving at 12 km/h every section opens; the
    operator's 'all off' and then 'section 2 on' are obeyed; the plan is published; the
    health reports the commands and the overrides."""
    from nav_msgs.msg import Odometry
    boundary = tmp_path / 'field.geojson'
    boundary.write_text(json.dumps(FIELD.__geo_interface__))
    with SimGraph() as graph:
        rec = graph.record([msg_defs.SECTION_STATES, msg_defs.SECTION_PLAN,
                            msg_defs.DIAGNOSTICS])
        node = graph.add(SectionControllerNode, sim_time=False,
                         params={'boundary_file': str(boundary), 'sample_time_s': T,
                                 'diagnostics_period_s': 0.1})
        inj = graph.add(_Injector, sim_time=False)
        graph.spin_until(lambda: node.count_publishers(msg_defs.VEHICLE_ODOMETRY.name) > 0,
                         10.0)

        def send_pose():
            odom = Odometry()
            odom.header.stamp = inj.get_clock().now().to_msg()
            odom.header.frame_id, odom.child_frame_id = 'map', 'base_link'
            odom.pose.pose.position.x = 10.0
            odom.pose.pose.orientation.w = 1.0
            odom.twist.twist.linear.x = V
            inj.odom.publish(odom)

        def states_now(expected):
            send_pose()
            msgs = rec.messages[msg_defs.SECTION_STATES.name]
            return msgs and msg_defs.section_states(msgs[-1][1], 4) == expected

        graph.spin_until(lambda: states_now((True,) * 4), 15.0)
        inj.override.publish(msg_defs.section_override_msg(_time(0), {None: False}))
        graph.spin_until(lambda: states_now((False,) * 4), 10.0)
        inj.override.publish(msg_defs.section_override_msg(_time(0), {1: True}))
        graph.spin_until(lambda: states_now((False, True, False, False)), 10.0)
        # The plan: the states commanded now and the commands ahead; the rate controller
        # takes it for its preview's section schedule.

        def planned():
            send_pose()
            plans = rec.messages[msg_defs.SECTION_PLAN.name]
            if not plans:
                return False
            _, states, switches = msg_defs.section_plan(plans[-1][1])
            return (switches[-1][1] if switches else states) == (False, True, False, False)
        graph.spin_until(planned, 10.0)
        status_name = msg_defs.SECTION_CONTROLLER_DIAGNOSTIC.status_name('/section_controller')

        def reported():
            send_pose()
            for _, msg in rec.messages[msg_defs.DIAGNOSTICS.name]:
                for s in msg.status:
                    values = {v.key: v.value for v in s.values}
                    if s.name == status_name and values.get('commanded') == '0100':
                        return values
        graph.spin_until(reported, 10.0)
        assert reported()['overrides'] == 'off,on,off,off'


def test_the_rate_controller_takes_the_plan_for_its_preview():
    """A sections/plan message becomes the rate controller's section schedule ahead; one
    for another number of sections is ignored."""
    with SimGraph() as graph:
        rate = graph.add(RateControllerNode, sim_time=False)
        inj = graph.add(_Injector, sim_time=False)
        graph.spin_until(lambda: rate.count_publishers(msg_defs.SECTION_PLAN.name) > 0, 10.0)
        wrong = msg_defs.section_plan_msg(5.0, (True,) * 3, [])
        inj.plan.publish(wrong)
        ahead = (True, True, False, False)
        inj.plan.publish(msg_defs.section_plan_msg(5.0, (True,) * 4, [(5.6, ahead)]))
        graph.spin_until(lambda: isinstance(rate.supervisor.plan, SwitchPlan), 10.0)
        assert rate.supervisor.plan.sections([5.3, 5.9]) == [(True,) * 4, ahead]


def test_the_plan_the_rate_controller_receives_is_the_commands_to_come(tmp_path):
    """Approaching the east edge: the section controller's plan, through the sections/plan
    message as the two nodes pass it, gives the rate supervisor the same needs ahead (the
    setpoints' on the commands, the feedforward's a valve latency later) as the section
    commands then issued on the way there (the preview reads a schedule of commands)."""
    from sprayer_control.nodes.rate_controller import switch_plan_of
    from sprayer_control.nodes.section_controller import plan_message
    rate_config = {'speed_source': 'simulated', 'simulated_speed_kmh': 12.0}
    probe = RateSupervisor(rate_config)
    ts, lat = probe.flow.config['sample_time_s'], probe.config['section_latency_s']
    boundary = tmp_path / 'field.geojson'
    boundary.write_text(json.dumps(FIELD.__geo_interface__))
    sections = SectionSupervisor({'boundary_file': str(boundary), 'sample_time_s': ts,
                                  'section_open_latency_s': lat,
                                  'section_close_latency_s': lat, 'plan_horizon_s': 6.0})
    step_ns = int(round(ts * 1e9))

    def at(k):
        t_ns = k * step_ns
        sections.on_odometry(t_ns, t_ns, -10.0 + V * k * ts, 0.0, 0.0, V)
        return sections.control(t_ns)

    k0 = int(round(48.0 / (V * ts)))                    # 2 m before the edge's close
    for k in range(k0):
        at(k)
    now = at(k0)
    received = switch_plan_of(plan_message(now))
    commands, before = [], now.states
    for k in range(k0 + 1, k0 + int(6.0 / ts)):
        states = at(k).states
        if states != before:
            commands.append((k * ts, states))
        before = states
    assert commands and not all(commands[-1][1])         # a close is coming
    issued = SwitchPlan(k0 * ts, now.states, commands)
    n = int(5.0 / ts)
    for latency_s in (0.0, lat):
        needs = []
        for plan in (received, issued):
            sup = RateSupervisor(rate_config, plan=plan)
            flows, states = sup.needs_ahead(now.t_ns, 12.0, 200.0, n, latency_s)
            needs.append((np.round(flows, 9).tolist(), states))
        assert needs[0] == needs[1]


@pytest.mark.parametrize('period_s', [0.3, 0.1])
def test_a_turn_is_painted_as_the_area_the_boom_sweeps(period_s):
    """A quarter circle of 10 m radius at 12 km/h, the boom (7 m) on: the painted area is the
    annulus sector the boom sweeps, pi / 4 ((R + w/2)^2 - (R - w/2)^2), every cell well inside
    it counted once (the boom's line turned between the poses, not a rectangle along the
    chord, which leaves wedges on the outer side and doubles the inner)."""
    res, radius = 0.2, 10.0
    field = Polygon([(-15.0, -15.0), (15.0, -15.0), (15.0, 15.0), (-15.0, 15.0)])
    core = SectionControl(LAYOUT, CoverageMap.for_boundary(field, res, LAYOUT.width_m), 50.0,
                          0.3, 0.3, period_s)
    core.set_override(None, 'on')
    w = V / radius                                       # turning left about the origin
    for k in range(int(round(math.pi / 2.0 / (w * period_s))) + 1):
        a = -math.pi / 2.0 + w * k * period_s            # from (0, -R) heading east
        core.step(k * period_s, radius * math.cos(a), radius * math.sin(a),
                  a + math.pi / 2.0, V)
    swept = k * period_s * w                             # the angle turned with the valves open
    start = -math.pi / 2.0 + 0.3 * w                     # they opened a latency after the start
    half = LAYOUT.width_m / 2.0
    expected = (swept - 0.3 * w) / 2.0 * ((radius + half) ** 2 - (radius - half) ** 2)
    counts = core.coverage.counts
    assert np.count_nonzero(counts) * res ** 2 == pytest.approx(expected, rel=0.01)
    x, y = core.coverage.grid.centres()
    r, ang = np.hypot(x, y), np.arctan2(y, x)
    inside = ((np.abs(r - radius) < half - 2 * res) & (ang > start + 0.05) &
              (ang < -math.pi / 2.0 + swept - 0.05))
    assert inside.sum() > 0 and np.all(counts[inside] == 1)


def test_without_a_plan_the_feedforward_sees_the_commands_a_latency_late():
    """A section command goes out at t1: the open nozzles ahead for the valve (the
    feedforward's, a section latency after each command) are those commanded before until
    the latency has passed, with a plan or without one (before, without a plan the new
    command counted at once, a latency before the valves move)."""
    from sprayer_control.rate.prescription import PrescriptionMap
    config = {'speed_source': 'simulated', 'simulated_speed_kmh': 12.0,
              'section_latency_s': 0.9}
    field = PrescriptionMap.from_zones([(tuple(FIELD.exterior.coords), 200.0)])
    closing = (True, True, True, False)
    out = {}
    for name, plan in (('none', None), ('plan', SwitchPlan(0.6 - 1e-6, closing, []))):
        sup = RateSupervisor(config, prescription=field)
        ts, lat = sup.flow.config['sample_time_s'], sup.config['section_latency_s']
        step = int(round(ts * 1e9))
        # Commanded just before Ts (all open) and 2 Ts (one closing).
        for k, states in ((1, (True,) * 4), (2, closing)):
            sup.on_sections(k * step, k * step - 1000, states)
            sup.on_pose(k * step, k * step - 1000, 10.0, 0.0, 0.0)
            sup.control(k * step)
        sup.plan = plan
        out[name] = sup.needs_ahead(2 * step, 12.0, 200.0, 6, lat)[1]
    # At 2 Ts + j Ts the valves hold the commands of 2 Ts + j Ts - latency.
    ahead = 2 * ts + ts * np.arange(1, 7) - lat
    expected = [closing if a >= 2 * ts - 1e-9 else (True,) * 4 for a in ahead]
    assert expected[0] != expected[-1]
    assert out['none'] == out['plan'] == expected


def test_a_pose_is_moved_on_to_the_control_instant_by_its_age():
    """A fix 0.3 s old at 12 km/h is 1 m behind the boom; on an arc of radius 5 m a quarter
    turn ends 5 m on and 5 m across; an age of 0 or less leaves it."""
    assert pose_at((2.0, 3.0, 0.0), 0.3, 12.0 / 3.6, 0.0) == \
        pytest.approx((3.0, 3.0, 0.0))
    x, y, h = pose_at((0.0, 0.0, 0.0), np.pi / 2.0 * 5.0, 1.0, 0.2)
    assert (x, y, h) == pytest.approx((5.0, 5.0, np.pi / 2.0))
    assert pose_at((1.0, 2.0, 0.5), -0.1, 3.0, 0.0) == (1.0, 2.0, 0.5)


@pytest.mark.parametrize('patch_m, closes', [(0.8, False), (1.4, False), (4.0, True)])
def test_no_switch_is_commanded_back_before_its_valve_has_made_it(patch_m, closes):
    """A sprayed patch ``patch_m`` long across the boom, on a boom with 0.6 s valves at a
    0.1 s period (2 m of travel in a latency). Shorter than that, the rule finds each
    section's strip ahead over it for fewer steps than a latency: a close commanded would be
    commanded back before the valve made it (a switch the valve cancels and the rate loop's
    preview counts as made, before), so none is commanded. Longer, each section closes over
    it and opens after it. Either way each command change comes at least a latency after
    the one before (the dwell), and every switch commanded is made, a latency later."""
    lat = 0.6
    core = _core(open_s=lat, close_s=lat)
    core.coverage.sweep(20.0, 0.0, 20.0 + patch_m, 0.0, 0.0, [LAYOUT.width_m / 2.0],
                        [-LAYOUT.width_m / 2.0], 0.0)
    out, _ = _drive(core, 0.0, 40.0)
    t = np.array([o[0] for o in out])
    # Every section starts closed.
    start = np.zeros((1, LAYOUT.count), dtype=bool)
    cmd = np.vstack((start, [o[2] for o in out]))
    act = np.vstack((start, [o[3] for o in out]))
    for i in range(LAYOUT.count):
        changes = t[cmd[1:, i] != cmd[:-1, i]]
        made = t[act[1:, i] != act[:-1, i]]
        assert np.all(np.diff(changes) >= lat - 1e-9), i
        # Each command's switch made a latency later (to the next control instant).
        assert len(made) == len(changes), i
        assert np.all((made - changes >= lat - 1e-9) & (made - changes <= lat + T + 1e-9)), i
        # Opened at the start; over a long patch closed and opened again.
        assert len(changes) == (3 if closes else 1), i


class _Guide(Node):
    def __init__(self, **kwargs):
        super().__init__('guide', **kwargs)
        self.path = msg_defs.publisher(self, msg_defs.FIELD_GUIDANCE)


def test_the_node_takes_the_guidance_line_and_reads_the_strips_on_it(tmp_path):
    """The guidance line published (latched) before the node starts reaches it: on the path
    its health says it reads the strips on it, off it (beyond guidance_tolerance_m) that it
    does not; a path in another frame is refused and the one it has kept, also after a
    cleanup and a configure (it is not sent again); without one (the other tests) it runs
    as before."""
    from nav_msgs.msg import Odometry
    boundary = tmp_path / 'field.geojson'
    boundary.write_text(json.dumps(FIELD.__geo_interface__))
    with SimGraph() as graph:
        guide = graph.add(_Guide, sim_time=False)
        guide.path.publish(msg_defs.guidance_path_msg(_time(0), 'map',
                                                      [(0.0, 0.0), (50.0, 0.0)]))
        rec = graph.record([msg_defs.DIAGNOSTICS])
        node = graph.add(SectionControllerNode, sim_time=False,
                         params={'boundary_file': str(boundary), 'sample_time_s': T,
                                 'diagnostics_period_s': 0.1, 'guidance_tolerance_m': 0.5})
        inj = graph.add(_Injector, sim_time=False)
        status_name = msg_defs.SECTION_CONTROLLER_DIAGNOSTIC.status_name('/section_controller')

        def guidance_reported(y_m, expected):
            odom = Odometry()
            odom.header.stamp = inj.get_clock().now().to_msg()
            odom.header.frame_id, odom.child_frame_id = 'map', 'base_link'
            odom.pose.pose.position.x, odom.pose.pose.position.y = 10.0, y_m
            odom.pose.pose.orientation.w = 1.0
            odom.twist.twist.linear.x = V
            inj.odom.publish(odom)
            msgs = rec.messages[msg_defs.DIAGNOSTICS.name]
            for _, msg in msgs[-3:]:
                for s in msg.status:
                    values = {v.key: v.value for v in s.values}
                    if s.name == status_name and values.get('guidance') == expected:
                        return True
            return False

        graph.spin_until(lambda: guidance_reported(0.3, 'on the path'), 15.0)
        graph.spin_until(lambda: guidance_reported(0.8, 'off the path'), 10.0)
        guide.path.publish(msg_defs.guidance_path_msg(_time(0), 'odom',
                                                      [(0.0, 0.8), (50.0, 0.8)]))
        seen = len(rec.messages[msg_defs.DIAGNOSTICS.name])
        graph.spin_until(lambda: len(rec.messages[msg_defs.DIAGNOSTICS.name]) > seen + 10,
                         10.0)
        graph.spin_until(lambda: guidance_reported(0.3, 'on the path'), 10.0)
        assert node.supervisor.controller.guidance.points_xy[0, 1] == 0.0
        # Designed again (cleanup, configure): the latched path, sent once, is kept.
        node.trigger_deactivate()
        node.trigger_cleanup()
        node.trigger_configure()
        node.trigger_activate()
        assert node.supervisor.controller.guidance is not None
        assert node.supervisor.controller.guidance.points_xy[0, 1] == 0.0


def test_the_guidance_health_says_held_while_the_pose_is_lost(tmp_path):
    """With a guidance line and no pose the sections hold: the health's guidance says so,
    not 'off the path' (the vehicle may be on it)."""
    boundary = tmp_path / 'field.geojson'
    boundary.write_text(json.dumps(FIELD.__geo_interface__))
    sup = SectionSupervisor({'boundary_file': str(boundary), 'sample_time_s': T})
    assert sup.on_guidance('map', [(0.0, 0.0), (50.0, 0.0)]) is None
    t_ns = int(1e9)
    assert sup.control(t_ns).held
    assert sup.health(t_ns).values['guidance'] == 'held: no pose'


def test_a_guidance_line_that_is_not_finite_is_refused_by_the_core_with_the_point(tmp_path):
    """The message's points are handed on as they are; the guidance line refuses a path with
    a point that is not finite, saying which, and the line kept before stays."""
    boundary = tmp_path / 'field.geojson'
    boundary.write_text(json.dumps(FIELD.__geo_interface__))
    sup = SectionSupervisor({'boundary_file': str(boundary), 'sample_time_s': T})
    assert sup.on_guidance('map', [(0.0, 0.0), (50.0, 0.0)]) is None
    msg = msg_defs.guidance_path_msg(_time(0), 'map', [(0.0, 1.0), (20.0, math.nan),
                                                       (50.0, 1.0)])
    frame, points = msg_defs.guidance_points(msg)
    assert frame == 'map' and len(points) == 3 and math.isnan(points[1][1])
    reason = sup.on_guidance(frame, points)
    assert reason is not None and 'finite' in reason and 'point 1' in reason
    assert sup.controller.guidance.points_xy[0, 1] == 0.0


@pytest.mark.parametrize('open_s, close_s', [(0.3, 0.3), (0.6, 0.3), (0.3, 0.9), (0.45, 0.3)])
def test_the_rule_reads_each_strip_once_and_decides_as_on_both_sets(open_s, close_s):
    """The rule's close and stay-closed, read on one set of strips where the opening's and
    the closing's are a whole number of periods apart, are those of the two sets read
    apart (the module's rule), at instants before, across and after the west edge and a
    half-sprayed strip."""
    core = _core(open_s=open_s, close_s=close_s)
    _drive(core, -10.0, 20.0)
    steps = 12
    lat = core.strips_ahead_s()
    thr = core.overlap_pct / 100.0
    for x in (-3.0, -1.0, 0.0, 10.0, 18.0, 49.0):
        pose = (x, 0.0, 0.0, V)
        j = T * np.arange(steps)
        bad_close = core.bad_fraction(*pose, lat[False] + j) > thr
        bad_open = core.bad_fraction(*pose, lat[True] + j) > thr
        close = bad_close & (bad_open if lat[True] > lat[False] else True)
        stay = bad_open | (bad_close if lat[False] > lat[True] else False)
        got_close, got_stay = core.rule(*pose, steps)
        np.testing.assert_array_equal(got_close, close)
        np.testing.assert_array_equal(got_stay, stay)
