"""A whole field's path: one headland lap around the boundary and around each obstacle, then
parallel passes across the inner area (boustrophedon), with the turns between them; and the
vehicle driving it at a constant speed.

ROS-free, with shapely. Local metric frame, x east, y north [m]; heading from x
counter-clockwise [rad] (REP 103).

**The plan** (:func:`plan_field`, boom width w):

* *Headland laps*: the boundary's ring inset by w/2 (mitred corners) and each obstacle's ring
  grown by the obstacle's offset o (mitred; :func:`obstacle_offset`: the nearest section
  edge on the obstacle's side at least :data:`OBSTACLE_CLEARANCE_M` from the boom's centre,
  w/2 on a boom with none: the lap's sections over the obstacle whole, its band reaching
  o + w/2 out), each leg driven straight and run on past both its corners until its boom
  reaches the corner of the band it sprays (:func:`_reach`: w/2 at a right angle, further
  at an acute corner of the field); between legs a corner loop (a cubic Bézier curve from
  the end of one leg, tangent to both, its last w/2 straight onto the next leg).
* *Passes*: lines w apart along the direction of the boundary's longest side (or the one
  :func:`plan_for` chooses, :func:`pass_angle_for`: the side of the boundary or of an
  obstacle whose plan leaves the least overlap to the sections), the first
  w/2 inside the inner area (the boundary inset by w) on that side, flush with its lap, and
  the last one at its width too
  (its outer side over the headland). A pass runs wherever any part of its boom is over the
  inner area (:func:`_pass_reach`: at a point row on past the centre's crossing until its
  trailing side has left it); its centre keeps o off each obstacle, so it runs into the
  obstacle's lap and is cut there, going round the obstacle on that keep-out between its
  pieces (the obstacle grown by o, mitred: the lap's track).
* *Turns*: between passes a U-turn, straight on to the later of the two ends, a half circle
  of half the distance between the passes, back to the next pass's start.
* *Parts*: where the field less w/2 falls apart (an obstacle near the edge, a narrow neck)
  each part with ground the laps before leave dry gets its lap, and each block of the inner
  area (a part of it on a part of the track) the laps leave ground dry beside its passes
  (:func:`_blocks`), joined by transits inside the field (:func:`_part_transit`). The
  vehicle's centre stays out of every obstacle's keep-out: extensions stop at it, and
  loops, transits and U-turns that would cross it go round it on its track (one keep-out
  at a time: two that overlap are not).

From the boundary's lap to each obstacle's and from the last lap to the first pass the
vehicle *transits* (a cubic as at the corners, its last w/2 straight along the pass; round
an obstacle's keep-out on the lap's track where the cubic would run into it,
:func:`_transit`), across ground not sprayed yet. The master switch is off
(:data:`MASTER_OFF_KINDS`) on the transits, the corner loops and the detours, automatic
sections or not: the straights already cover what those sweep.

Every piece carries ``spray``: True on the headland legs, the passes and their straight
extensions, False on the turns, the corner loops, the detours and the transits: an operator
who switches the whole boom off at the turns only (``manual`` sections) sprays the corners'
and the point rows' extensions twice or outside; the automatic sections decide by
themselves (:class:`~sprayer_control.rate.section_control.SectionControl`).

:class:`FieldDrive` drives the path at a constant speed, turns included, and answers what a
:class:`~sprayer_sim.scenarios.field_pass.FieldPass` answers (pose, speed, the planned
schedule) for :func:`sprayer_sim.loops.rate_loop.drive_pass`.
"""

from dataclasses import dataclass
import functools
import heapq
import math
import os

import numpy as np
import shapely
from shapely import affinity
from shapely.geometry import LineString, Point
from shapely.ops import substring

from sprayer_control.rate.application import KMH_PER_MS
from sprayer_control.rate.coverage import CoverageMap
from sprayer_control.rate.section_control import OVERLAP_PCT, section_samples

#: The shipped demo field (made up): a GeoJSON Polygon in local metres with an obstacle.
DEMO_FIELD = os.path.join(os.path.dirname(__file__), 'fields', 'demo_field.geojson')
#: The demo field's prescription (made up): GeoJSON zones in local metres, rate_lha.
DEMO_PRESCRIPTION = os.path.join(os.path.dirname(__file__), 'fields',
                                 'demo_prescription.geojson')
#: Points along curves (turns, loops, detours) every this [m].
CURVE_STEP_M = 0.5
#: The precision grid of the strips' union (:func:`pass_strips`) [m].
UNION_GRID_M = 1e-3
#: A turn from one segment of the path to the next up to this is a curve's, which the
#: drive's heading turns on across (:meth:`FieldDrive.poses`); beyond, a corner [rad].
SMOOTH_TURN_RAD = math.pi / 4.0
#: The raster the pass directions are compared on (:func:`planned_coverage`) [m]: the field
#: run's.
PLANNED_RESOLUTION_M = 0.5
#: The pieces :func:`planned_coverage` sprays: the straights (the master switch is off on
#: the loops, the detours and the transits; a U-turn's boom is over the headland).
PLANNED_KINDS = ('headland', 'extension', 'pass')


#: The vehicle's centre keeps at least this off an obstacle's edge [m] (assumption: half of
#: a 3 m wide self-propelled sprayer, and 1.5 m to spare).
OBSTACLE_CLEARANCE_M = 3.0
#: A part of the field cut off from its own part (by an obstacle near the edge, a narrow
#: neck) gets its lap, and a part of the passes' area its passes, where the pieces before
#: leave more than this dry within half a width of it [m²]: less is the laps' own corner
#: cuts.
MIN_BLOCK_DRY_M2 = 1.0

#: Pieces on which the master switch is off whatever the sections would do: the transits
#: (across ground not sprayed yet), the laps' corner loops and the detours round an
#: obstacle (the legs' extensions and the passes already cover what they sweep; a loop's or a
#: detour's boom swings over ground the passes spray later, which no rule on the coverage
#: so far can know).
MASTER_OFF_KINDS = ('transit', 'corner', 'detour')


