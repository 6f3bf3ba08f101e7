"""The guidance line: the vehicle's poses ahead on a planned path from its projection onto
it, against the analytic ones on a straight and a half circle; off the path the section
control reads the arc of its turn rate as without one; the field run with and without it."""

import math

import numpy as np
import pytest
from shapely.geometry import Polygon

from sprayer_control.rate.coverage import CoverageMap
from sprayer_control.rate.guidance import GuidancePath
from sprayer_control.rate.section_control import SectionControl
from sprayer_sim.loops.field_run import (guide, section_coverage, SECTION_PERIOD_S,
                                         section_step, spray_latencies_s)
from sprayer_sim.loops.rate_loop import pass_instants
from sprayer_sim.plants.sprayer import load_sprayer
from sprayer_sim.scenarios.field_plan import FieldDrive, plan_for
from sprayer_sim.scenarios.schedule import to_ns

L, R = 30.0, 12.0            # the straight [m], the half circle's radius [m]
CHORD = 0.5                  # the half circle's chords [m]
V = 12.0 / 3.6               # [m/s]


def _path(r=R):
    """A straight east to (L, R - r), then a half circle of radius ``r`` to the left round
    (L, R), drawn by chords of about CHORD (``r`` R: from (0, 0))."""
    n = int(math.ceil(math.pi * r / CHORD))
    phi = np.linspace(0.0, math.pi, n + 1)
    arc = np.column_stack((L + r * np.sin(phi), R - r * np.cos(phi)))
    return np.vstack(([0.0, R - r], arc)), math.pi / n


def _analytic(s):
    """(x, y, heading) at ``s`` along the straight and the half circle (array) [m]."""
    phi = np.clip((s - L) / R, 0.0, None)
    on_arc = s > L
    x = np.where(on_arc, L + R * np.sin(phi), s)
    y = np.where(on_arc, R - R * np.cos(phi), 0.0)
    return x, y, np.where(on_arc, phi, 0.0)


def test_the_poses_ahead_from_a_projection_are_the_analytic_ones():
    """From a vehicle 0.2 m left of the straight 4 m before the half circle, heading 3 deg
    off it, the poses 0 to 6 s ahead at 12 km/h (into the half circle, 16 m of it) lie
    0.2 m left of the path (the circle of radius R - 0.2 m on the turn) within the chords'
    sagitta and length error (2.6 mm and 1 mm here: 3 mm), their heading within a quarter
    of a chord's turn (the ramp across the straight's end) of its tangent; the arc of the
    turn rate read on the straight (0) puts them metres off."""
    pts, dphi = _path()
    g = GuidancePath(pts, tolerance_m=0.5)
    taus = np.linspace(0.0, 6.0, 61)
    f = g.future(L - 4.0, 0.2, math.radians(3.0), V)
    x, y, h = f(taus)
    ax, ay, ah = _analytic(L - 4.0 + V * taus)
    ax, ay = ax - 0.2 * np.sin(ah), ay + 0.2 * np.cos(ah)
    assert np.max(np.hypot(x - ax, y - ay)) < 3e-3
    assert np.max(np.abs(h - ah)) < dphi / 4.0 + 1e-3
    # Straight on, as the arc of a turn rate of 0: 16 m into the circle, metres off.
    assert np.hypot(L - 4.0 + V * 6.0 - ax[-1], ay[-1]) > 5.0


def test_off_the_path_or_heading_another_way_there_is_no_future():
    pts, _ = _path()
    g = GuidancePath(pts, tolerance_m=0.5)
    assert g.future(10.0, 0.6, 0.0, V) is None          # 0.6 m off, beyond 0.5 m
    assert g.future(10.0, 0.0, math.pi, V) is None      # on it, driving the other way
    assert g.project(10.0, -0.4, 0.0) == pytest.approx(10.0)


def test_the_projection_goes_on_along_the_piece_it_was_on():
    """A straight of 0.5 m chords crossed at 20 deg by another straight of the path: driven
    in steps of 0.33 m (12 km/h, 0.1 s) the projection is the distance driven, through the
    chords' ends (an end within the tolerance is not the nearest point) and through the
    crossing (the other straight is as near there, further along the path)."""
    a = np.column_stack((np.arange(0.0, 40.01, 0.5), np.zeros(81)))
    c, s = math.cos(math.radians(20.0)), math.sin(math.radians(20.0))
    # On from (40, 0) round a loop and back across the first straight at x = 20.
    back = np.array([[40.0, 10.0], [20.0 + 10.0 * c, 10.0 * s], [20.0 - 10.0 * c, -10.0 * s]])
    g = GuidancePath(np.vstack((a, back)), tolerance_m=0.5)
    for x in np.arange(0.1, 39.0, V * 0.1):
        assert g.project(x, 0.0, 0.0) == pytest.approx(x)


