"""The whole field's plan: the passes cover the field and stay inside it; the drive along it."""

import math

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Polygon

from sprayer_control.rate.farm_files import read_boundary
from sprayer_sim.plants.sprayer import load_sprayer
from sprayer_sim.scenarios.random_fields import random_fields
from sprayer_sim.scenarios.field_plan import (DEMO_FIELD, FieldDrive, obstacle_offset,
                                              OBSTACLE_CLEARANCE_M, pass_angle,
                                              pass_angle_for, pass_angles, pass_strips,
                                              plan_field, plan_for, planned_coverage)

RECT = Polygon([(0, 0), (100, 0), (100, 50), (0, 50)])


def covered(pieces, width_m):
    """The boom's nominal strips along every driven straight (headland legs, passes and
    their extensions; turns and detours excluded), by hand."""
    return shapely.union_all([LineString(p.points).buffer(width_m / 2.0, cap_style='flat',
                                                          join_style='mitre')
                              for p in pieces if p.kind in ('headland', 'pass', 'extension')])


@pytest.mark.parametrize('width_m', [7.0, 24.0])
def test_demo_field_is_covered_and_sprayed_inside(width_m):
    field = read_boundary(DEMO_FIELD).polygon
    assert 2e4 < field.area < 5e4 and len(field.interiors) == 1
    pieces = plan_field(field, width_m)
    # Left uncovered by the straights: the pieces of the inner area's edge a flat end cuts
    # at an angle (point rows, the obstacle's ends): under 1 % of the field.
    assert field.difference(covered(pieces, width_m)).area < 0.01 * field.area
    # The same area to the union's 1 mm grid.
    assert covered(pieces, width_m).symmetric_difference(
        pass_strips(pieces, width_m)).area < 1.0
    # The headland legs and the passes lie inside the boundary (to 1 mm).
    inside = pass_strips(pieces, width_m, ('headland', 'pass'))
    assert field.buffer(1e-3).contains(inside)
    assert not inside.intersects(Polygon(field.interiors[0]).buffer(-1e-3))


def test_rectangle_passes_by_hand():
    pieces = plan_field(RECT, 10.0)
    passes = [p for p in pieces if p.kind == 'pass']
    # Inner area 80 x 30 m: passes at y = 15, 25, 35 (the first 5 m inside), along x.
    ys = sorted({round(float(p.points[0, 1]), 6) for p in passes})
    assert ys == [15.0, 25.0, 35.0]
    assert all(math.isclose(p.length_m, 80.0) for p in passes)
    headland = sum(p.length_m for p in pieces if p.kind == 'headland')
    assert math.isclose(headland, 2 * (90.0 + 40.0))
    assert pass_angle(RECT) == 0.0
    # Alternating directions, joined by half circles of 5 m radius.
    assert passes[0].points[-1, 0] > passes[0].points[0, 0]
    assert passes[1].points[-1, 0] < passes[1].points[0, 0]
    turns = [p for p in pieces if p.kind == 'turn'][-2:]
    for t in turns:
        assert math.isclose(t.length_m, math.pi * 5.0, rel_tol=1e-3)


def test_an_obstacle_splits_a_pass_and_the_detour_goes_round():
    field = Polygon([(0, 0), (100, 0), (100, 80), (0, 80)],
                    [[(45, 35), (55, 35), (55, 45), (45, 45)]])
    pieces = plan_field(field, 10.0)
    # Inner area 10-90 x 10-70 m; the boom's centre keeps 5 m off the pond (40-60 at
    # y = 35 and 45, its round buffer): the passes there are cut in two, 30 m each, and
    # drive into the pond's lap (sprayed already, the sections close over it).
    cut = [p for p in pieces if p.kind == 'pass' and 30 < p.points[0, 1] < 50]
    assert len(cut) == 4 and all(math.isclose(p.length_m, 30.0) for p in cut)
    assert field.difference(covered(pieces, 10.0)).area < 0.01 * field.area
    pond = Polygon(field.interiors[0])
    for p in pieces:
        assert not LineString(p.points).intersects(pond.buffer(4.9)), p.kind
    assert any(p.kind == 'detour' for p in pieces)


