"""The whole field through the node graph on simulated time (field_drive, section_controller,
rate_controller, sprayer_plant, sim_clock; launch/field_sim.launch.py's graph), on a small
field with a point-row edge, held against the ROS-free section core and a mass balance."""

import dataclasses
import math
import json

import numpy as np
import pytest
import shapely
import shapely.ops

import msg_defs
from sprayer_control.rate.controller import layout_from_config
from sprayer_control.rate.coverage import boundary_from_geojson, CoverageMap
from sprayer_control.rate.guidance import GuidancePath
from sprayer_control.common.params import merged
from sprayer_control.field.geodesy import LocalFrame
from sprayer_control.rate.section_control import (pose_at, SECTION_CONTROL_PARAMS,
                                                  SectionControl)
from sprayer_sim.harness.field_graph import (CONSUMERS, DISCOVERY_DELAY_S,
                                             field_graph_params, run_field_graph)
from sprayer_sim.loops.field_run import (guide, SECTION_PERIOD_S, section_step,
                                         spray_latencies_s)
from sprayer_sim.nodes.sim_clock import DDS_ANNOUNCEMENT_PERIOD_S
from sprayer_sim.nodes.field_drive import field_drive
from sprayer_sim.plants.sprayer import load_sprayer
from sprayer_sim.scenarios.field_plan import FieldDrive, pass_angle_for, pass_strips, plan_for

#: A small field (local metres): a rectangle with a slanted east edge, the point rows.
FIELD = shapely.Polygon([(0.0, 0.0), (40.0, 0.0), (52.0, 24.0), (0.0, 24.0)])
SPEED_KMH = 12.0


@pytest.fixture(scope='module')
def field_run(tmp_path_factory):
    path = tmp_path_factory.mktemp('field') / 'field.geojson'
    path.write_text(json.dumps(shapely.geometry.mapping(FIELD)))
    return run_field_graph(str(path), 'seed_rig', SPEED_KMH)


def _by_stamp(messages, topic):
    return messages[topic.name]


def _strips_ahead(field_run, layout, ts):
    """[(t_ns, sections' states, per section the stretches of the boom line it sweeps)] at
    each sections/state the node published after two poses: the boom from the last pose
    (stamped a tick before) moved on the arc the last two poses describe (their heading
    change over their stamps' gap; straight when it is 0) at the pose's speed, by the pose's
    age (to where the boom is when the node decides) and on to the stations from the
    shorter valve latency (+ the lines' refill, the graph's parameters) to the longer plus
    a control period; each section's stretch across the boom there."""
    lat = field_run.params['section_controller']
    lats = (lat['section_open_latency_s'], lat['section_close_latency_s'])
    ahead = np.linspace(min(lats), max(lats) + ts, 7)
    odom = _by_stamp(field_run.messages, msg_defs.VEHICLE_ODOMETRY)
    stamps = [s for s, _ in odom]
    out = []
    for t_ns, msg in _by_stamp(field_run.messages, msg_defs.SECTION_STATES):
        i = int(np.searchsorted(stamps, t_ns)) - 1
        if i < 1:
            continue
        (s0, m0), (s1, m1) = odom[i - 1], odom[i]
        h0, h1 = (msg_defs.yaw_of(m.pose.pose.orientation) for m in (m0, m1))
        w = np.remainder(h1 - h0 + np.pi, 2.0 * np.pi) - np.pi
        w /= (s1 - s0) * 1e-9
        v = m1.twist.twist.linear.x
        x1, y1 = m1.pose.pose.position.x, m1.pose.pose.position.y
        taus = (t_ns - s1) * 1e-9 + ahead
        h = h1 + w * taus
        if abs(w) < 1e-9:
            x, y = x1 + v * taus * np.cos(h1), y1 + v * taus * np.sin(h1)
        else:
            r = v / w
            x, y = x1 + r * (np.sin(h) - np.sin(h1)), y1 - r * (np.cos(h) - np.cos(h1))
        stretches = []
        for j, offset in enumerate(layout.section_offsets_m()):
            half = layout.section_width_m(j) / 2.0
            a, b = offset + half, offset - half
            stretches.append([shapely.LineString([(xk - a * np.sin(hk), yk + a * np.cos(hk)),
                                                  (xk - b * np.sin(hk), yk + b * np.cos(hk))])
                              for xk, yk, hk in zip(x, y, h)])
        out.append((t_ns, msg_defs.section_states(msg, layout.count), stretches))
    return out