def _core(field):
    from sprayer_control.rate.sections import BoomLayout
    layout = BoomLayout((4, 3, 3, 4), 0.5)
    coverage = CoverageMap.for_boundary(field, 0.25, layout.width_m)
    return SectionControl(layout, coverage, 70.0, 0.3, 0.3, 0.1)


def test_off_the_path_the_section_control_reads_the_arc_as_without_one():
    """A core with a guidance line the vehicle is not on (1 m outside) commands what a core
    without one commands at every step of a U-turn into ground sprayed before; on it the
    strip ahead is read on the path."""
    pts, _ = _path()
    field = Polygon([(-10, -30), (60, -30), (60, 40), (-10, 40)])
    cores = {name: _core(field) for name in ('none', 'off', 'on')}
    cores['off'].guidance = GuidancePath(_path(R + 1.0)[0], tolerance_m=0.5)
    cores['on'].guidance = GuidancePath(pts, tolerance_m=0.5)
    g = GuidancePath(pts)
    for k in range(int(g.length_m / (V * 0.1))):
        x, y, h = (float(v[0]) for v in g.poses([k * V * 0.1]))
        states = {n: c.step(k * 0.1, x, y, h, V) for n, c in cores.items()}
        assert states['off'] == states['none']
        assert cores['off'].future is None and cores['on'].future is not None
    assert np.array_equal(cores['off'].coverage.counts, cores['none'].coverage.counts)


#: A field with a pond turned by about 10 degrees to the passes (tests/test_field_cover.py).
POND = Polygon([(0, 0), (120, 0), (120, 90), (0, 90)],
               [[(50, 40), (62, 38), (64, 50), (52, 52)]])


