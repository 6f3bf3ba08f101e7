"""Made-up fields no test has seen (sprayer_sim/scenarios/random_fields.py), the triangles'
floor of 4 m sections (field_cover.triangle_floor_m2) by hand, and the goal's verdict."""

import math

import pytest
from shapely.geometry import Polygon

from sprayer_sim.demos.field_cover import field_goal, meets_goal, triangle_floor_m2
from sprayer_sim.demos.field_cover import main as field_cover_main
from sprayer_sim.plants.sprayer import load_sprayer
from sprayer_sim.scenarios.field_plan import plan_field
from sprayer_sim.scenarios.random_fields import POND_CLEARANCE_M, random_field, random_fields


def test_the_random_fields_are_seeded_irregular_and_every_second_has_a_pond():
    fields = random_fields(4, seed=3)
    again = random_fields(3, seed=3)
    for (name, f), (name2, g) in zip(fields, again):
        # A field does not change with how many are drawn.
        assert name == name2 and f.equals(g)
    assert not random_fields(1, seed=4)[0][1].equals(fields[0][1])
    for k, (name, f) in enumerate(fields):
        assert f.is_valid and 2e4 <= f.area <= 3e4 + 1e-6
        assert 5 <= len(f.exterior.coords) - 1 <= 8
        assert len(f.interiors) == k % 2 and name.endswith('(pond)') == (k % 2 == 1)
        for hole in f.interiors:
            pond = Polygon(hole)
            assert 100.0 <= pond.area <= 1300.0
            assert f.exterior.distance(pond) >= POND_CLEARANCE_M - 1e-6
        # The plan runs on it, passes and all.
        assert any(p.kind == 'pass' for p in plan_field(f, 24.0))


def test_a_narrow_boundary_is_drawn_again_until_the_pond_has_room():
    """Some boundaries of the default area leave no room for a pond 50 m off them (seed 1
    k = 1 of the CLI's --random): the field is drawn again, and every seed gives one."""
    for seed in range(200):
        f = random_field(seed, pond=True)
        assert f.is_valid and len(f.interiors) == 1
        assert f.exterior.distance(Polygon(f.interiors[0])) >= POND_CLEARANCE_M - 1e-6
    assert random_fields(2, seed=1)[1][1].interiors


def test_a_field_too_small_for_a_pond_is_refused():
    with pytest.raises(ValueError, match='no room for a pond'):
        random_field(0, area_ha=(0.5, 0.6), pond=True)


def test_the_triangles_floor_by_hand():
    """24 m boom, 4 m sections, passes along x. A 200 m by 100 m rectangle: the inner
    area (inset by 24 m) is 152 m by 52 m; its south side is the first pass's (none
    crosses it), its west and east sides square to the passes (no triangle), its north side
    152 m along them: 152 · 4 / 8 = 76 m². A 20 m square pond's lap grown by 24 m is 68 m
    square: two sides along the passes, 2 · 68 · 4 / 8 = 68 m². A trapezoid with its east
    side slanted (2x + y = 400): inset by 24 m that side runs from (161.167, 24) to
    (135.167, 76), 26 m along the passes (L |cos θ|), and the north side from x = 24 to
    135.167: (26 + 111.167) · 4 / 8 = 68.583 m²."""
    rect = Polygon([(0, 0), (200, 0), (200, 100), (0, 100)])
    assert triangle_floor_m2(rect, 24.0, 4.0, 0.0) == pytest.approx(76.0, abs=1e-6)
    # Passes along y, the first one on the direction's right: against the inner area's east
    # side; its west side is 52 m along them, its north and south sides square: 26 m².
    assert triangle_floor_m2(rect, 24.0, 4.0, math.pi / 2) == pytest.approx(26.0, abs=1e-6)
    # The other way round the first pass lies against the west side.
    assert triangle_floor_m2(rect, 24.0, 4.0, 3 * math.pi / 2) == pytest.approx(26.0, abs=1e-6)
    pond = Polygon(rect.exterior, [[(90, 40), (110, 40), (110, 60), (90, 60)]])
    assert triangle_floor_m2(pond, 24.0, 4.0, 0.0) == pytest.approx(144.0, abs=1e-6)
    trapezoid = Polygon([(0, 0), (200, 0), (150, 100), (0, 100)])
    assert triangle_floor_m2(trapezoid, 24.0, 4.0) == pytest.approx(
        (26.0 + 135.167 - 24.0) * 4.0 / 8.0, abs=1e-3)
    # Half the sections' width, half the floor.
    assert triangle_floor_m2(trapezoid, 24.0, 2.0) == pytest.approx(
        triangle_floor_m2(trapezoid, 24.0, 4.0) / 2.0)