def test_the_graph_drives_the_whole_field_in_lock_step(field_run):
    spec = load_sprayer('seed_rig')
    drive = FieldDrive(plan_for(FIELD, spec.layout), SPEED_KMH, spec.layout.count)
    ts = spec.sample_time_s
    assert field_run.missed == 0
    assert field_run.sim_s == pytest.approx(np.floor(drive.duration_s / ts) * ts, abs=1e-6)
    odom = _by_stamp(field_run.messages, msg_defs.VEHICLE_ODOMETRY)
    assert len(odom) == field_run.ticks
    # The poses are the plan's: the drive at each stamp.
    for stamp, msg in odom[::10]:
        x, y, _ = drive.pose(stamp * 1e-9)
        assert (msg.pose.pose.position.x, msg.pose.pose.position.y) == pytest.approx((x, y))


def test_the_section_controller_steps_at_its_default_period_as_in_the_field_run(field_run):
    """The section controller and the pose (field_drive) at the node's default period,
    0.1 s, the ROS-free field run's (SECTION_PERIOD_S); the rate loop at the sprayer's."""
    spec = load_sprayer('seed_rig')
    assert SECTION_PERIOD_S == merged(SECTION_CONTROL_PARAMS, {})['sample_time_s'] == 0.1
    assert field_run.params['section_controller']['sample_time_s'] == SECTION_PERIOD_S
    assert field_run.params['field_drive']['period_s'] == SECTION_PERIOD_S
    for topic, period_s in ((msg_defs.SECTION_STATES, SECTION_PERIOD_S),
                            (msg_defs.VEHICLE_ODOMETRY, SECTION_PERIOD_S),
                            (msg_defs.FLOW_MEASURED, spec.sample_time_s)):
        stamps = np.array([s for s, _ in _by_stamp(field_run.messages, topic)])
        assert np.diff(stamps) * 1e-9 == pytest.approx(period_s, abs=1e-6), topic.name


def test_the_section_controller_switches_as_the_ros_free_core_on_the_same_poses(field_run):
    """Replayed into the ROS-free SectionControl with the node's timing (at instant t the
    pose stamped before t moved on to t by :func:`pose_at`, the operator's master switch
    received before t) and the guidance line field_drive published, the commands are the
    node's at every step; without the guidance line they are not."""
    params = dict(field_run.params['section_controller'])
    params.pop('use_sim_time')
    params = merged(SECTION_CONTROL_PARAMS, params)
    layout = layout_from_config(params)
    msgs = field_run.messages
    (_, path), = msgs[msg_defs.FIELD_GUIDANCE.name]
    frame, points = msg_defs.guidance_points(path)
    assert frame == params['map_frame_id']
    node, guided = _replay(field_run, params, layout, points)
    assert node == guided
    assert _replay(field_run, params, layout, None)[1] != node


def _replay(field_run, params, layout, points):
    """(the node's commands, the replay's), with the guidance line ``points`` or none."""
    coverage = CoverageMap.for_boundary(FIELD, params['coverage_resolution_m'], layout.width_m)
    core = SectionControl(layout, coverage, params['overlap_pct'],
                          params['section_open_latency_s'], params['section_close_latency_s'],
                          params['sample_time_s'], params['min_speed_kmh'])
    if points is not None:
        core.guidance = GuidancePath(points, params['guidance_tolerance_m'])
    msgs = field_run.messages
    odom = _by_stamp(msgs, msg_defs.VEHICLE_ODOMETRY)
    overrides = _by_stamp(msgs, msg_defs.SECTION_OVERRIDE)
    states = _by_stamp(msgs, msg_defs.SECTION_STATES)
    count = layout.count
    node, replay = [], []
    for t_ns, msg in states:
        for stamp, o in overrides:
            if stamp < t_ns:
                for section, mode in msg_defs.section_overrides(o, count).items():
                    core.set_override(section, mode)
        before = [(s, m) for s, m in odom if s < t_ns]
        if before:
            stamp, m = before[-1]
            p, v = m.pose.pose, m.twist.twist.linear.x
            pose = pose_at((p.position.x, p.position.y, msg_defs.yaw_of(p.orientation)),
                           (t_ns - stamp) * 1e-9, v, 0.0)
            replay.append(core.step(t_ns * 1e-9, *pose, v))
        else:
            replay.append(core.hold(t_ns * 1e-9))
        node.append(msg_defs.section_states(msg, count))
    return node, replay


