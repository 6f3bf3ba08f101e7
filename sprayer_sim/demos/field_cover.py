"""Where a field run's overlap and skip lie: the coverage the sections paint on the field's
plan (``section_coverage``, the same as ``sprayer-field-run`` paints, without the plant),
each cell of the field given a place by its distance to the boundary and the obstacles.

``python -m sprayer_sim.demos.field_cover --field demo --sprayer field_24m [--ideal]
[--sections auto|manual] [--overlap-pct 70] [--clearance-m 3] [--random N [--seed S]]
--json``
(docs/field-run.md). Places, for a boom of width w, the first that holds:

* ``obstacle``: within 2 w of an obstacle (its lap, and the passes' ends against it);
* ``corners``: within 1.5 w of a corner of the boundary;
* ``headland``: within w of the boundary (the headland lap's band);
* ``pass ends``: within 2 w of it (the passes' ends against the headland's inner edge);
* ``between passes``: the rest.

A place at the boundary is split by its nearest side's angle to the passes: ``square``
(80° or more), ``slanted`` (point rows, 10° to 80°), ``along`` (under 10°, where the first
and the last pass lie). Shares in % of the field's area; the places' sum to the totals.

``--random N [--seed S]``: the coverage goal on N made-up fields no test has seen
(:func:`~sprayer_sim.scenarios.random_fields.random_fields`, every second one with a pond):
for each, the automatic sections' overlap and skip, the manual sections' overlap, the share
less, whether the goal is met (overlap ≤ 2 %, skip ≤ 0.5 %, at least 60 % less overlap than
manual), and the triangles' floor beside them (:func:`triangle_floor_m2`); with ``--ideal``
the ideal section control's overlap and skip too. ``--ideal-step-s S`` decides the ideal
every S seconds (default :data:`~sprayer_sim.loops.field_run.IDEAL_STEP_S`; the run's own
0.1 s: the foresight alone), ``--no-foresight`` reads its strips ahead as the automatic
sections do (on the arc of the last turn rate: the step alone): what each part of the ideal
takes off the automatic sections' overlap and skip. ``--no-guidance``: the automatic
sections without the drive's path as their guidance line (the strips ahead on the arc of
the last turn rate). ``--clearance-m C``: the plan's laps round the obstacles at the nearest
section edge at least C off them (:func:`~sprayer_sim.scenarios.field_plan.obstacle_offset`,
default :data:`~sprayer_sim.scenarios.field_plan.OBSTACLE_CLEARANCE_M`): the results with
the clearance assumed otherwise.
"""

import argparse
import json
import math
import sys

import numpy as np
import shapely

from sprayer_sim.demos.field_run import load_field
from sprayer_sim.loops.field_run import (FIELD_OVERLAP_PCT, FIELD_RESOLUTION_M,
                                         IDEAL_STEP_S, SECTION_MODES, section_coverage)
from sprayer_sim.plants.sprayer import known_sprayers, load_sprayer
from sprayer_sim.scenarios.field_plan import (default_angle, lap_offset,
                                              OBSTACLE_CLEARANCE_M, obstacle_offset,
                                              pass_angle_for, polygons)
from sprayer_sim.scenarios.random_fields import random_fields

#: The coverage goal (issue 24): overlap and skip at most these [% of the field], and the
#: overlap at least this much less than the manual sections' [%].
GOAL_OVERLAP_PCT, GOAL_SKIP_PCT, GOAL_LESS_PCT = 2.0, 0.5, 60.0


def _side_class(angle_deg):
    return 'square' if angle_deg >= 80.0 else ('slanted' if angle_deg >= 10.0 else 'along')


