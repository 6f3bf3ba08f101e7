"""Where a field run's overlap and skip lie: the coverage the sections paint on the field's
plan (``section_coverage``, the same as ``sprayer-field-run`` paints, without the plant),
each cell of the field given a place by its distance to the boundary and the obstacles.

``python -m sprayer_sim.demos.field_cover --field demo --sprayer field_24m [--ideal]
[--sections auto|manual] [--overlap-pct 50] --json`` (docs/field-run.md). Places, for a
boom of width w, the first that holds:

* ``obstacle``: within 2 w of an obstacle (its lap, and the passes' ends against it);
* ``corners``: within 1.5 w of a corner of the boundary;
* ``headland``: within w of the boundary (the headland lap's band);
* ``pass ends``: within 2 w of it (the passes' ends against the headland's inner edge);
* ``between passes``: the rest.

A place at the boundary is split by its nearest side's angle to the passes: ``square``
(80° or more), ``slanted`` (point rows, 10° to 80°), ``along`` (under 10°, where the first
and the last pass lie). Shares in % of the field's area; the places' sum to the totals.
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
from sprayer_sim.scenarios.field_plan import pass_angle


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


def main(argv=None):
    p = argparse.ArgumentParser(prog='python -m sprayer_sim.demos.field_cover',
                                description=__doc__.split('\n\n')[0])
    p.add_argument('--field', default='demo', help="'demo' or a boundary file")
    p.add_argument('--sprayer', default='seed_rig', help=f'one of {known_sprayers()} or a '
                   'YAML file')
    p.add_argument('--sections', choices=SECTION_MODES, default='auto')
    p.add_argument('--ideal', action='store_true', help='the ideal section control (the '
                   f'drive\'s own path, every {IDEAL_STEP_S} s)')
    p.add_argument('--speed-kmh', type=float, default=12.0)
    p.add_argument('--rate-lha', type=float, default=200.0)
    p.add_argument('--overlap-pct', type=float, default=FIELD_OVERLAP_PCT)
    p.add_argument('--resolution-m', type=float, default=FIELD_RESOLUTION_M)
    p.add_argument('--json', action='store_true')
    args = p.parse_args(argv)
    try:
        if not args.speed_kmh > 0.0:
            raise ValueError(f'--speed-kmh must be > 0, got {args.speed_kmh:g}')
        boundary = load_field(args.field, args.rate_lha)[0]
        spec = load_sprayer(args.sprayer)
    except (ValueError, OSError) as exc:
        print(f'field_cover: {exc}', file=sys.stderr)
        return 2
    coverage = section_coverage(
        boundary, spec, 'auto' if args.ideal else args.sections, args.speed_kmh,
        args.rate_lha, args.resolution_m, args.overlap_pct,
        step_s=IDEAL_STEP_S if args.ideal else None, foresight=args.ideal)
    out = breakdown(boundary, coverage, spec.layout.width_m, pass_angle(boundary))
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