def test_sections_close_off_the_field_and_open_over_unsprayed_ground(field_run):
    """Second method, shapely on the plan: a section whose stretches of the boom line (the
    stations of its strip ahead, :func:`_strips_ahead`: on a corner loop the turn rate's
    arc, as the core looks) are all more than 0.75 m outside the field is commanded closed;
    along the first headland leg, over ground not sprayed yet, a section whose stretches
    are all 0.75 m inside is open."""
    spec = load_sprayer('seed_rig')
    layout, ts = spec.layout, spec.sample_time_s
    v = SPEED_KMH / 3.6
    inner, outer = FIELD.buffer(-0.75), FIELD.buffer(0.75)
    # The first headland leg's span of time [s]: nothing is sprayed ahead of it yet.
    pieces = plan_for(FIELD, layout)
    k = [p.kind for p in pieces].index('headland')
    start_m = sum(p.length_m for p in pieces[:k])
    first_leg = (start_m / v, (start_m + pieces[k].length_m) / v)
    outside, along = [], []
    for t_ns, states, stretches in _strips_ahead(field_run, layout, ts):
        for i, strip in enumerate(stretches):
            if not any(s.intersects(outer) for s in strip):
                outside.append(states[i])
            elif first_leg[0] < t_ns * 1e-9 < first_leg[1] and all(
                    inner.contains(s) for s in strip):
                along.append(states[i])
    assert len(outside) >= 10 and len(along) >= 40
    assert not any(outside)
    assert all(along)


def test_the_metered_volume_is_what_the_nozzles_and_lines_took(field_run):
    """Mass balance: the volume the rate controller counted from the flowmeter (console)
    is what the plant booked into the nozzles and the refilling section lines (inline
    plumbing: the meter sees both), within the meter's lag and delay (1.3 s) times the
    largest flow on flow/true."""
    spec = load_sprayer('seed_rig')
    true = [msg_defs.joint_value(msg_defs.FLOW_TRUE, m, 'velocity') * msg_defs.LPM_PER_M3S
            for _, m in field_run.messages[msg_defs.FLOW_TRUE.name]]
    booked = field_run.nodes['sprayer_plant'].plant.volumes_l
    counted_l = field_run.nodes['rate_controller'].supervisor.console.values()[
        'volume_applied_l']
    lag_l = max(true) * (spec.meter_lag_s + spec.meter_delay_s) / 60.0
    assert booked['nozzles'] > 10.0
    assert counted_l == pytest.approx(booked['nozzles'] + booked['refill'], abs=lag_l)
    figures = field_run.figures()         # what the demo prints
    assert (figures['nozzles_l'], figures['counted_l']) == \
        (round(booked['nozzles'], 2), round(counted_l, 2))