def places(boundary, grid, width_m, angle_rad):
    """The place of each cell of ``grid`` (a CoverageGrid) on ``boundary`` for a boom of
    ``width_m`` [m] and passes at ``angle_rad``: an array of str, shape (ny, nx)."""
    x, y = grid.centres()
    pts = shapely.points(x, y)
    coords = np.asarray(boundary.exterior.coords)
    sides = [shapely.LineString(coords[i:i + 2]) for i in range(len(coords) - 1)]
    d_sides = np.array([shapely.distance(s, pts) for s in sides])
    nearest = np.argmin(d_sides, axis=0)
    d_edge = d_sides.min(axis=0)
    d_corner = np.min([np.hypot(x - cx, y - cy) for cx, cy in coords[:-1]], axis=0)
    holes = [shapely.LinearRing(h.coords) for h in boundary.interiors]
    d_hole = (np.min([shapely.distance(h, pts) for h in holes], axis=0) if holes
              else np.full(x.shape, np.inf))
    side_class = []
    for i in range(len(sides)):
        dx, dy = coords[i + 1] - coords[i]
        a = abs(math.remainder(math.atan2(dy, dx) - angle_rad, math.pi))
        side_class.append(_side_class(math.degrees(a)))
    side_class = np.array(side_class, dtype=object)[nearest]
    out = np.full(x.shape, 'between passes', dtype=object)
    ends = d_edge < 2.0 * width_m
    out[ends] = 'pass ends, ' + side_class[ends]
    band = d_edge < width_m
    out[band] = 'headland, ' + side_class[band]
    out[d_corner < 1.5 * width_m] = 'corners'
    out[d_hole < 2.0 * width_m] = 'obstacle'
    return out


def breakdown(boundary, coverage, width_m, angle_rad):
    """{overlap_pct, skip_pct, by_place: {place: {overlap_pct, skip_pct}}} of ``coverage``
    (a CoverageMap of ``boundary``), shares of the field's area [%]."""
    lab = places(boundary, coverage.grid, width_m, angle_rad)
    inf = coverage.in_field
    field = float(inf.sum())
    over = inf & (coverage.counts >= 2)
    skip = inf & (coverage.counts == 0)
    by = {}
    for place in sorted(set(lab[inf])):
        at = lab == place
        by[place] = {'overlap_pct': 100.0 * float((over & at).sum()) / field,
                     'skip_pct': 100.0 * float((skip & at).sum()) / field}
    return {'overlap_pct': 100.0 * float(over.sum()) / field,
            'skip_pct': 100.0 * float(skip.sum()) / field, 'by_place': by}


def triangle_floor_m2(boundary, width_m, section_m, angle_rad=None, obstacle_m=None):
    """What sections of ``section_m`` [m] cannot avoid where they cross ground sprayed before
    at an angle θ to the passes (at ``angle_rad``, oriented as :func:`plan_field` takes it,
    default :func:`default_angle`): a triangle of s² / (2 tan θ) between the first and the
    last nozzle's crossing, L sin θ / s crossings along a side of length L, s L |cos θ| / 2
    in all, of which the 50 % rule sprays a quarter twice and leaves a quarter dry:
    s L |cos θ| / 8 each of skip and overlap [m²], over the sides of the inner area (the
    boundary inset by a boom width ``width_m``, mitred) but the one the first pass lies
    against (along the passes at the bottom of the part they cover, on the direction's
    right: no pass crosses it), and over the sides of each obstacle's lap's band (the
    obstacle grown by ``obstacle_m`` [m], the lap's offset, default half the width, and half
    a width, mitred). At an overlap setting p the triangles' skip is (1 - p)² / 0.25 and
    their overlap p² / 0.25 of this."""
    angle = default_angle(boundary) if angle_rad is None else float(angle_rad)
    inner = shapely.Polygon(boundary.exterior).buffer(-width_m, join_style='mitre')
    # A field with a neck narrower than two widths falls apart in parts there; the first
    # pass lies in the largest.
    rings = [part.exterior for part in polygons(inner)]
    band = width_m / 2.0 + (width_m / 2.0 if obstacle_m is None else float(obstacle_m))
    rings += [shapely.Polygon(h).buffer(band, join_style='mitre').exterior
              for h in boundary.interiors]
    # Across the passes (to their left) [m]: the first pass at the covered part's least.
    c, s = math.cos(angle), math.sin(angle)
    bottom = min(-s * x + c * y for x, y in rings[0].coords)
    total = 0.0
    for j, ring in enumerate(rings):
        pts = np.asarray(ring.coords)
        for p, q in zip(pts[:-1], pts[1:]):
            d = q - p
            theta = math.remainder(math.atan2(d[1], d[0]) - angle, math.pi)
            mid = (p + q) / 2.0
            first = (j == 0 and abs(math.sin(theta)) < 1e-9
                     and abs(-s * mid[0] + c * mid[1] - bottom) < 1e-6)
            if not first:
                total += math.hypot(*d) * section_m * abs(math.cos(theta)) / 8.0
    return total