@dataclass(frozen=True)
class Piece:
    """A piece of the path: ``points`` (m, 2) [m] in driving order; ``spray``: the
    operator sprays along it; ``kind``: 'headland', 'pass', 'turn' (a U-turn between
    passes), 'corner' (a lap's corner loop), 'detour', 'extension' or 'transit' (from one
    lap to the next and to the first pass); the master switch is off on
    :data:`MASTER_OFF_KINDS`."""

    points: np.ndarray
    spray: bool
    kind: str

    @property
    def master(self):
        """False where the master switch is off (:data:`MASTER_OFF_KINDS`)."""
        return self.kind not in MASTER_OFF_KINDS

    @property
    def length_m(self):
        return float(np.sum(np.hypot(*np.diff(self.points, axis=0).T)))


def _line(a, b):
    return np.array([a, b], dtype=float)


def _bezier(a, ua, b, ub):
    """A cubic from ``a`` leaving along the unit vector ``ua`` to ``b`` arriving along
    ``ub``, points every about :data:`CURVE_STEP_M`."""
    a, b, ua, ub = (np.asarray(v, dtype=float) for v in (a, b, ua, ub))
    d = max(np.hypot(*(b - a)), 1.0)
    # Control points a third of the chord out: a loop no wider than the gap it closes.
    p1, p2 = a + d / 3.0 * ua, b - d / 3.0 * ub
    n = max(8, int(math.ceil(3.0 * d / CURVE_STEP_M)))
    s = np.linspace(0.0, 1.0, n + 1)[:, None]
    return ((1 - s) ** 3 * a + 3 * (1 - s) ** 2 * s * p1 + 3 * (1 - s) * s ** 2 * p2
            + s ** 3 * b)