def test_sections_close_over_the_headland_and_passes_already_sprayed(field_run):
    """Second method, shapely on the plan: on a pass, a section whose stretches of the boom
    line (:func:`_strips_ahead`) lie 0.75 m inside the strips of the headland legs and
    passes driven before it (within the field) is commanded closed, and one 0.75 m clear of
    them and inside the field open: the headland at the passes' ends and the last pass,
    and the obstacle's lap the passes run into. A pass after the transit sprays only from
    where the boom
    is when its valves have opened: the master switch back on (sections/override), the
    next control instant, the opening latency and the lines' refill, and the pose a tick
    old; before that, the headland's strip and the pass's leave a gap the last pass's
    end sprays."""
    spec = load_sprayer('seed_rig')
    layout, ts = spec.layout, spec.sample_time_s
    v = SPEED_KMH / 3.6
    lat = field_run.params['section_controller']
    ahead_s = max(lat['section_open_latency_s'], lat['section_close_latency_s'])
    pieces = plan_for(FIELD, layout)
    ends_s = np.cumsum([p.length_m for p in pieces]) / v
    on_s = max([s * 1e-9 for s, m in _by_stamp(field_run.messages, msg_defs.SECTION_OVERRIDE)
                if msg_defs.section_overrides(m, layout.count)[None] == 'auto'], default=0.0)
    first_spray_m = (on_s + 2.0 * ts + lat['section_open_latency_s']) * v
    starts_m = np.concatenate(([0.0], ends_s[:-1] * v))
    # The passes and their extensions (on past the headland's edge until the whole boom
    # has left it), after the last transit.
    first = max(j for j, p in enumerate(pieces) if p.kind == 'transit')
    sprayed_before = {}
    over, clear = [], []
    for t_ns, states, stretches in _strips_ahead(field_run, layout, ts):
        t_pose = (t_ns * 1e-9 - ts) + ahead_s
        k = int(np.searchsorted(ends_s, t_pose))
        if k >= len(pieces) or k <= first or pieces[k].kind not in ('pass', 'extension'):
            continue
        if k not in sprayed_before:
            driven = [p if starts_m[j] >= first_spray_m or p.kind != 'pass' else
                      dataclasses.replace(p, points=np.array(shapely.ops.substring(
                          shapely.LineString(p.points), first_spray_m - starts_m[j],
                          p.length_m).coords))
                      for j, p in enumerate(pieces[:k])]
            done = pass_strips(driven, layout.width_m,
                               kinds={'headland', 'pass', 'extension'})
            sprayed = done.intersection(FIELD)
            sprayed_before[k] = (sprayed.buffer(-0.75),
                                 FIELD.buffer(-0.75).difference(sprayed.buffer(0.75)))
        inside, free = sprayed_before[k]
        for i, strip in enumerate(stretches):
            if all(inside.contains(s) for s in strip):
                over.append(states[i])
            elif all(free.contains(s) for s in strip):
                clear.append(states[i])
    assert len(over) >= 20 and len(clear) >= 20
    assert not any(over)
    assert all(clear)


def test_the_master_switch_is_off_across_the_transit_and_the_corner_loops(field_run):
    """field_drive switches every section off on sections/override for each stretch of
    master-off pieces (the headland lap's corner loops and the transit to the first pass:
    the plan's MASTER_OFF_KINDS) and back to automatic after it: every section is commanded
    closed while the boom, the master's look-ahead on, is on one (give or take a control period),
    and the first pass opens again."""
    spec = load_sprayer('seed_rig')
    v, ts = SPEED_KMH / 3.6, spec.sample_time_s
    pieces = plan_for(FIELD, spec.layout)
    ends_s = np.cumsum([p.length_m for p in pieces]) / v
    starts_s = np.concatenate(([0.0], ends_s[:-1]))
    # The stretches of consecutive master-off pieces [s].
    spans = []
    for j, p in enumerate(pieces):
        if not p.master:
            if spans and abs(spans[-1][1] - starts_s[j]) < 1e-9:
                spans[-1][1] = ends_s[j]
            else:
                spans.append([starts_s[j], ends_s[j]])
    # Three corner loops on a four-sided field, then the transit.
    assert len(spans) == 4 and pieces[-1].master
    modes = [msg_defs.section_overrides(m, spec.layout.count)[None]
             for _, m in field_run.messages[msg_defs.SECTION_OVERRIDE.name]]
    assert modes == ['auto'] + ['off', 'auto'] * len(spans)
    first = [j for j, p in enumerate(pieces) if p.kind == 'pass'][0]
    off, first_pass = [], []
    ahead = field_run.nodes['field_drive'].lookahead_s
    for t_ns, msg in field_run.messages[msg_defs.SECTION_STATES.name]:
        # Where the boom is when a command issued now has closed the valves, and when one
        # would have opened them (the opening's look-ahead: the valve and its line's refill).
        t, t_open = t_ns * 1e-9 + ahead[False], t_ns * 1e-9 + ahead[True]
        states = msg_defs.section_states(msg, spec.layout.count)
        if any(t0 + ts < t and t_open < t1 - ts for t0, t1 in spans):
            off.append(states)
        elif ends_s[first - 1] + ts < t < ends_s[first] - 2.0:
            first_pass.append(states)
    assert len(off) >= 3 * len(spans) and len(first_pass) >= 3
    assert not any(any(s) for s in off)
    assert all(all(s) for s in first_pass)