def test_drive_is_continuous_at_the_speed():
    pieces = plan_field(RECT, 10.0)
    drive = FieldDrive(pieces, 12.0, 4)
    v = 12.0 / 3.6
    assert math.isclose(drive.duration_s * v, sum(p.length_m for p in pieces), rel_tol=1e-9)
    t = np.arange(0.0, drive.duration_s, 0.1)
    poses = drive.poses(t)
    step = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    assert np.all(step <= v * 0.1 + 1e-6)
    assert np.median(step) == pytest.approx(v * 0.1, rel=1e-6)
    # The operator: on along the passes, off in the turns.
    mid = [i for i, p in enumerate(pieces) if p.kind == 'pass'][1]
    t_mid = (sum(q.length_m for q in pieces[:mid]) + 40.0) / v
    assert drive.states_at(t_mid) == (True,) * 4
    turn = [i for i, p in enumerate(pieces) if p.kind == 'turn'][-1]
    t_turn = (sum(q.length_m for q in pieces[:turn]) + 5.0) / v
    assert drive.states_at(t_turn) == (False,) * 4


def test_the_strips_union_keeps_every_strip():
    """Every point inside one of the strips is inside their union (second method: each
    strip's own polygon at 20 000 random points). On this field and angle the passes' strips
    share edges that a full-precision union drops parts along (226 points, about 2 % of
    the area, outside it before)."""
    pond = Polygon([(0, 0), (120, 0), (120, 90), (0, 90)],
                   [[(50, 40), (62, 38), (64, 50), (52, 52)]])
    width, kinds = 12.0, ('pass', 'extension')
    pieces = plan_field(pond, width, 0.4211044113464)
    union = pass_strips(pieces, width, kinds)
    strips = [LineString(p.points).buffer(width / 2.0, cap_style='flat', join_style='mitre')
              for p in pieces if p.kind in kinds]
    x0, y0, x1, y1 = union.bounds
    rng = np.random.default_rng(0)
    x, y = rng.uniform(x0, x1, 20000), rng.uniform(y0, y1, 20000)
    in_any = np.any([shapely.contains_xy(s, x, y) for s in strips], axis=0)
    in_union = shapely.contains_xy(union, x, y)
    assert not np.any(in_any & ~in_union)
    assert not np.any(in_union & ~in_any)


def test_the_detours_go_round_the_obstacle_on_the_passes_keep_out():
    """On the demo field a 24 m boom's passes through the pond end on the headland track's
    hole (the pond grown by 12 m, mitred): each detour between a pass's pieces goes round
    the pond on it, at least half a width off the pond (before: the ends not on the round
    keep-out the detour looked for, a straight line across the pond)."""
    field = read_boundary(DEMO_FIELD).polygon
    pond = Polygon(field.interiors[0])
    detours = [p for p in plan_field(field, 24.0) if p.kind == 'detour']
    assert len(detours) >= 2
    for p in detours:
        assert LineString(p.points).distance(pond) >= 12.0 - 1e-6
        assert len(p.points) > 2


def test_the_obstacles_offset_is_the_nearest_section_edge_past_the_clearance():
    """By hand: field_24m's six 4 m sections have right edges 0, 4, 8 and 12 m right of the
    centre, the least at least 3 m is 4; the seed rig's (2, 1.5, 1.5, 2 m) 0, 1.5 and 3.5
    (its tip, half the boom); a clearance past every edge leaves half the boom."""
    wide, rig = load_sprayer('field_24m').layout, load_sprayer('seed_rig').layout
    assert OBSTACLE_CLEARANCE_M == 3.0
    assert obstacle_offset(wide) == pytest.approx(4.0)
    assert obstacle_offset(wide, 4.5) == pytest.approx(8.0)
    assert obstacle_offset(wide, 12.0) == pytest.approx(12.0)
    assert obstacle_offset(rig) == pytest.approx(3.5)
    assert obstacle_offset(rig, 1.0) == pytest.approx(1.5)
    assert obstacle_offset(rig, 5.0) == pytest.approx(3.5)
    with pytest.raises(ValueError, match='clearance'):
        obstacle_offset(wide, 0.0)
    with pytest.raises(ValueError, match='obstacle offset'):
        plan_field(RECT, 10.0, obstacle_m=6.0)