def test_the_field_run_reads_the_strips_ahead_on_the_drives_path():
    """field_24m on the pond field: with the drive's path as the guidance line every step
    reads its strips on it (the poses ahead are the drive's own), and the coverage differs
    from the one without, which reads the arc of the turn rate; without, none does."""
    spec = load_sprayer('field_24m')
    layout = spec.layout
    drive = FieldDrive(plan_for(POND, layout), 12.0, layout.count)
    runs = {}
    for guidance in (True, False):
        coverage = CoverageMap.for_boundary(POND, 0.5, layout.width_m)
        core = SectionControl(layout, coverage, 70.0,
                              *spray_latencies_s(spec, 200.0, 12.0), SECTION_PERIOD_S)
        guide(core, drive, guidance)
        taus = np.array([0.0, 0.5, 1.0])
        # The run's section instants (section_coverage's).
        n = int(pass_instants(spec, drive) * to_ns(spec.sample_time_s)
                // to_ns(SECTION_PERIOD_S))
        for k in range(1, n + 1):
            t = k * to_ns(SECTION_PERIOD_S) * 1e-9
            section_step(core, drive, t, 'auto')
            if guidance:
                x, y, _ = core.future(taus)
                ref = drive.poses(t + taus)
                assert np.max(np.hypot(x - ref[:, 0], y - ref[:, 1])) < 1e-6, t
            else:
                assert core.future is None
        runs[guidance] = coverage
    assert np.array_equal(runs[False].counts,
                          section_coverage(POND, spec, 'auto', guidance=False).counts)
    assert np.array_equal(runs[True].counts, section_coverage(POND, spec, 'auto').counts)
    assert not np.array_equal(runs[True].counts, runs[False].counts)


def test_the_switches_ahead_are_read_on_the_path():
    """Before a half circle that runs out of the field (its boundary 6 m past the straight's
    end, the circle reaching 12 m past it): the switches planned from a pose on the straight
    along the guidance line are the commands then issued on the way round; without the line
    (straight on, as the turn rate on the straight reads) the plan does not see them."""
    pts, _ = _path()
    field = Polygon([(-10, -10), (L + 6.0, -10), (L + 6.0, 40), (-10, 40)])
    plans, issued = {}, {}
    g = GuidancePath(pts)
    k0, n = int((L - 3.0) / (V * 0.1)), 60
    for guided in (True, False):
        core = _core(field)
        if guided:
            core.guidance = GuidancePath(pts)
        before, changes = None, []
        for k in range(k0 + n + 1):
            x, y, h = (float(v[0]) for v in g.poses([k * V * 0.1]))
            states = core.step(k * 0.1, x, y, h, V)
            if k == k0:
                plans[guided] = core.plan(k * 0.1, x, y, h, V, n * 0.1)
            elif k > k0 and states != before:
                changes.append((pytest.approx(k * 0.1), states))
            before = states
        issued[guided] = changes
    assert issued[True] and not all(issued[True][0][1])     # a section closes in the turn
    assert plans[True].switches == issued[True]
    assert plans[False].switches != issued[False]


def test_a_cross_track_offset_is_kept_along_the_path():
    """0.3 m right of a 30 m line the poses ahead stay 0.3 m right of it (they were put on
    the line, the strips ahead up to the tolerance sideways of the nozzles), held at its
    end, where the vehicle stops."""
    g = GuidancePath([(0.0, 0.0), (30.0, 0.0)])
    x, y, h = g.future(20.0, -0.3, 0.0, 3.0)(np.array([0.0, 1.0, 2.0, 5.0]))
    np.testing.assert_allclose(x, [20.0, 23.0, 26.0, 30.0])
    np.testing.assert_allclose(y, -0.3)
    np.testing.assert_allclose(h, 0.0)


def test_the_windowed_projection_is_the_whole_paths():
    """Poses along the demo field's plan for field_24m (passes, turns, headland laps, the
    point row and the obstacle's detour), each near the drive's pose a step on (up to 0.7 m
    sideways, beyond the tolerance at times; the heading up to 60 deg off, beyond 45 deg at
    times) and now and then at a random time (a jump): the projection searched in a window
    round the last one is the whole path's every time, None included."""
    from sprayer_sim.demos.field_run import load_field
    spec = load_sprayer('field_24m')
    drive = FieldDrive(plan_for(load_field('demo')[0], spec.layout), 12.0,
                       spec.layout.count)
    window = GuidancePath(drive.path_xy)
    whole = GuidancePath(drive.path_xy, window_m=math.inf)
    rng = np.random.default_rng(7)
    t, got, ref = 0.0, [], []
    for _ in range(3000):
        t = rng.uniform(0.0, drive.duration_s) if rng.random() < 0.01 else t + 0.3
        x, y, h = drive.pose(t)
        off = rng.uniform(-0.7, 0.7)
        x, y = x - off * math.sin(h), y + off * math.cos(h)
        h += math.radians(rng.uniform(-60.0, 60.0) if rng.random() < 0.1
                          else rng.normal(0.0, 5.0))
        got.append(window.project(x, y, h))
        ref.append(whole.project(x, y, h))
    assert got == ref
    on = sum(s is not None for s in ref)
    assert 2000 < on < 3000


def test_with_no_last_projection_the_nearest_then_the_first_along_the_path():
    """Two stretches of a path 0.5 m apart, both driven east (a loop between them): with no
    last projection a pose midway between them projects onto the first along the path, one
    nearer the second onto the second; from a projection on the second, the midway pose
    stays on it."""
    loop = [(0.0, 0.0), (40.0, 0.0), (40.0, 10.0), (-10.0, 10.0), (-10.0, 0.5), (40.0, 0.5)]
    second = 40.0 + 10.0 + 50.0 + 9.5 + 10.0       # (0, 0.5) along the path [m]
    for window_m in (math.inf, 10.0):
        assert GuidancePath(loop, window_m=window_m).project(20.0, 0.25, 0.0) == 20.0
        g = GuidancePath(loop, window_m=window_m)
        assert g.project(20.0, 0.3, 0.0) == pytest.approx(second + 20.0)
        assert g.project(20.5, 0.25, 0.0) == pytest.approx(second + 20.5)


def _east(x0, x1, y, step=1.0):
    return [(x, y) for x in np.arange(x0, x1 + 1e-9, step)]


def test_a_window_answer_that_may_not_be_the_whole_paths_is_not_taken():
    """Two jumps whose nearest projection in the window is not the whole path's: (1) from
    the end of a path of 1 m chords north to a pose on a long pass left 50 m back along the
    path, while the path further on (outside the window) comes by it 45.6 m on; (2) from a
    second leg to a bend at the end of the first leg: the bend's chord, the window's first,
    is near the pose, and the first leg's last straight chord, just outside the window, is
    nearer it. Both answers are the whole
    path's."""
    north = [(100.0, y) for y in np.arange(1.0, 10.01, 1.0)]
    west = [(x, 10.0) for x in np.arange(99.0, 87.99, -1.0)]
    path = [(0.0, 0.0), (100.0, 0.0)] + north + west + [(58.0, 0.4), (70.0, 0.4)]
    ahead = 110.0 + 12.0 + math.hypot(30.0, 9.6) + 2.0       # (60, 0.4) along it [m]
    for window_m in (10.0, math.inf):
        g = GuidancePath(path, window_m=window_m)
        assert g.project(100.0, 9.9, math.pi / 2.0) == pytest.approx(109.9)
        assert g.project(60.0, 0.2, 0.0) == pytest.approx(ahead)
    path = _east(0.0, 9.5, 0.0, 0.5) + [(10.0, 0.5)] + _east(0.0, 40.0, 1.0, 5.0)
    for window_m in (10.0, math.inf):
        g = GuidancePath(path, window_m=window_m)
        assert g.project(1.0, 1.0, 0.0) == pytest.approx(9.5 + math.hypot(0.5, 0.5)
                                                         + math.hypot(10.0, 0.5) + 1.0)
        assert g.project(9.45, 0.1, math.radians(20.0)) == pytest.approx(9.45)