def test_the_master_switch_looks_ahead_as_the_field_run(field_run):
    """field_drive's master look-ahead is the ROS-free field run's section core's (an
    opening by its valve's 0.3 s and its line's 0.3 s refill on the seed rig at 200 l/ha and
    12 km/h, a closing by its valve's 0.3 s), and the section steps its sections/override
    messages are for (a period after each) are the ROS-free run's on the same drive (after
    the first, at the start): each back to automatic at the step the run's sections are,
    each off at the step the run's last section is or up to the difference of the two
    look-aheads after (a section the run's core had closed already looks ahead by the
    opening). With the valve's latency alone for an opening, each back to automatic was
    0.3 s late."""
    spec = load_sprayer('seed_rig')
    layout = spec.layout
    core = SectionControl(layout, CoverageMap.for_boundary(FIELD, 0.5, layout.width_m), 70.0,
                          *spray_latencies_s(spec, 200.0, SPEED_KMH), SECTION_PERIOD_S)
    node = field_run.nodes['field_drive']
    assert node.lookahead_s == core.lookahead_s == pytest.approx({True: 0.6, False: 0.3})
    drive = FieldDrive(plan_for(FIELD, layout), SPEED_KMH, layout.count)
    guide(core, drive)
    period_ns = int(round(SECTION_PERIOD_S * 1e9))
    free, off = [], None
    for k in range(1, int(drive.duration_s / SECTION_PERIOD_S) + 1):
        section_step(core, drive, k * period_ns * 1e-9, 'auto')
        now = all(m == 'off' for m in core.overrides)
        if now != off and (now or all(m == 'auto' for m in core.overrides)):
            off = now
            free.append((k * period_ns, 'off' if off else 'auto'))
    sent = [(t_ns + period_ns, msg_defs.section_overrides(m, layout.count)[None])
            for t_ns, m in field_run.messages[msg_defs.SECTION_OVERRIDE.name]]
    assert [m for _, m in sent] == [m for _, m in free] == ['auto'] + ['off', 'auto'] * 4
    spread_ns = (core.lookahead_s[True] - core.lookahead_s[False]) * 1e9 + 1.0
    # After the first, sent at the node's first tick.
    for (t_node, mode), (t_free, _) in zip(sent[1:], free[1:]):
        assert (t_node == t_free if mode == 'auto' else 0 <= t_node - t_free <= spread_ns)


def test_a_wgs84_field_is_handed_to_the_controllers_in_the_drives_local_frame(tmp_path):
    """The field file in WGS 84 (RFC 7946 lon/lat): the boundary the section controller
    gets is the field's shape in metres (the same area to 0.1 %, projected around the
    centre of its bounds), the one the vehicle drives; no prescription in it, so none for
    the rate controller (its target everywhere)."""
    frame = LocalFrame(48.0, 11.0)
    ring = [list(frame.to_wgs84(x, y)) for x, y in FIELD.exterior.coords]
    path = tmp_path / 'field_wgs84.geojson'
    path.write_text(json.dumps({'type': 'FeatureCollection', 'features': [
        {'type': 'Feature', 'properties': {},
         'geometry': {'type': 'Polygon', 'coordinates': [ring]}}]}))
    params = field_graph_params(str(path), 'seed_rig', SPEED_KMH, str(tmp_path / 'work'))
    local = boundary_from_geojson(params['section_controller']['boundary_file'])
    assert local.area == pytest.approx(FIELD.area, rel=1e-3)
    _, boundary, prescription = field_drive(str(path), load_sprayer('seed_rig'), SPEED_KMH)
    assert local.equals_exact(boundary, 1e-6) and prescription is None
    assert 'prescription_file' not in params['rate_controller']
    # The centre of its bounds at the origin.
    x0, y0, x1, y1 = local.bounds
    assert (x0 + x1) / 2.0 == pytest.approx(0.0, abs=0.01)
    assert (y0 + y1) / 2.0 == pytest.approx(0.0, abs=0.01)