def meets_goal(overlap_pct, skip_pct, manual_overlap_pct):
    """True when the coverage goal holds (:data:`GOAL_OVERLAP_PCT`, ...)."""
    return (overlap_pct <= GOAL_OVERLAP_PCT and skip_pct <= GOAL_SKIP_PCT
            and overlap_pct <= (1.0 - GOAL_LESS_PCT / 100.0) * manual_overlap_pct)


def field_goal(boundary, spec, speed_kmh=12.0, rate_lha=200.0,
               resolution_m=FIELD_RESOLUTION_M, overlap_pct=FIELD_OVERLAP_PCT, ideal=False,
               ideal_step_s=IDEAL_STEP_S, foresight=True, guidance=True, obstacle_m=None):
    """The coverage goal on ``boundary`` for ``spec`` (a SprayerSpec): a dict of the field's
    area_ha, pond (it has an obstacle), overlap_pct and skip_pct (automatic sections),
    manual_overlap_pct, less_pct (the overlap less than the manual sections', %), meets,
    floor_pct (:func:`triangle_floor_m2`, % of the field), by_place (:func:`breakdown`)
    and with ``ideal`` ideal_overlap_pct and ideal_skip_pct (decided every ``ideal_step_s``
    [s], with ``foresight`` on the drive's own path); ``guidance``: the automatic sections
    with the drive's path as their guidance line; ``obstacle_m``: the laps round the
    obstacles that far off them [m] (None: the layout's :func:`obstacle_offset`)."""
    off = lap_offset(spec.layout, obstacle_m)
    args = (speed_kmh, rate_lha, resolution_m, overlap_pct)
    angle = pass_angle_for(boundary, spec.layout, overlap_pct, off)
    width = spec.layout.width_m
    auto = breakdown(boundary, section_coverage(boundary, spec, 'auto', *args,
                                                guidance=guidance, obstacle_m=off),
                     width, angle)
    manual = section_coverage(boundary, spec, 'manual', *args, obstacle_m=off).summary()
    floor = triangle_floor_m2(boundary, width, spec.layout.section_width_m(0), angle, off)
    out = {'area_ha': boundary.area / 1e4, 'pond': len(boundary.interiors) > 0,
           'overlap_pct': auto['overlap_pct'], 'skip_pct': auto['skip_pct'],
           'manual_overlap_pct': manual['overlap_pct'],
           'less_pct': 100.0 * (1.0 - auto['overlap_pct'] / manual['overlap_pct']),
           'meets': meets_goal(auto['overlap_pct'], auto['skip_pct'], manual['overlap_pct']),
           'floor_pct': 100.0 * floor / boundary.area}
    if ideal:
        s = section_coverage(boundary, spec, 'auto', *args, step_s=ideal_step_s,
                             foresight=foresight, guidance=guidance,
                             obstacle_m=off).summary()
        out['ideal_overlap_pct'], out['ideal_skip_pct'] = s['overlap_pct'], s['skip_pct']
    out['by_place'] = auto['by_place']
    return out


def _random(args, spec):
    rows = {}
    for name, boundary in random_fields(args.random, args.seed):
        rows[name] = field_goal(boundary, spec, args.speed_kmh, args.rate_lha,
                                args.resolution_m, args.overlap_pct, args.ideal,
                                args.ideal_step_s, not args.no_foresight,
                                not args.no_guidance, args.obstacle_m)
        if not args.json:
            r = rows[name]
            ideal = (f', ideal {r["ideal_overlap_pct"]:.3f} / {r["ideal_skip_pct"]:.3f} %'
                     if args.ideal else '')
            print(f'{name:18} {r["area_ha"]:.2f} ha: overlap {r["overlap_pct"]:.3f} %, '
                  f'skip {r["skip_pct"]:.3f} %, {r["less_pct"]:.0f} % less than manual '
                  f'({r["manual_overlap_pct"]:.2f} %), floor {r["floor_pct"]:.3f} %{ideal}: '
                  + ('met' if r['meets'] else 'NOT met'), flush=True)
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        print(f'{spec.name}: the goal met on {sum(r["meets"] for r in rows.values())} of '
              f'{len(rows)} fields')
    return 0