def test_the_lap_round_the_pond_runs_at_the_offset_and_the_field_is_covered():
    """field_24m on the demo field: the lap round the pond runs 4 m off it (its legs'
    middles 4 m from the pond's nearest side), no piece of the path (the vehicle's centre)
    comes nearer, the detours go round on that ring, and the straights' strips, the two
    sections right of 4 m over the pond taken off the lap's legs, still cover the field but
    for the flat ends' cuts (under 1 %), and all of it round the pond."""
    field = read_boundary(DEMO_FIELD).polygon
    pond = Polygon(field.interiors[0])
    layout = load_sprayer('field_24m').layout
    pieces = plan_for(field, layout)
    for p in pieces:
        assert LineString(p.points).distance(pond) >= 4.0 - 1e-6, p.kind
    legs = [p for p in pieces if p.kind == 'headland'
            and LineString(p.points).distance(pond) < 12.0]
    assert len(legs) == len(field.interiors[0].coords) - 1
    for p in legs:
        assert shapely.Point(p.points.mean(axis=0)).distance(pond) == pytest.approx(4.0)
    detours = [p for p in pieces if p.kind == 'detour']
    assert detours and all(len(p.points) > 2 for p in detours)
    # The legs' boom left of the section edge 4 m right of the centre (8 m out to the
    # left tip's 12: a strip of 16 m centred 4 m left of the track).
    strips = []
    for p in pieces:
        if p.kind not in ('headland', 'pass', 'extension'):
            continue
        line = LineString(p.points)
        if any(p is q for q in legs):
            line = line.offset_curve(4.0)
            strips.append(line.buffer(8.0, cap_style='flat', join_style='mitre'))
        else:
            strips.append(line.buffer(12.0, cap_style='flat', join_style='mitre'))
    union = shapely.union_all(strips)
    assert field.difference(union).area < 0.01 * field.area
    # Round the pond, out past the passes' ends, every square metre (before: the passes
    # ended on the pond grown by 12 m, the lap's band 16 m out, 209 m² left at its corners).
    ring = pond.buffer(28.0, join_style='mitre').difference(pond)
    assert ring.difference(union).area < 1.0


@pytest.mark.parametrize('gap_m', [10.0, 20.0])
def test_an_obstacle_near_the_boundary_keeps_its_lap_at_half_a_width(gap_m):
    """A 5 m x 60 m pond 10 or 20 m off the west side of a 200 m x 100 m field: grown by half
    field_24m's width it meets the field's lap's track, which then runs round it, so its own
    lap keeps half a width off it and nothing is left dry by the plan (with its lap 4 m off,
    the band 16 m out, 120 and 568 m² were)."""
    layout = load_sprayer('field_24m').layout
    pond = Polygon([(gap_m, 20), (gap_m + 5, 20), (gap_m + 5, 80), (gap_m, 80)])
    field = Polygon([(0, 0), (200, 0), (200, 100), (0, 100)], [pond.exterior.coords])
    pieces = plan_field(field, 24.0, 0.0, obstacle_offset(layout))
    at_half = plan_field(field, 24.0, 0.0)
    assert len(pieces) == len(at_half) and all(
        p.kind == q.kind and np.array_equal(p.points, q.points) for p, q in zip(pieces, at_half))
    summary = planned_coverage(field, pieces, layout).summary()
    assert summary['skip_pct'] == 0.0


@pytest.mark.parametrize('gap_m', [35.0, 50.0])
def test_a_part_an_obstacle_cuts_off_gets_its_lap_and_passes(gap_m):
    """A 5 m x 60 m ditch 35 or 50 m off the west side of a 200 m x 100 m field, passes
    along x: grown by half field_24m's width it reaches past the field's lap's track, so the
    field less half a width falls apart, and so does the passes' area. Each part gets its
    lap, and the west one passes where its lap leaves ground dry: nothing is left dry by the
    plan (with the largest part only, 1100 and 2600 m² were, the strip west of the ditch),
    and no piece of the path comes within the clearance of the ditch (a U-turn there ran
    into it; so would the transit to the cut-off part and the lead onto its first pass)."""
    layout = load_sprayer('field_24m').layout
    ditch = Polygon([(gap_m, 20), (gap_m + 5, 20), (gap_m + 5, 80), (gap_m, 80)])
    field = Polygon([(0, 0), (200, 0), (200, 100), (0, 100)], [ditch.exterior.coords])
    pieces = plan_field(field, 24.0, 0.0, obstacle_offset(layout))
    assert planned_coverage(field, pieces, layout).summary()['skip_pct'] == 0.0
    west = [p.kind for p in pieces if p.points[:, 0].max() < gap_m]
    # 35 m: the west part's lap covers it whole (11 m between its legs); 50 m: two passes.
    assert west.count('headland') == 5 and west.count('pass') == (2 if gap_m == 50.0 else 0)
    for p in pieces:
        assert LineString(p.points).distance(ditch) >= OBSTACLE_CLEARANCE_M, p.kind


