"""Where the plan leaves overlap and skip to the sections: the master switch off on the
corner loops and the detours, the passes on until the whole boom has left the inner area,
the last pass at its width, the acute corners reached, the passes through an obstacle's lap,
and the sections back on at the first pass's start."""

import math

import numpy as np
import pytest
from shapely.geometry import Polygon

from sprayer_sim.demos.field_cover import breakdown, places
from sprayer_sim.loops.field_run import ideal_coverage, section_coverage
from sprayer_sim.scenarios.field_plan import MASTER_OFF_KINDS, pass_strips, plan_field

#: A small field with a point row: the east side slanted to the passes along x.
SMALL = Polygon([(0, 0), (50, 0), (62, 30), (0, 30)])
#: A field with a pond turned by about 10 degrees to the passes.
POND = Polygon([(0, 0), (120, 0), (120, 90), (0, 90)],
               [[(50, 40), (62, 38), (64, 50), (52, 52)]])
STRAIGHTS = ('headland', 'pass', 'extension')


def test_the_master_switch_is_off_where_the_straights_already_cover_the_ground():
    """The corner loops, the detours round the pond and the transits are master-off, and
    they need not spray: the boom's strips along the straights alone (headland legs, passes
    and their extensions) cover the field but for slivers (under 0.05 % of it)."""
    pieces = plan_field(POND, 10.0)
    kinds = {p.kind for p in pieces}
    assert {'corner', 'detour', 'transit', 'turn'} <= kinds
    for p in pieces:
        assert p.master == (p.kind not in MASTER_OFF_KINDS)
        assert p.master != (p.kind in ('corner', 'detour', 'transit'))
    uncovered = POND.difference(pass_strips(pieces, 10.0, STRAIGHTS)).area
    assert uncovered < 5e-4 * POND.area


def test_each_pass_runs_on_until_its_whole_boom_has_left_the_inner_area():
    """At the point row the inner area's east edge (the side inset by 7 m) runs at
    x = 42.46 + 0.4 y, by hand: a pass along y whose boom spans y ± 3.5 m leaves it only
    when its upper side does, 1.4 m after its centre; the strips of the passes and their
    extensions cover the whole inner area (before: a triangle 3.5 m by 1.4 m at each pass
    the U-turn came into from the earlier end)."""
    pieces = plan_field(SMALL, 7.0)
    inner = SMALL.buffer(-7.0, join_style='mitre')
    left = inner.difference(pass_strips(pieces, 7.0, ('pass', 'extension'))).area
    assert left < 1e-4 * inner.area
    ends = []
    for j, p in enumerate(pieces[:-1]):
        if p.kind == 'pass' and p.points[-1, 0] > p.points[0, 0]:
            y = p.points[0, 1]
            assert p.points[-1, 0] == pytest.approx(42.46 + 0.4 * y, abs=0.01)
            after = pieces[j + 1]
            assert after.kind == 'extension'
            ends.append((y, after.points[-1, 0]))
    # From the longest side (the north one) down: y = 19.5 west, 12.5 east, 5.5 west.
    assert [y for y, _ in ends] == [12.5]
    y, x = ends[0]
    assert x == pytest.approx(42.46 + 0.4 * (y + 3.5), abs=0.15)


def test_the_last_pass_keeps_its_width_from_the_one_before():
    """An inner area 26 m across for a 12 m boom (100 m x 50 m, inset 12 m): passes at
    y = 18, 30 and 42, the last one's outer side over the headland (sprayed already, where
    its sections close); moved in to y = 32 it would overlap the pass before by 10 m, two
    and a half of its sections' widths."""
    rect = Polygon([(0, 0), (100, 0), (100, 50), (0, 50)])
    pieces = plan_field(rect, 12.0)
    first = max(j for j, p in enumerate(pieces) if p.kind == 'transit')
    ys = sorted({round(float(p.points[0, 1]), 6) for p in pieces[first + 1:]
                 if p.kind in ('pass', 'extension')})
    assert ys == [18.0, 30.0, 42.0]


def test_a_leg_reaches_the_tip_of_an_acute_corner():
    """The field's north-east corner is acute (68.2 degrees, between the slanted east side
    and the north one): a leg of the headland lap, its boom 3.5 m either side of the track
    (the boundary inset 3.5 m), reaches the corner's tip 3.5 / tan(68.2 / 2) = 5.17 m past
    the track's corner; at the right angles and the obtuse corner, half the width."""
    pieces = plan_field(SMALL, 7.0)
    lap = pieces[:[p.kind for p in pieces].index('transit')]
    theta = math.atan2(30.0, 12.0)
    reach = 3.5 / math.tan(theta / 2.0)
    assert reach == pytest.approx(5.17, abs=0.01)
    lengths = sorted(round(p.length_m, 2) for p in lap if p.kind == 'extension')
    assert lengths == [3.5] * 6 + [round(reach, 2)] * 2
    # The leg's boom line at the extension's end passes through the tip (62, 30).
    for p in lap:
        if p.kind == 'extension' and p.length_m > 4.0:
            end, u = p.points[-1], (p.points[-1] - p.points[0]) / p.length_m
            tip = np.array([62.0, 30.0])
            assert abs(float(np.dot(tip - end, u))) < 0.01 or \
                abs(float(np.dot(tip - p.points[0], u))) < 0.01