def main(argv=None):
    p = argparse.ArgumentParser(prog='python -m sprayer_sim.demos.field_cover',
                                description=__doc__.split('\n\n')[0])
    p.add_argument('--field', default='demo', help="'demo' or a boundary file")
    p.add_argument('--sprayer', default='seed_rig', help=f'one of {known_sprayers()} or a '
                   'YAML file')
    p.add_argument('--sections', choices=SECTION_MODES, default='auto')
    p.add_argument('--ideal', action='store_true', help='the ideal section control (the '
                   f'drive\'s own path, every {IDEAL_STEP_S} s)')
    p.add_argument('--ideal-step-s', type=float, default=None, help='with --ideal, the '
                   f'ideal\'s decision step [s] (default {IDEAL_STEP_S})')
    p.add_argument('--no-foresight', action='store_true', help='with --ideal, the ideal '
                   'reads its strips ahead on the arc of the last turn rate, as the '
                   'automatic sections do')
    p.add_argument('--no-guidance', action='store_true', help='the automatic sections '
                   'without the drive\'s path as their guidance line')
    p.add_argument('--speed-kmh', type=float, default=12.0)
    p.add_argument('--rate-lha', type=float, default=200.0)
    p.add_argument('--overlap-pct', type=float, default=FIELD_OVERLAP_PCT)
    p.add_argument('--resolution-m', type=float, default=FIELD_RESOLUTION_M)
    p.add_argument('--random', type=int, default=0, metavar='N',
                   help='the coverage goal on N made-up fields instead of --field')
    p.add_argument('--seed', type=int, default=0, help='the made-up fields\' seed')
    p.add_argument('--clearance-m', type=float, default=OBSTACLE_CLEARANCE_M,
                   help='the vehicle\'s centre at least this off an obstacle [m]: the lap '
                   'round it at the nearest section edge past it (default '
                   f'{OBSTACLE_CLEARANCE_M:g})')
    p.add_argument('--json', action='store_true')
    args = p.parse_args(argv)
    try:
        if not args.speed_kmh > 0.0:
            raise ValueError(f'--speed-kmh must be > 0, got {args.speed_kmh:g}')
        if not args.ideal and (args.ideal_step_s is not None or args.no_foresight):
            raise ValueError('--ideal-step-s and --no-foresight set the ideal: they need '
                             '--ideal')
        if args.no_guidance and args.ideal and not args.no_foresight:
            raise ValueError('--no-guidance with --ideal needs --no-foresight: the ideal '
                             'reads its strips ahead on the drive\'s own path')
        if args.ideal_step_s is None:
            args.ideal_step_s = IDEAL_STEP_S
        if not args.ideal_step_s > 0.0:
            raise ValueError(f'--ideal-step-s must be > 0, got {args.ideal_step_s:g}')
        if args.random < 0:
            raise ValueError(f'--random must be >= 0, got {args.random}')
        spec = load_sprayer(args.sprayer)
        args.obstacle_m = obstacle_offset(spec.layout, args.clearance_m)
        if args.random:
            return _random(args, spec)
        boundary = load_field(args.field, args.rate_lha)[0]
    except (ValueError, OSError) as exc:
        print(f'field_cover: {exc}', file=sys.stderr)
        return 2
    coverage = section_coverage(
        boundary, spec, 'auto' if args.ideal else args.sections, args.speed_kmh,
        args.rate_lha, args.resolution_m, args.overlap_pct,
        step_s=args.ideal_step_s if args.ideal else None,
        foresight=args.ideal and not args.no_foresight, guidance=not args.no_guidance,
        obstacle_m=args.obstacle_m)
    out = breakdown(boundary, coverage, spec.layout.width_m,
                    pass_angle_for(boundary, spec.layout, args.overlap_pct, args.obstacle_m))
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    print(f'{spec.name} on {args.field}: overlap {out["overlap_pct"]:.3f} %, '
          f'skip {out["skip_pct"]:.3f} %')
    for place, v in out['by_place'].items():
        print(f'  {place:24} overlap {v["overlap_pct"]:6.3f} %  skip {v["skip_pct"]:6.3f} %')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