def _half_circle(a, b, heading):
    """From ``a`` on heading ``heading`` [rad] round to ``b`` on the opposite heading (a
    and b level across the heading) [m]."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    centre = (a + b) / 2.0
    r = np.hypot(*(b - a)) / 2.0
    start = math.atan2(*(a - centre)[::-1])
    # Left or right: the side of b seen along the heading.
    side = math.copysign(1.0, math.cos(heading) * (b - a)[1] - math.sin(heading) * (b - a)[0])
    n = max(8, int(math.ceil(math.pi * r / CURVE_STEP_M)))
    ang = start + side * np.linspace(0.0, math.pi, n + 1)
    return centre + r * np.column_stack((np.cos(ang), np.sin(ang)))


def _reach(turn_rad, half_m):
    """How far a leg runs on past its corner [m] so its boom, ``half_m`` either side, reaches
    the corner of the band it sprays: ``half_m`` at a right angle, ``half_m · tan(δ/2)``
    where the lap turns by δ > 90° towards the band (an acute corner of the field: its tip
    lies that far past the track's corner), capped at four half widths; ``half_m`` where it
    turns away from the band."""
    if turn_rad <= 0.0:
        return half_m
    return half_m * min(max(1.0, math.tan(turn_rad / 2.0)), 4.0)


def _short_of(a, b, keep_outs):
    """``b``, or the point where the segment from ``a`` to ``b`` [m] first enters one of
    ``keep_outs`` (polygons) if it does, on its ring: the vehicle's centre stays out of
    them (running along a ring is not entering)."""
    seg = LineString([a, b])
    at = [seg.project(Point(q)) for g in keep_outs
          for part in shapely.get_parts(seg.intersection(g))
          if part.length > 1e-9 and part.intersects(g.buffer(-1e-6))
          for q in np.asarray(part.coords)]
    return np.asarray(seg.interpolate(min(at)).coords[0] if at else b, dtype=float)


def _ring_lap(ring, half_m, counter_clockwise, keep_outs=()):
    """The legs of a lap on ``ring`` (a closed LineString), each extended at both ends to
    reach the band's corners (:func:`_reach`), with corner loops between them: a list of
    :class:`Piece`. The band lies on the left (``counter_clockwise``: the field's ring;
    else an obstacle's). The vehicle stays out of ``keep_outs`` (the obstacles grown by
    their offsets): an extension or a loop's straight that would run into one stops where
    it meets it, and a loop that would cross one goes round it (:func:`_transit`; the
    field's lap round an obstacle near the edge)."""
    coords = np.asarray(ring.coords)[:-1]
    if shapely.LinearRing(coords).is_ccw != counter_clockwise:
        coords = coords[::-1]
    d = np.diff(np.vstack((coords, coords[:1])), axis=0)
    keep = np.hypot(d[:, 0], d[:, 1]) >= 1e-6
    coords, d = coords[keep], d[keep]
    heading = np.arctan2(d[:, 1], d[:, 0])
    # The left turn at each vertex (from the leg ending there to the one starting there).
    turn = np.array([math.remainder(heading[i] - heading[i - 1], math.tau)
                     for i in range(len(heading))])
    pieces, last = [], None
    n = len(coords)
    for i in range(n):
        a, b = coords[i], coords[(i + 1) % n]
        u = d[i] / np.hypot(*d[i])
        start = _short_of(a, a - _reach(turn[i], half_m) * u, keep_outs)
        end = _short_of(b, b + _reach(turn[(i + 1) % n], half_m) * u, keep_outs)
        if last is not None:
            # The loop's last half width straight onto the leg, as at a transit's end.
            lead = _short_of(start, start - half_m * u, keep_outs)
            pieces.append(Piece(_transit(last[0], last[1], lead, u, keep_outs), False,
                                'corner'))
            pieces.append(Piece(_line(lead, start), False, 'corner'))
        pieces.append(Piece(_line(start, a), True, 'extension'))
        pieces.append(Piece(_line(a, b), True, 'headland'))
        pieces.append(Piece(_line(b, end), True, 'extension'))
        last = (end, u)
    return pieces


def obstacle_offset(layout, clearance_m=OBSTACLE_CLEARANCE_M):
    """How far the lap round an obstacle runs off its edge [m] for a boom of ``layout`` (a
    BoomLayout), the obstacle on the boom's right (the lap is driven clockwise round it):
    the nearest distance from the boom's centre, at least ``clearance_m`` [m], at which a
    section's right edge lies, the boom's tip included (half the width on a boom with none
    that far: the lap as close as the boom's own half width). The sections beyond it are
    over the obstacle whole and close there, and the band the lap sprays reaches the offset
    plus half a width out: the less it reaches, the less the passes cross at an angle."""
    if not clearance_m > 0.0:
        raise ValueError(f'the clearance must be > 0 m, got {clearance_m}')
    _, right, _, _, _ = section_samples(layout, layout.width_m)
    edges = sorted(-r for r in right if -r >= clearance_m - 1e-9)
    return edges[0] if edges else layout.width_m / 2.0


def lap_offset(layout, obstacle_m=None):
    """The laps' offset off the obstacles [m]: ``obstacle_m``, or the layout's
    :func:`obstacle_offset` where it is None."""
    return obstacle_offset(layout) if obstacle_m is None else float(obstacle_m)


def longest_side(boundary):
    """The ends (p, q) of the boundary's longest side [m], shape (2,) each."""
    coords = np.asarray(boundary.exterior.coords)
    d = np.diff(coords, axis=0)
    i = int(np.argmax(np.hypot(d[:, 0], d[:, 1])))
    return coords[i], coords[i + 1]


def pass_angle(boundary):
    """The direction of the boundary's longest side [rad], in [0, π)."""
    p, q = longest_side(boundary)
    return math.atan2(q[1] - p[1], q[0] - p[0]) % math.pi


def default_angle(boundary):
    """The passes' direction :func:`plan_field` takes by default [rad], in [0, 2π): along the
    boundary's longest side (:func:`pass_angle`), turned so the first pass lies against it
    (on the direction's right)."""
    angle = pass_angle(boundary)
    return (angle + math.pi) % math.tau if _above(boundary, angle) else angle


def _above(boundary, angle_rad):
    """True when the boundary's longest side lies above the field seen along
    ``angle_rad`` (its left, turned by -angle: at the top)."""
    mid = sum(longest_side(boundary)) / 2.0
    c = np.asarray(boundary.centroid.coords)[0]
    # The side's offset to the left of the passes' direction from the centroid.
    return float(-math.sin(angle_rad) * (mid - c)[0] + math.cos(angle_rad) * (mid - c)[1]) > 0.0


def polygons(geom):
    """The polygons of ``geom`` (a Polygon or MultiPolygon, possibly empty), largest
    first: the parts a buffer of a field falls apart in."""
    return sorted((g for g in shapely.get_parts(geom)
                   if g.geom_type == 'Polygon' and not g.is_empty), key=lambda g: -g.area)


def _detour(inner, a, b):
    """The shorter way from ``a`` to ``b`` along the ring of ``inner`` both lie on, or
    None [m]."""
    pa, pb = Point(a), Point(b)
    for ring in [inner.exterior, *inner.interiors]:
        line = LineString(ring.coords)
        if line.distance(pa) < 1e-6 and line.distance(pb) < 1e-6:
            sa, sb = line.project(pa), line.project(pb)
            forward = (sb - sa) % line.length
            if forward <= line.length / 2.0:
                parts = ([substring(line, sa, sb)] if sb >= sa else
                         [substring(line, sa, line.length), substring(line, 0.0, sb)])
            else:
                parts = ([substring(line, sa, sb)] if sb <= sa else
                         [substring(line, sa, 0.0), substring(line, line.length, sb)])
            pts = np.vstack([np.asarray(p.coords) for p in parts if not p.is_empty])
            return pts
    return None


def _transit(a, ua, b, ub, grown):
    """A transit from ``a`` leaving along the unit vector ``ua`` to ``b`` arriving along
    ``ub`` [m]: the cubic of :func:`_bezier`, or, where it runs into an obstacle's keep-out
    (``grown``: each obstacle grown by its offset, mitred, the lap's track), round it: on
    the cubic to where it first meets the keep-out's ring, along the ring's shorter way
    (:func:`_detour`) to where it last leaves it, and on the cubic from there."""
    pts = _bezier(a, ua, b, ub)
    for g in grown:
        line = LineString(pts)
        if not line.intersects(g.buffer(-1e-6)):
            continue
        cross = line.intersection(g.exterior)
        at = [line.project(q) for q in getattr(cross, 'geoms', [cross])
              if q.geom_type == 'Point']
        # An end on the ring itself (a pass starting at the keep-out) need not be among the
        # crossings GEOS finds.
        at = sorted(at + [d for d, q in ((0.0, pts[0]), (line.length, pts[-1]))
                          if g.exterior.distance(Point(q)) < 1e-6])
        if len(at) < 2:
            continue
        way = _detour(g, np.asarray(line.interpolate(at[0]).coords[0]),
                      np.asarray(line.interpolate(at[-1]).coords[0]))
        if way is None:
            continue
        pts = np.vstack([np.asarray(substring(line, 0.0, at[0]).coords), way,
                         np.asarray(substring(line, at[-1], line.length).coords)])
    return pts


def _inside_route(a, b, region):
    """The shortest way from ``a`` to ``b`` [m] inside ``region`` (a polygon: the field less
    the obstacles' keep-outs), a polyline through its corners (the shortest path on the
    graph of the corners that see each other), or None where there is none."""
    rings = [r for g in polygons(region) for r in [g.exterior, *g.interiors]]
    pts = [np.asarray(a, dtype=float), np.asarray(b, dtype=float)] + [
        np.asarray(c) for r in rings for c in np.asarray(r.coords)[:-1]]
    inside = region.buffer(1e-6)
    shapely.prepare(inside)
    seen, best, heap = set(), {0: (0.0, None)}, [(0.0, 0)]
    while heap:
        d, i = heapq.heappop(heap)
        if i in seen:
            continue
        seen.add(i)
        if i == 1:
            path = [1]
            while best[path[-1]][1] is not None:
                path.append(best[path[-1]][1])
            return np.array([pts[k] for k in reversed(path)])
        for j in range(len(pts)):
            if j in seen:
                continue
            dj = d + float(np.hypot(*(pts[j] - pts[i])))
            seg = LineString([pts[i], pts[j]])
            if dj < best.get(j, (math.inf,))[0] and inside.covers(seg):
                best[j] = (dj, i)
                heapq.heappush(heap, (dj, j))
    return None


def _part_transit(a, ua, b, ub, grown, boundary):
    """A transit of :func:`plan_field` [m]: :func:`_transit`, or, where that leaves
    ``boundary`` (between two parts of a field across a narrow neck, where no track joins
    them), the shortest way inside it round the keep-outs ``grown``
    (:func:`_inside_route`)."""
    pts = _transit(a, ua, b, ub, grown)
    if boundary.buffer(1e-6).covers(LineString(pts)):
        return pts
    way = _inside_route(a, b, boundary.difference(shapely.union_all(grown)))
    return pts if way is None else way


def _cuts(area, y):
    """The intervals (x0, x1), x0 < x1, of the line at ``y`` inside ``area`` (a polygon in
    the passes' frame), sorted [m]."""
    x0, _, x1, _ = area.bounds
    cut = LineString([(x0 - 1.0, y), (x1 + 1.0, y)]).intersection(area)
    segs = [g for g in getattr(cut, 'geoms', [cut]) if g.geom_type == 'LineString'
            and g.length > 1e-6]
    return sorted(tuple(sorted(c[0] for c in g.coords)) for g in segs)


def _merged(intervals):
    """Overlapping intervals (x0, x1) merged, sorted."""
    out = []
    for x0, x1 in sorted(intervals):
        if out and x0 <= out[-1][1] + 1e-9:
            out[-1] = (out[-1][0], max(out[-1][1], x1))
        else:
            out.append((x0, x1))
    return out


def _pass_reach(inner, outer, track, y, half, step_m=0.25):
    """The pieces of the pass on the line at ``y`` (the passes' frame) [m]: (start, pass
    start, pass end, end) each, sorted. A pass runs wherever any part of its boom, ``half``
    either side, is over ``outer`` (the area the passes cover): where the area's edge is
    slanted to the pass (a point row) the boom's trailing side reaches it after the centre,
    and a turn begun at the centre's crossing would leave it a triangle unsprayed; and the
    last pass keeps its width from the one before, its outer side over the headland (moved
    in to stay inside, it would overlap the one before by a strip no section can close
    exactly). The centre stays in ``track`` (the field less half a width from its edge and
    the obstacle's offset round each obstacle): a piece ends at an obstacle's keep-out.
    The pass proper is where the centre is over ``inner``; the rest is its extension."""
    n = max(1, int(math.ceil(2.0 * half / step_m)))
    reach = _merged([c for o in (np.arange(n) + 0.5) / n * 2.0 * half - half
                     for c in _cuts(outer, y + o)])
    core = _cuts(inner, y)
    pieces = []
    track_cuts = _cuts(track, y)
    for r0, r1 in reach:
        for t0, t1 in track_cuts:
            lo, hi = max(r0, t0), min(r1, t1)
            if hi - lo <= 1e-6:
                continue
            on = [(max(lo, c0), min(hi, c1)) for c0, c1 in core if min(hi, c1) > max(lo, c0)]
            a, b = (on[0][0], on[-1][1]) if on else ((lo + hi) / 2.0,) * 2
            pieces.append((lo, a, b, hi))
    return pieces


def _hole_offset(tracks, hole, half_m, offset_m):
    """The offset of the lap round ``hole`` (an obstacle's ring) [m]: ``offset_m``, but
    ``half_m`` where the obstacle grown by ``half_m`` meets the field's laps' ``tracks``
    (the parts of the field less half a width; an obstacle within about a width of the
    boundary: the field's lap then runs round it at half a width, and a band reaching less
    than a width out from the obstacle would leave the ground between the two laps dry)."""
    wide = shapely.Polygon(hole).buffer(half_m, join_style='mitre')
    for track in tracks:
        inside = shapely.Polygon(track.exterior)
        if inside.contains(wide) and track.exterior.distance(wide) > 1e-6:
            return offset_m
    return half_m


def _blocks(outers, keep_out, clear, laps, boundary, half):
    """The blocks of passes [m]: (inner, outer, track) each, ``inner`` the largest part of
    the area the passes' centres cover of an ``outer`` (a part of ``outers``, the field
    less a width, largest first) less ``keep_out`` on ``track``, a part of ``clear`` (the
    laps' track clear of the obstacles: the parts the vehicle cannot cross between): a block
    for each outer and track. The field's own block first (the largest outer's largest
    part's), then each other with ground the ``laps`` (their pieces) leave dry within half a
    width of its inner part (a part cut off by an obstacle near the edge, or beyond a narrow
    neck; one the laps cover whole gets no passes), largest first. A line's pieces over the
    other parts of the same outer on the same track are its extensions (the lines span the
    outer)."""
    blocks, seen = [], set()
    for k, outer in enumerate(outers if clear else []):
        for inner in polygons(outer.difference(keep_out)):
            j = max(range(len(clear)), key=lambda i: clear[i].intersection(inner).area)
            if (k, j) not in seen:
                seen.add((k, j))
                blocks.append((inner, outer, clear[j]))
    if len(blocks) <= 1:
        return blocks
    return blocks[:1] + sorted((b for b in blocks[1:]
                                if _dry_near(boundary, laps, b[0], half) > MIN_BLOCK_DRY_M2),
                               key=lambda b: -b[0].area)


def _dry_near(boundary, pieces, area, half):
    """The ground of ``boundary`` within ``half`` [m] of ``area`` (a polygon) that the sprayed
    ``pieces`` leave dry (:func:`pass_strips` at a width of 2 ``half``) [m²]."""
    near = boundary.intersection(area.buffer(half))
    return near.difference(pass_strips(pieces, 2.0 * half)).area


def _block_passes(inner, outer, track, angle, y0, width_m):
    """The passes over ``inner`` (a part of the passes' area, :func:`_blocks`), ``outer`` the
    part of the field less a width it lies in, ``track`` the part of the laps' track clear
    of the obstacles it lies in, at ``angle`` [rad] on the lattice of lines ``y0`` + k ·
    ``width_m`` across it (the passes' frame) [m]: [[(start, pass start, pass end, end) per
    piece of a line, in driving order] per line, boustrophedon], in the field's frame."""
    half = width_m / 2.0
    turn = (lambda g: affinity.rotate(g, -angle, origin=(0.0, 0.0), use_radians=True))
    local, local_outer, local_track = turn(inner), turn(outer), turn(track)
    _, ymin, _, ymax = local_outer.bounds
    lines = []
    for k in range(int(math.floor((ymin - y0) / width_m)),
                   int(math.ceil((ymax - y0) / width_m)) + 1):
        y = y0 + k * width_m
        segs = _pass_reach(local, local_outer, local_track, y, half)
        if segs:
            lines.append((y, segs))
    c, s = math.cos(angle), math.sin(angle)

    def back(pts):
        pts = np.asarray(pts, dtype=float)
        return np.column_stack((pts[:, 0] * c - pts[:, 1] * s, pts[:, 0] * s + pts[:, 1] * c))

    passes = []
    for k, (y, segs) in enumerate(lines):
        segs = segs if k % 2 == 0 else [tuple(reversed(g)) for g in reversed(segs)]
        passes.append([back([(x, y) for x in g]) for g in segs])
    return passes


def plan_field(boundary, width_m, angle_rad=None, obstacle_m=None):
    """The path over ``boundary`` (a shapely Polygon, holes: obstacles) [m] for a boom of
    ``width_m`` [m], passes at ``angle_rad`` (None: :func:`pass_angle`), the laps round the
    obstacles ``obstacle_m`` [m] off their edges (None: half the width;
    :func:`obstacle_offset` for a boom's sections; half the width round an obstacle within
    about a width of the boundary, :func:`_hole_offset`): a list of :class:`Piece` in
    driving order (the module's plan). Where the field less half a width falls apart (an
    obstacle near the edge cutting a strip off, a narrow neck), each part gets its lap, and
    each part of the passes' area with ground the laps leave dry its passes
    (:func:`_blocks`), the parts joined by transits."""
    half = width_m / 2.0
    off = half if obstacle_m is None else float(obstacle_m)
    if not 0.0 < off <= half + 1e-9:
        raise ValueError(f'the obstacle offset must be in (0, {half:g}] m (half the '
                         f'boom), got {obstacle_m}')
    tracks = polygons(boundary.buffer(-half, join_style='mitre'))
    if not tracks:
        # A field narrower than a width: nowhere for the boom's centre.
        return []
    offsets = [_hole_offset(tracks, h, half, off) for h in boundary.interiors]
    # The obstacles' keep-outs: each grown by its offset, mitred (the lap's track) and round
    # (where the passes proper end).
    mitred = [shapely.Polygon(h).buffer(o, join_style='mitre')
              for h, o in zip(boundary.interiors, offsets)]
    pieces = []
    # The field's laps (a part each), then the obstacles'.
    rings = [(t.exterior, True) for t in tracks] + [(g.exterior, False) for g in mitred]
    for ring, field in rings:
        if field and pieces and _dry_near(boundary, pieces, shapely.Polygon(ring),
                                          half) <= MIN_BLOCK_DRY_M2:
            # A sliver of the track (a corner's tip beyond a narrow neck) the laps before
            # already cover.
            continue
        lap = _ring_lap(ring, half, counter_clockwise=field, keep_outs=mitred)
        if pieces:
            prev, nxt = _moving(pieces, -1), _moving(lap, 0)
            way = (prev.points[-1], _unit(prev), nxt.points[0], _unit(nxt, start=True),
                   mitred)
            pieces.append(Piece(_part_transit(*way, boundary) if len(tracks) > 1 else
                                _transit(*way), False, 'transit'))
        pieces += lap
    # By default the first pass lies against the longest side (flush with its lap), the
    # last one, which overlaps the headland by what is left over, on the far side.
    angle = default_angle(boundary) if angle_rad is None else float(angle_rad)
    # The passes' centre lines run over the boundary inset by a width, less the offset round
    # each obstacle (the band there is the obstacle's lap, sprayed already, where the
    # sections close over it).
    outers = polygons(shapely.Polygon(boundary.exterior).buffer(-width_m, join_style='mitre'))
    keep_out = shapely.union_all([shapely.Polygon(h).buffer(o)
                                  for h, o in zip(boundary.interiors, offsets)])
    # The passes end where their centre meets the lap's track round the obstacle (grown by
    # the offset, mitred, holding the round keep-out): the detours between their pieces go
    # round on that ring.
    clear = polygons(shapely.union_all([shapely.Polygon(t.exterior) for t in tracks])
                     .difference(shapely.union_all(mitred)))
    blocks = _blocks(outers, keep_out, clear, [p for p in pieces if p.spray], boundary,
                     half)
    # One lattice of lines for every part, from the largest part's edge.
    y0 = (affinity.rotate(outers[0], -angle, origin=(0.0, 0.0), use_radians=True).bounds[1]
          + half) if outers else 0.0
    # A field in one part keeps its transits' cubics, which may swing over its edge.
    inside = boundary if len(tracks) > 1 or len(blocks) > 1 else None
    for inner, outer, track in blocks:
        passes = _block_passes(inner, outer, track, angle, y0, width_m)
        if passes:
            pieces += _driven(passes, _moving(pieces, -1), track, mitred, half, inside)
    for p in pieces:
        if not np.isfinite(p.points).all():
            raise RuntimeError(f'the plan has a {p.kind} piece that is not finite')
    return [p for p in pieces if len(p.points) >= 2 and p.length_m > 1e-9]


def _moving(pieces, at):
    """The first (``at`` 0) or last (-1) of ``pieces`` with a length (an extension stopped
    at a keep-out, or a line's last one, may have none)."""
    return next(p for p in (pieces if at == 0 else reversed(pieces)) if p.length_m > 1e-9)


def _driven(passes, prev, track, mitred, half, boundary=None):
    """The pieces driving ``passes`` (:func:`_block_passes`) from the end of ``prev`` (a
    Piece): the transit to the first pass, its last half width (``half`` [m]) straight along
    it (the sections' look-ahead on the arc of the last turn rate would place the first
    opening a period late; stopped at an obstacle's keep-out, :func:`_short_of`), each
    line's pieces with the detours between them round the obstacles on ``track``'s rings,
    and the U-turns between lines (:func:`_u_turn`); with ``boundary`` (a field in parts)
    the transit keeps inside it (:func:`_part_transit`)."""
    pieces = []
    first = passes[0][0]
    u = _unit_pts(first)
    lead = _short_of(first[0], first[0] - half * u, mitred)
    way = (prev.points[-1], _unit(prev), lead, u, mitred)
    pieces.append(Piece(_transit(*way) if boundary is None else
                        _part_transit(*way, boundary), False, 'transit'))
    pieces.append(Piece(_line(lead, first[0]), False, 'transit'))
    for k, segs in enumerate(passes):
        for j, seg in enumerate(segs):
            if j:
                way = _detour(track, segs[j - 1][-1], seg[0])
                if way is None:
                    way = _line(segs[j - 1][-1], seg[0])
                pieces.append(Piece(way, False, 'detour'))
            pieces.append(Piece(seg[0:2], True, 'extension'))
            pieces.append(Piece(seg[1:3], True, 'pass'))
            pieces.append(Piece(seg[2:4], True, 'extension'))
        if k + 1 < len(passes):
            pieces += _u_turn(segs[-1], passes[k + 1][0][0], mitred)
    return pieces


def _u_turn(seg, nxt, mitred):
    """The pieces from the end of a line's last piece ``seg`` (its four points) to the next
    line's start ``nxt`` [m]: on to the later of the two ends (sprayed), a half circle and
    back (sprayed); where the half circle would run into an obstacle's keep-out (``mitred``:
    the laps' tracks round them; a line ending at an obstacle near the edge, or at one that
    cuts the passes' area apart), one turn that goes round it on its track instead
    (:func:`_transit`)."""
    end = seg[-1]
    u = _unit_pts(seg)
    # The later of the two ends along the direction of travel.
    reach = max(0.0, float(np.dot(nxt - end, u)))
    turn_at = end + reach * u
    across = nxt - end - float(np.dot(nxt - end, u)) * u
    far = turn_at + across
    arc = _half_circle(turn_at, far, math.atan2(u[1], u[0]))
    path = LineString(np.vstack((end, arc, nxt)))
    if any(path.intersects(g.buffer(-1e-6)) for g in mitred):
        return [Piece(_transit(end, u, nxt, -u, mitred), False, 'turn')]
    return [Piece(_line(end, turn_at), True, 'extension'), Piece(arc, False, 'turn'),
            Piece(_line(far, nxt), True, 'extension')]


def _unit_pts(pts):
    d = np.asarray(pts[-1], dtype=float) - np.asarray(pts[0], dtype=float)
    return d / np.hypot(*d)


def _unit(piece, start=False):
    p = piece.points
    d = p[1] - p[0] if start else p[-1] - p[-2]
    return d / np.hypot(*d)


def pass_strips(pieces, width_m, kinds=None):
    """The area the boom's full width covers along the pieces of ``kinds`` (default: those
    the operator sprays): a shapely geometry (each piece's segments buffered by half the
    width, flat ends) [m]."""
    lines = [LineString(p.points) for p in pieces
             if (p.spray if kinds is None else p.kind in kinds)]
    # On a 1 mm grid: in full precision GEOS drops parts of a union of strips that share
    # an edge (adjacent passes w apart) at some angles.
    return shapely.union_all([ln.buffer(width_m / 2.0, cap_style='flat',
                                        join_style='mitre') for ln in lines],
                             grid_size=UNION_GRID_M)


def planned_coverage(boundary, pieces, layout, overlap_pct=OVERLAP_PCT,
                     resolution_m=PLANNED_RESOLUTION_M, step_m=0.25):
    """What the sections' rule leaves on the plan ``pieces`` over ``boundary``, without the
    drive's timing: along each straight (:data:`PLANNED_KINDS`, in driving order) every
    ``step_m`` [m], a section of ``layout`` (a BoomLayout) sprays where less than
    ``overlap_pct`` [%] of its width (read every ``step_m`` across) lies over ground sprayed
    by the pieces before or outside the field, as the rule's ideal switches it
    (sprayer_control.rate.section_control; no latency, no control period). Returns the
    :class:`~sprayer_control.rate.coverage.CoverageMap` at ``resolution_m`` [m], in a
    fraction of a second on a field of a few hectares: what :func:`pass_angle_for`
    compares the directions by."""
    cov = CoverageMap.for_boundary(boundary, resolution_m, layout.width_m)
    g, w = cov.grid, layout.width_m
    _, right, across, per, starts = section_samples(layout, step_m)
    # The sections' edges across the boom from the right (negative) to the left [m], and
    # the section between each two.
    order = np.argsort(right)
    edges = np.append(right[order], w / 2.0)
    xc = g.x0_m + (np.arange(g.nx) + 0.5) * g.resolution_m
    yc = g.y0_m + (np.arange(g.ny) + 0.5) * g.resolution_m
    for p in pieces:
        if p.kind not in PLANNED_KINDS or len(p.points) != 2 or p.length_m < 1e-6:
            continue
        a, length = p.points[0], p.length_m
        u = (p.points[1] - a) / length
        n = np.array([-u[1], u[0]])
        m = int(math.ceil(length / step_m))
        t = (np.arange(m) + 0.5) * length / m
        px = a[0] + t[:, None] * u[0] + across[None, :] * n[0]
        py = a[1] + t[:, None] * u[1] + across[None, :] * n[1]
        bad = cov.sprayed_or_outside(px, py)
        sprays = np.add.reduceat(bad, starts, axis=1) / per < overlap_pct / 100.0
        # The cells whose centres lie on a spraying section's stretch, as CoverageMap.sweep
        # counts them.
        box = np.array([a + c * n for c in (-w / 2.0, w / 2.0)]
                       + [p.points[1] + c * n for c in (-w / 2.0, w / 2.0)])
        c0, c1 = np.searchsorted(xc, [box[:, 0].min(), box[:, 0].max()])
        r0, r1 = np.searchsorted(yc, [box[:, 1].min(), box[:, 1].max()])
        if c0 >= c1 or r0 >= r1:
            continue
        x, y = np.meshgrid(xc[c0:c1] - a[0], yc[r0:r1] - a[1])
        along, side = x * u[0] + y * u[1], x * n[0] + y * n[1]
        hit = (along >= 0.0) & (along < length) & (side >= -w / 2.0) & (side < w / 2.0)
        k = np.clip((along / length * m).astype(int), 0, m - 1)
        j = order[np.clip(np.searchsorted(edges, side, side='right') - 1, 0,
                          layout.count - 1)]
        hit &= sprays[k, j]
        block = cov.counts[r0:r1, c0:c1]
        block[hit & (block < 255)] += 1
    return cov


def pass_angles(boundary):
    """The pass directions :func:`pass_angle_for` compares [rad], in [0, 2π), the first
    pass on the right of the direction (:func:`plan_field`): the default's
    (:func:`default_angle`) first, then along each side of the boundary with the field on its
    left (the first pass against that side where it is the field's edge there), then along
    each side of each obstacle both ways."""
    out = [default_angle(boundary)]
    ring = np.asarray(boundary.exterior.coords)
    if not shapely.LinearRing(ring).is_ccw:
        ring = ring[::-1]
    for p, q in zip(ring[:-1], ring[1:]):
        out.append(math.atan2(q[1] - p[1], q[0] - p[0]) % math.tau)
    for hole in boundary.interiors:
        h = np.asarray(hole.coords)
        for p, q in zip(h[:-1], h[1:]):
            a = math.atan2(q[1] - p[1], q[0] - p[0])
            out += [a % math.tau, (a + math.pi) % math.tau]
    unique = []
    for a in out:
        if all(abs(math.remainder(a - b, math.tau)) > 1e-9 for b in unique):
            unique.append(a)
    return unique


@functools.lru_cache(maxsize=32)
def _best_angle(wkb, layout, overlap_pct, obstacle_m):
    boundary = shapely.from_wkb(wkb)
    best = None
    for a in pass_angles(boundary):
        cov = planned_coverage(boundary, plan_field(boundary, layout.width_m, a, obstacle_m),
                               layout, overlap_pct)
        over = cov.summary()['overlap_pct']
        if best is None or over < best[0] - 1e-9:
            best = (over, a)
    return best[1]


def pass_angle_for(boundary, layout, overlap_pct=OVERLAP_PCT, obstacle_m=None):
    """The direction of the passes [rad] (oriented, as :func:`plan_field` takes it) for a
    boom of ``layout`` (a BoomLayout), the obstacles' laps ``obstacle_m`` [m] off them
    (None: :func:`obstacle_offset`), and the rule at ``overlap_pct`` [%]: of
    :func:`pass_angles`, the one whose plan leaves the least overlap by
    :func:`planned_coverage` (the default's on a tie), as a planner's swath angle is chosen
    by the cost of its plan (Fields2Cover's brute force over the angle): what a section
    cannot avoid is set by the angle the passes cross ground sprayed before at, round the
    obstacles as at the headland, and by where the passes' edges fall on it."""
    return _best_angle(shapely.to_wkb(boundary), layout, float(overlap_pct),
                       lap_offset(layout, obstacle_m))


def plan_for(boundary, layout, overlap_pct=OVERLAP_PCT, angle_rad=None, obstacle_m=None):
    """The plan (:func:`plan_field`) over ``boundary`` for a boom of ``layout``, the passes at
    ``angle_rad`` [rad] (None: :func:`pass_angle_for` at ``overlap_pct``), the obstacles'
    laps ``obstacle_m`` [m] off them (None: the layout's :func:`obstacle_offset`)."""
    off = lap_offset(layout, obstacle_m)
    angle = (pass_angle_for(boundary, layout, overlap_pct, off) if angle_rad is None
             else angle_rad)
    return plan_field(boundary, layout.width_m, angle, off)


class FieldDrive:
    """The vehicle on the path ``pieces`` (:func:`plan_field`) at ``speed_kmh`` throughout,
    turns included: the pose, the speed and the operator's schedule (``spray`` looked up
    ``lookahead_s`` ahead, every section at once) at a time from the start [s], as
    :class:`~sprayer_sim.scenarios.field_pass.FieldPass` answers them; ``section_count``
    sections."""

    def __init__(self, pieces, speed_kmh, section_count, lookahead_s=0.0, rate_lha=200.0,
                 name='field'):
        if not speed_kmh > 0.0:
            raise ValueError(f'the speed must be > 0 km/h, got {speed_kmh}')
        pts, spray, master_off = [pieces[0].points[:1]], [], []
        for p in pieces:
            d = np.hypot(*np.diff(p.points, axis=0).T)
            keep = np.concatenate(([False], d > 1e-9))[1:]
            pts.append(p.points[1:][keep])
            spray += [p.spray] * int(np.sum(keep))
            master_off += [not p.master] * int(np.sum(keep))
        xy = np.vstack(pts)
        seg = np.diff(xy, axis=0)
        self._s = np.concatenate(([0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))))
        heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
        self._xy, self._heading = xy, np.concatenate((heading, heading[-1:]))
        self._seg = np.diff(self._s)
        # The heading's window either side of each inner point j (between segments j - 1
        # and j), none at a corner (:meth:`_headings`) [m].
        self._win = np.zeros(len(self._s))
        self._win[1:-1] = np.minimum(np.minimum(self._seg[:-1], self._seg[1:]) / 2.0,
                                     CURVE_STEP_M / 2.0)
        self._win[1:-1][np.abs(np.diff(heading)) > SMOOTH_TURN_RAD] = 0.0
        self._spray = np.array(spray + [False], dtype=bool)
        self._master_off = np.array(master_off + [False], dtype=bool)
        self.speed = float(speed_kmh)
        self.v_m_s = self.speed / KMH_PER_MS
        self.length_m = float(self._s[-1])
        self.duration_s = self.length_m / self.v_m_s
        self.section_count = int(section_count)
        self.lookahead_s = float(lookahead_s)
        self.rate_lha = float(rate_lha)
        self.events = ()
        self.zones = ()
        self.name = name

    @property
    def path_xy(self):
        """The points the drive runs through in order, shape (n, 2) [m]: its guidance
        line."""
        return self._xy.copy()

    def poses(self, times_s):
        """(x_m, y_m, heading_rad) at each of ``times_s``, shape (m, 3)."""
        s = np.clip(np.asarray(times_s, dtype=float).reshape(-1) * self.v_m_s, 0.0,
                    self.length_m)
        i = np.clip(np.searchsorted(self._s, s, side='right') - 1, 0, len(self._s) - 2)
        f = (s - self._s[i]) / np.maximum(self._s[i + 1] - self._s[i], 1e-12)
        x = self._xy[i, 0] + f * (self._xy[i + 1, 0] - self._xy[i, 0])
        y = self._xy[i, 1] + f * (self._xy[i + 1, 1] - self._xy[i, 1])
        return np.column_stack((x, y, self._headings(s, i)))

    def _headings(self, s, i):
        """The vehicle's heading [rad] at ``s`` along the path [m] on segment ``i``: the
        segment's own, turned on to the next one's across a window round each point of a
        curve (half the shorter of the two segments, at most half of :data:`CURVE_STEP_M`):
        on a curve's chords it is the tangent at each chord's middle and turns at the
        curve's rate in between, as a vehicle steers it, not in steps at its points. At a
        corner of the path (a turn of more than :data:`SMOOTH_TURN_RAD` from one segment to
        the next: a pass's end onto a detour) the heading stays the segment's: turned on
        across it, it would point away from both (off the guidance line, which takes a
        heading within 45° of its chord)."""
        h, seg, win = self._heading[:-1], self._seg, self._win
        out = h[i].copy()
        into = s - self._s[i]
        near = (i > 0) & (into < win[i])
        j = i[near]
        w = win[j]
        out[near] = h[j - 1] + (h[j] - h[j - 1]) * (into[near] + w) / (2.0 * w)
        left = self._s[i + 1] - s
        near = (i + 1 < len(seg)) & (left < win[i + 1]) & ~near
        j = i[near] + 1
        w = win[j]
        out[near] = h[j - 1] + (h[j] - h[j - 1]) * (w - left[near]) / (2.0 * w)
        return out

    def pose(self, t_s):
        """(x_m, y_m, heading_rad) at ``t_s``."""
        x, y, h = self.poses([t_s])[0]
        return float(x), float(y), float(h)

    def speed_kmh(self, t_s):
        """Ground speed [km/h] (scalar or array)."""
        return np.full(np.shape(t_s), self.speed) if np.ndim(t_s) else self.speed

    def speed_ms(self, t_s):
        """Ground speed [m/s]."""
        return self.speed_kmh(t_s) / KMH_PER_MS

    def _index(self, t_s):
        s = min(max(t_s * self.v_m_s, 0.0), self.length_m)
        return min(max(int(np.searchsorted(self._s, s, side='right')) - 1, 0), len(self._s) - 2)

    def spray_at(self, t_s):
        """True where the operator sprays at ``t_s`` (the piece under the boom's centre)."""
        return bool(self._spray[self._index(t_s)])

    def master_off_at(self, t_s):
        """True where the master switch is off at ``t_s`` (a transit, a corner loop, a
        detour: :data:`MASTER_OFF_KINDS`)."""
        return bool(self._master_off[self._index(t_s)])

    def master_off_over(self, t_s, period_s):
        """True where the master switch is off over all of a section step's period from
        ``t_s`` [s] (``period_s``): the rule of the ROS-free field run and of the
        field_drive node, which keeps the error on the sprayed side (the valves close
        within a period's travel after a master-off piece begins, open within one before
        it ends)."""
        return self.master_off_at(t_s) and self.master_off_at(t_s + period_s)

    def states_at(self, t_s):
        """The operator's states commanded at ``t_s``: all on where the boom will be over
        a spraying piece ``lookahead_s`` later."""
        return (self.spray_at(t_s + self.lookahead_s),) * self.section_count

    speeds_kmh = speed_kmh

    def sections(self, times_s):
        """The operator's schedule at ``times_s``."""
        return [self.states_at(float(t)) for t in times_s]