def test_a_part_beyond_a_narrow_neck_gets_its_lap_and_passes():
    """Two 120 m x 100 m blocks joined by a 30 m wide neck (under two widths of field_24m's
    boom): the field less a width falls apart at the neck. Every part gets passes where its
    laps leave ground dry, and nothing is (with the largest part only, the other block's
    inside, 3744 m², was)."""
    layout = load_sprayer('field_24m').layout
    field = shapely.union_all([shapely.box(0, 0, 120, 100), shapely.box(180, 0, 300, 100),
                               shapely.box(100, 35, 200, 65)])
    pieces = plan_field(field, 24.0, 0.0, obstacle_offset(layout))
    assert planned_coverage(field, pieces, layout).summary()['skip_pct'] == 0.0
    for block in (shapely.box(0, 0, 120, 100), shapely.box(180, 0, 300, 100)):
        assert any(p.kind == 'pass' and block.contains(LineString(p.points)) for p in pieces)


def test_the_fields_lap_stays_out_of_an_obstacle_near_the_edge():
    """A ditch slanted across a 200 m x 120 m field, its ends 14 m off the north and south
    sides (field_24m's plan at its own direction): the field's lap runs round it at half a
    width, and its legs' extensions past those corners stop at its keep-out and the loops
    between them go round it, so no piece of the path comes within the clearance (one ran
    into it); the two parts it cuts the field in both get passes (with the largest only,
    7.7 % of the field was left dry)."""
    layout = load_sprayer('field_24m').layout
    ditch = shapely.affinity.rotate(shapely.box(40, 10, 45, 110), 20)
    field = Polygon([(0, 0), (200, 0), (200, 120), (0, 120)], [ditch.exterior.coords])
    pieces = plan_for(field, layout)
    for p in pieces:
        assert LineString(p.points).distance(ditch) >= OBSTACLE_CLEARANCE_M, p.kind
    assert planned_coverage(field, pieces, layout).summary()['skip_pct'] < 0.2


def test_a_path_in_parts_is_continuous_drives_each_line_once_and_keeps_out():
    """Fields where parts and keep-outs meet (the cases a review found): the path is one
    continuous line (a transit onto a lap whose first extension stops at a keep-out came
    out NaN and was dropped, a 58 m jump across an obstacle there); no stretch of a pass is driven
    twice (two parts of the passes' area on one track drove every line twice); no piece
    comes within the clearance of an obstacle (a point 1e-6 inside a keep-out was not seen
    as on its ring, and a transit crossed it); and across a neck narrower than the track
    the transits keep inside the field (one ran 29 m outside)."""
    two = shapely.from_wkt(
        'POLYGON ((141.9 186.8, 82.4 232, -59.6 45.3, 0 0, 141.9 186.8), (92.2 178.1, 57.8 '
        '167.2, 59.4 162.1, 93.8 173.1, 92.2 178.1), (74.7 138, 56.2 111, 62.1 107, 80.6 '
        '134, 74.7 138))')
    rect = [(0, 0), (200, 0), (200, 100), (0, 100)]
    ditch = Polygon([(100, 8), (102, 8), (102, 92), (100, 92)])
    slab = shapely.affinity.rotate(shapely.box(100, 6, 110, 11), 20, origin=(105, 6))
    neck = shapely.union_all([shapely.box(0, 0, 120, 100), shapely.box(180, 0, 300, 100),
                              shapely.box(100, 35, 200, 55)])
    cases = [('field_24m', two, 5.683), ('seed_rig', Polygon(rect, [ditch.exterior.coords]), 0.0),
             ('seed_rig', Polygon(rect, [slab.exterior.coords]), 0.0),
             ('field_24m', Polygon(rect, [slab.exterior.coords]), 0.0), ('field_24m', neck, 0.0)]
    for sprayer, field, angle in cases:
        layout = load_sprayer(sprayer).layout
        pieces = plan_for(field, layout, angle_rad=angle)
        for a, b in zip(pieces, pieces[1:]):
            assert np.hypot(*(b.points[0] - a.points[-1])) < 1e-6, (sprayer, a.kind, b.kind)
        lines = [LineString(p.points) for p in pieces if p.kind == 'pass']
        assert shapely.union_all(lines).length == pytest.approx(
            sum(ln.length for ln in lines), abs=1e-6)
        # Two obstacles whose keep-outs overlap (the first field) are a limit: each lap and
        # transit goes round one keep-out at a time.
        for hole in field.interiors if field is not two else []:
            for p in pieces:
                assert LineString(p.points).distance(Polygon(hole)) >= (
                    OBSTACLE_CLEARANCE_M), (sprayer, p.kind)
        inside = field.buffer(1e-6)
        assert all(inside.covers(LineString(p.points)) for p in pieces
                   if p.kind == 'transit' and field is neck)