def test_the_graph_looks_ahead_by_the_valves_and_the_lines_refill_as_the_field_run(tmp_path):
    """The section controller's look-ahead is the ROS-free field run's
    (``spray_latencies_s``): an open by its valve's latency and the refill of its line, by
    hand 10 ml at the 2 l/min a nozzle passes at 200 l/ha, 12 km/h and 0.5 m spacing is
    0.3 s, so 0.3 + 0.3 s on the seed rig; a close by its valve's 0.3 s."""
    spec = load_sprayer('seed_rig')
    assert (spec.section_open_latency_s, spec.section_close_latency_s) == (0.3, 0.3)
    assert (spec.refill_l_per_nozzle, spec.layout.spacing_m) == (0.01, 0.5)
    params = field_graph_params('demo', 'seed_rig', SPEED_KMH, str(tmp_path))
    sections = params['section_controller']
    latencies = (sections['section_open_latency_s'], sections['section_close_latency_s'])
    assert latencies == pytest.approx((0.6, 0.3))
    assert latencies == spray_latencies_s(spec, 200.0, SPEED_KMH)


def test_the_clock_waits_for_every_node_that_reads_a_lockstep_topic(field_run):
    """field_graph_params' CONSUMERS (the clock starts once each is connected) are the
    graph's own subscriptions to each lock-step topic, the clock's aside."""
    readers = field_run.readers
    params = field_run.params['sim_clock']
    assert dict(zip(params['lockstep_topics'], params['lockstep_subscribers'])) == {
        t: readers.get(t, 0) for t in params['lockstep_topics']} == CONSUMERS


def test_the_launched_clock_waits_a_discovery_round_after_it_sees_the_graph(field_run):
    """Separate processes (field_sim.launch.py): what the clock sees of the graph a
    producer may not have found yet (discovery is per participant); the clock waits, once
    it sees every consumer, longer than a participant's announcement period, so a producer
    that missed a consumer's first announcements has matched it at t > 0 (in one process
    the harness checks the matches themselves and does not wait)."""
    start_delay_s = field_run.params['sim_clock']['start_delay_s']
    assert start_delay_s == DISCOVERY_DELAY_S > DDS_ANNOUNCEMENT_PERIOD_S


def test_field_drive_plans_for_the_section_controllers_overlap_setting():
    """field_drive's overlap_pct chooses the passes' direction as the ROS-free run does for
    the same setting (plan_for at it): on the demo field field_24m's passes at 40 % run
    along the pond's west side (259.7°), not the field's (270°, at 50 % and up), so a node
    left at 70 would drive another plan than a section controller at 40 expects."""
    spec = load_sprayer('field_24m')
    at_40, boundary, _ = field_drive('demo', spec, SPEED_KMH, 40.0)
    at_70, _, _ = field_drive('demo', spec, SPEED_KMH)
    at = math.degrees(pass_angle_for(boundary, spec.layout, 40.0))
    assert at == pytest.approx(259.7, abs=0.1)
    assert math.degrees(pass_angle_for(boundary, spec.layout)) == pytest.approx(270.0)
    run_40 = FieldDrive(plan_for(boundary, spec.layout, 40.0), SPEED_KMH, spec.layout.count)
    np.testing.assert_array_equal(at_40.path_xy, run_40.path_xy)
    assert at_40.path_xy.shape != at_70.path_xy.shape or \
        not np.array_equal(at_40.path_xy, at_70.path_xy)