def test_the_first_pass_is_sprayed_from_its_start():
    """The ideal section control (the drive's own path, 0.02 s steps) on the small field:
    the first pass (after the transit, master-off) is sprayed from its first cell on, across
    the whole boom (before, each step looked ahead by the shorter latency once a section was
    commanded open and switched it off again while its open was pending: the first metre
    and a half unsprayed)."""
    pieces = plan_field(SMALL, 7.0)
    first = next(p for p in pieces if p.kind == 'pass')
    start = first.points[0]
    u = (first.points[-1] - start) / first.length_m
    cov = ideal_coverage(SMALL, 'seed_rig', 12.0, 200.0)
    # The first 3 m of the pass across the boom, every half cell (0.5 m cells).
    along, across = np.meshgrid(np.arange(0.25, 3.0, 0.25), np.arange(-3.25, 3.5, 0.25))
    px = start[0] + along * u[0] - across * u[1]
    py = start[1] + along * u[1] + across * u[0]
    assert cov.grid.resolution_m == 0.5
    assert cov.covered(px, py).all()


def test_the_ideal_on_a_field_with_a_turned_pond():
    """field_24m (24 m boom, six 4 m sections) on a 1.08 ha field with a pond turned to the
    passes: the ideal section control (0.05 s steps, ``overlap_pct`` 50) overlaps under
    1.2 % and skips under 0.3 % of the field (before: 1.88 % and 1.41 %, the corner loops
    round the pond and the detours sweeping ground the passes spray later, the passes cut
    24 m off the pond ending in triangles against its lap)."""
    s = ideal_coverage(POND, 'field_24m', 12.0, 200.0, overlap_pct=50.0,
                       step_s=0.05).summary()
    assert s['overlap_pct'] < 1.2
    assert s['skip_pct'] < 0.3


def test_the_places_of_the_breakdown_by_hand():
    """On the pond field for a 10 m boom: a cell 5 m in from the middle of the south side
    is headland along the passes, 15 m in pass ends, 45 m in between passes; 10 m from a
    corner a corner, 15 m off the pond the obstacle; and the places' shares sum to the
    totals."""
    cov = section_coverage(POND, 'seed_rig', 'auto')
    lab = places(POND, cov.grid, 10.0, 0.0)
    row = (lambda y: cov.grid.cells(np.array(0.0), np.array(y))[0])
    col = (lambda x: cov.grid.cells(np.array(x), np.array(0.0))[1])
    assert lab[row(5.2), col(30.2)] == 'headland, along'
    assert lab[row(15.2), col(30.2)] == 'pass ends, along'
    assert lab[row(45.2), col(30.2)] == 'between passes'
    assert lab[row(45.2), col(5.2)] == 'headland, square'
    assert lab[row(7.2), col(7.2)] == 'corners'
    assert lab[row(45.2), col(80.2)] == 'obstacle'
    out = breakdown(POND, cov, 7.0, 0.0)
    summary = cov.summary()
    assert out['overlap_pct'] == pytest.approx(summary['overlap_pct'], rel=1e-9)
    assert out['skip_pct'] == pytest.approx(summary['skip_pct'], rel=1e-9)
    for key in ('overlap_pct', 'skip_pct'):
        assert sum(v[key] for v in out['by_place'].values()) == pytest.approx(out[key])


def test_a_field_too_narrow_for_passes_and_a_pass_whose_centre_misses_the_inner_area():
    """A field 40 m across for a 24 m boom has no inner area: its headland lap alone covers
    it. On a field with an arm (the inner area narrower than the boom's reach at a concave
    corner) a pass whose centre line misses the inner area while its boom is over it is
    driven as extensions, and the U-turn after it turns along the pass (every point of the
    plan finite)."""
    narrow = Polygon([(0, 0), (100, 0), (100, 40), (0, 40)])
    pieces = plan_field(narrow, 24.0)
    assert {p.kind for p in pieces} <= {'headland', 'extension', 'corner'}
    assert narrow.difference(pass_strips(pieces, 24.0, STRAIGHTS)).area < 1e-6
    arm = Polygon([(68.72, 75.21), (-35.77, 58.07), (-81.16, 129.32), (-92.56, 79.83),
                   (50.50, -50.86)])
    pieces = plan_field(arm, 7.0)
    assert all(np.isfinite(p.points).all() for p in pieces)
    assert any(p.kind == 'turn' for p in pieces)


def test_the_first_pass_lies_against_the_longest_side():
    """A trapezoid 47 m across whose longest side (120 m) is its north one: the passes along
    it start against it, at y = 47 - 10 - 5 = 32, then 22 and 12 (the last over the south
    headland by 3 m); started from the south side they would end 3 m over the north lap,
    all along the longest side."""
    field = Polygon([(0, 0), (80, 0), (100, 47), (-20, 47)])
    pieces = plan_field(field, 10.0)
    first = max(j for j, p in enumerate(pieces) if p.kind == 'transit')
    ys = [round(float(p.points[0, 1]), 6) for p in pieces[first + 1:] if p.kind == 'pass']
    assert ys[0] == pytest.approx(32.0) and sorted(set(ys)) == pytest.approx([12.0, 22.0, 32.0])