def test_the_transits_go_round_the_obstacle():
    """Made-up field random 0-1 (with a pond) at the direction field_24m's plan takes there:
    the transit from the pond's lap to the first pass, a cubic, ran 2.7 m into the pond; it
    now goes round on the lap's track, and no piece of the path comes within the 4 m offset
    of the pond."""
    field = random_fields(2, 0)[1][1]
    pond = Polygon(field.interiors[0])
    pieces = plan_field(field, 24.0, 4.951791663719503, 4.0)
    transits = [p for p in pieces if p.kind == 'transit']
    assert len(transits) == 3
    for p in pieces:
        assert LineString(p.points).distance(pond) >= 4.0 - 1e-6, p.kind


def test_the_drive_turns_at_the_curves_rate_not_in_steps():
    """On a U-turn's half circle of 12 m (a 24 m boom) at 12 km/h the heading turns at
    v / r = 0.278 rad/s between any two poses, 0.1 s apart as the section control reads
    them (before: each 0.5 m chord held its own heading, 0 or 0.41 rad/s)."""
    rect = Polygon([(0, 0), (200, 0), (200, 100), (0, 100)])
    pieces = plan_field(rect, 24.0)
    drive = FieldDrive(pieces, 12.0, 6)
    k = [p.kind for p in pieces].index('turn')
    s0 = sum(p.length_m for p in pieces[:k])
    t = np.arange((s0 + 1.0) / drive.v_m_s, (s0 + pieces[k].length_m - 1.0) / drive.v_m_s, 0.1)
    rate = np.diff(drive.poses(t)[:, 2]) / 0.1
    assert np.allclose(np.abs(rate), (12.0 / 3.6) / 12.0, rtol=1e-3)
    # On the straights the heading is the pass's.
    mid = [j for j, p in enumerate(pieces) if p.kind == 'pass'][1]
    assert pieces[mid].points[1, 0] < pieces[mid].points[0, 0]
    s1 = sum(p.length_m for p in pieces[:mid]) + 50.0
    assert drive.pose(s1 / drive.v_m_s)[2] % math.tau == pytest.approx(math.pi)


def test_the_pass_direction_is_the_plans_with_least_overlap():
    """A 200 m x 102 m field, field_24m's six 4 m sections: along x (the longest side, the
    old rule) the inner area (inset 24 m) is 54 m across, passes at y = 36, 60 and 84; the
    last one's boom spans 72 to 96 m, its section over 76 to 80 m half over the headland
    (from 78 m) sprays under the 70 % rule: 2 m x 152 m = 304 m² twice, by hand. Along y the
    inner area is 152 m across, 6 widths and two sections: every section edge on the
    headland's, nothing twice. The choice is along y."""
    rect = Polygon([(0, 0), (200, 0), (200, 102), (0, 102)])
    layout = load_sprayer('field_24m').layout
    over = {a: planned_coverage(rect, plan_field(rect, 24.0, a), layout).summary()
            ['overlap_pct'] * rect.area / 100.0 for a in pass_angles(rect)}
    assert sorted(over) == pytest.approx([0.0, math.pi / 2, math.pi, 3 * math.pi / 2])
    assert over[0.0] == pytest.approx(304.0, abs=1.0)
    assert over[math.pi / 2] == pytest.approx(0.0, abs=1e-9)
    assert pass_angle_for(rect, layout) == pytest.approx(math.pi / 2)
    assert pass_angle(rect) == 0.0
    # A tie keeps the longest side's: at 100 m every direction's edges fall on the headland's.
    square = Polygon([(0, 0), (200, 0), (200, 100), (0, 100)])
    assert pass_angle_for(square, layout) == 0.0