def test_the_triangles_floor_of_a_field_whose_inner_area_falls_apart():
    """Two 100 m squares joined by a 30 m neck: inset by 24 m the neck is gone and the
    inner area is two 52 m squares. The first pass's side is the west square's south side;
    the west square's north side and the east one's south and north sides are 52 m along
    the passes: 3 · 52 · 4 / 8 = 78 m²."""
    dumbbell = Polygon([(0, 0), (100, 0), (100, 35), (150, 35), (150, 0), (250, 0), (250, 100),
                        (150, 100), (150, 65), (100, 65), (100, 100), (0, 100)])
    assert triangle_floor_m2(dumbbell, 24.0, 4.0, 0.0) == pytest.approx(78.0, abs=1e-6)


def test_the_goals_verdict():
    assert meets_goal(2.0, 0.5, 5.0)
    assert not meets_goal(2.01, 0.1, 50.0)
    assert not meets_goal(1.0, 0.51, 50.0)
    # 60 % less than the manual overlap at least.
    assert meets_goal(1.0, 0.1, 2.5) and not meets_goal(1.0, 0.1, 2.49)
    small = Polygon([(0, 0), (50, 0), (62, 30), (0, 30)])
    r = field_goal(small, load_sprayer('seed_rig'))
    assert r['area_ha'] == pytest.approx(small.area / 1e4) and not r['pond']
    assert r['less_pct'] == pytest.approx(100.0 * (1.0 - r['overlap_pct']
                                                   / r['manual_overlap_pct']))
    assert r['meets'] == meets_goal(r['overlap_pct'], r['skip_pct'], r['manual_overlap_pct'])
    assert sum(v['skip_pct'] for v in r['by_place'].values()) == pytest.approx(r['skip_pct'])


def test_the_ideal_without_its_two_parts_is_the_automatic_sections(capsys):
    """``field_goal``'s ideal decided every 0.1 s (the run's section period) without the
    foresight is the automatic sections themselves: the same overlap; its skip no more
    (the ideal drives the plan to its end, the run to its last rate instant). A step that
    is not > 0 is refused by the command, and so are the ideal's flags without --ideal and
    --no-guidance with the ideal's foresight, which it does not read."""
    small = Polygon([(0, 0), (50, 0), (62, 30), (0, 30)])
    r = field_goal(small, load_sprayer('seed_rig'), ideal=True, ideal_step_s=0.1,
                   foresight=False)
    assert r['ideal_overlap_pct'] == pytest.approx(r['overlap_pct'], abs=1e-12)
    assert 0.0 < r['ideal_skip_pct'] <= r['skip_pct']
    assert field_cover_main(['--random', '1', '--ideal', '--ideal-step-s', '0']) == 2
    assert '--ideal-step-s must be > 0' in capsys.readouterr().err
    for flags in (['--ideal-step-s', '0.1'], ['--no-foresight']):
        assert field_cover_main(['--random', '1'] + flags) == 2
        assert 'they need --ideal' in capsys.readouterr().err
    assert field_cover_main(['--random', '1', '--no-guidance', '--ideal']) == 2
    assert '--no-guidance with --ideal needs --no-foresight' in capsys.readouterr().err
