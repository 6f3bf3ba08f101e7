"""``sprayer-field-run``: a whole field sprayed in simulation, scored by coverage and dose.

The headland laps and the passes planned over the boundary, driven with their turns at one
speed, the sections automatic or manual, the rate controller (the flow GPC with preview and
the feedforward) on the physical sprayer (sprayer_sim/loops/field_run.py;
docs/field-run.md).

``--field demo`` is the shipped made-up field with its made-up prescription; ``--field
FILE`` a boundary in GeoJSON (local metres, or WGS 84 lon/lat: projected around the centre
of its bounds), a shapefile (``.shp`` with its ``.prj``) or ISO 11783-10 task data (a folder
or its TASKDATA.XML), and the file's prescription when it has one (rate_lha zones, an
ISO-XML task's treatment zones), else ``--rate-lha`` everywhere.

``--json`` prints area_ha, overlap_pct and skip_pct (of the field's area, from the coverage
raster), outside_pct, volume_l (what the nozzles passed), within_10_pct and dose_cv_pct
(over the sprayed area, against the prescription under it), and with ``--sections auto``
saved_l, the volume saved against the same field with manual sections (the operator
switching the whole boom off at the turns only; the manual run is made too), and the ideal
section control's ideal_overlap_pct, ideal_skip_pct and ideal_outside_pct (the same sections
with perfect foresight and timing: their floor on this plan, ``ideal_coverage``). The dose
ideal of the run beside its within_10_pct and dose_cv_pct, as ``sprayer-field-pass`` reports
it: ideal_within_5_pct, ideal_within_10_pct, ideal_dose_cv_pct (a valve limited only by its
travel rate, causal), the same with ideal_preview_ (the known future), and gap_10_pts (the
known-future ideal minus the controller), on the same drive, section commands and plant;
``--plan-ideal`` adds the ideal re-planned over its horizon that knows every planned switch
(ideal_plan_within_10_pct, ...) and the one that knows each switch from its command only
(ideal_no_plan_...): what the planned switches can add at best.
``--no-section-plan``: the rate controller without the planned switches ahead;
``--no-guidance``: the section control without the drive's path as its guidance line (the
strips ahead on the arc of the last turn rate, a machine without autosteer);
``--overlap-pct``: the section control's setting (default 70, the node's). ``--out DIR``
writes coverage.png, dose.png and the as-applied record as as_applied.geojson (WGS 84),
as_applied.shp and the ISO-XML folder as_applied_taskdata/ (a local field is placed at
``--origin``). A bad file is one line on stderr and exit 2.
"""

import argparse
import json
import math
import os
import sys

import numpy as np

from sprayer_control.cli.output import check_output_dir
from sprayer_control.common.figures import save_figure, subplots
from sprayer_control.field.geodesy import LocalFrame
from sprayer_control.rate.farm_files import read_boundary, read_prescription, write_as_applied
from sprayer_sim.loops.field_run import (FIELD_OVERLAP_PCT, FIELD_RESOLUTION_M,
                                         ideal_coverage, run_field, SECTION_MODES)
from sprayer_sim.plants.sprayer import known_sprayers
from sprayer_sim.scenarios.field_plan import DEMO_FIELD, DEMO_PRESCRIPTION

#: Where a field in local metres is placed for the WGS 84 exports unless --origin says
#: otherwise (lat, lon) [deg]: made up.
DEFAULT_ORIGIN = (48.0, 11.0)


def load_field(path, rate_lha=200.0):
    """(boundary polygon [m], prescription or None, frame or None) of ``path`` ('demo' for
    the shipped field): a local file in its own metres, a WGS 84 one projected around the
    centre of its bounds. ValueError with the reason when it cannot be read."""
    if path == 'demo':
        return (read_boundary(DEMO_FIELD).polygon,
                read_prescription(DEMO_PRESCRIPTION, default_rate_lha=rate_lha), None)
    try:
        frame, boundary = None, read_boundary(path)
    except ValueError as local_error:
        # Not local metres: readable in a frame (WGS 84 or a CRS pyproj shifts), or the
        # local reading's reason stands.
        frame = LocalFrame(0.0, 0.0)
        try:
            read_boundary(path, frame)
        except ValueError:
            raise local_error from None
        # Twice: the second time in a frame at the field, its bounds then in metres.
        for _ in range(2):
            x0, y0, x1, y1 = read_boundary(path, frame).polygon.bounds
            lon, lat = frame.to_wgs84((x0 + x1) / 2.0, (y0 + y1) / 2.0)
            frame = LocalFrame(float(lat), float(lon))
        boundary = read_boundary(path, frame)
    try:
        prescription = read_prescription(path, frame, default_rate_lha=rate_lha)
    except ValueError:
        prescription = None           # a boundary without rates: the target everywhere
    if prescription is not None and not any(r > 0.0 for _, r in prescription.zones):
        prescription = None
    return boundary.polygon, prescription, frame


def plot_coverage(coverage, path, title):
    """A PNG of the coverage raster: not sprayed, once, twice or more, in the field; grey
    outside it."""
    from matplotlib.colors import ListedColormap
    g = coverage.grid
    counts = np.minimum(coverage.counts, 3).astype(float)
    img = np.where(coverage.in_field, counts, np.nan)
    fig, ax = subplots(figsize=(8, 5.5))
    cmap = ListedColormap(['#d62728', '#9ecae1', '#fdae6b', '#7f2704']).with_extremes(
        bad='#eeeeee')
    im = ax.imshow(img, origin='lower', cmap=cmap, vmin=-0.5, vmax=3.5,
                   interpolation='nearest',
                   extent=(g.x0_m, g.x0_m + g.nx * g.resolution_m, g.y0_m,
                           g.y0_m + g.ny * g.resolution_m))
    bar = fig.colorbar(im, ax=ax, ticks=[0, 1, 2, 3])
    bar.ax.set_yticklabels(['skip', 'once', 'twice', '3+'])
    ax.set_xlabel('x east [m]')
    ax.set_ylabel('y north [m]')
    ax.set_title(title)
    save_figure(fig, path)


def _clean(value):
    if isinstance(value, float):
        return None if math.isnan(value) else round(value, 3)
    return value


def main(argv=None):
    p = argparse.ArgumentParser(prog='sprayer-field-run', description=__doc__.split('\n\n')[0])
    p.add_argument('--field', default='demo', help="'demo' or a boundary file (GeoJSON, "
                   "shapefile, ISO-XML task data)")
    p.add_argument('--sprayer', default='seed_rig', help=f'one of {known_sprayers()} or a '
                   'YAML file')
    p.add_argument('--sections', choices=SECTION_MODES, default='auto')
    p.add_argument('--speed-kmh', type=float, default=12.0)
    p.add_argument('--seed', type=int, default=0, help='the flowmeter noise\'s seed')
    p.add_argument('--rate-lha', type=float, default=200.0,
                   help='the rate where no prescription says [l/ha]')
    p.add_argument('--no-section-plan', action='store_true',
                   help='the rate controller without the planned switches ahead')
    p.add_argument('--no-guidance', action='store_true',
                   help='the section control without the drive\'s path (the strips ahead '
                   'on the arc of the last turn rate)')
    p.add_argument('--plan-ideal', action='store_true',
                   help='also the ideal re-planned over its horizon with and without the '
                   'planned switches (ideal_plan_*, ideal_no_plan_*; slower)')
    p.add_argument('--overlap-pct', type=float, default=FIELD_OVERLAP_PCT,
                   help='the section control\'s overlap setting [%%]')
    p.add_argument('--resolution-m', type=float, default=FIELD_RESOLUTION_M,
                   help='the coverage raster\'s cell [m]')
    p.add_argument('--origin', default=None, help='LAT,LON [deg] of a local field\'s origin '
                   f'for the exports (default {DEFAULT_ORIGIN[0]},{DEFAULT_ORIGIN[1]}, made up)')
    p.add_argument('--out', default=None, help='write the maps and as-applied files here')
    p.add_argument('--json', action='store_true')
    args = p.parse_args(argv)
    try:
        check_output_dir(args.out)
        if not args.speed_kmh > 0.0:
            raise ValueError(f'--speed-kmh must be > 0, got {args.speed_kmh:g}')
        boundary, prescription, frame = load_field(args.field, args.rate_lha)
        if frame is None:
            origin = DEFAULT_ORIGIN if args.origin is None else tuple(
                float(v) for v in args.origin.split(','))
            frame = LocalFrame(*origin)
    except (ValueError, OSError) as exc:
        print(f'sprayer-field-run: {exc}', file=sys.stderr)
        return 2
    kwargs = dict(sprayer=args.sprayer, speed_kmh=args.speed_kmh, seed=args.seed,
                  prescription=prescription, rate_lha=args.rate_lha,
                  section_plan=not args.no_section_plan, resolution_m=args.resolution_m,
                  overlap_pct=args.overlap_pct, guidance=not args.no_guidance)
    run = run_field(boundary, sections=args.sections, ideal=True,
                    plan_ideal=args.plan_ideal, **kwargs)
    figures = dict(run.figures)
    if args.sections == 'auto':
        manual = run_field(boundary, sections='manual', **kwargs)
        figures['saved_l'] = manual.figures['volume_l'] - figures['volume_l']
        figures['manual_overlap_pct'] = manual.figures['overlap_pct']
        figures['manual_skip_pct'] = manual.figures['skip_pct']
        figures['manual_within_10_pct'] = manual.figures['within_10_pct']
        figures['manual_dose_cv_pct'] = manual.figures['dose_cv_pct']
        ideal = ideal_coverage(boundary, kwargs['sprayer'], kwargs['speed_kmh'],
                               kwargs['rate_lha'], kwargs['resolution_m'],
                               args.overlap_pct).summary()
        for key in ('overlap_pct', 'skip_pct', 'outside_pct'):
            figures[f'ideal_{key}'] = ideal[key]
    else:
        figures['saved_l'] = 0.0
    figures['prescription'] = prescription is not None
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        label = f'{figures["sprayer"]}, {args.sections} sections, {args.speed_kmh:g} km/h'
        plot_coverage(run.coverage, os.path.join(args.out, 'coverage.png'), label)
        run.result.record.plot_dose_map(os.path.join(args.out, 'dose.png'), label)
        for name, kind in (('as_applied.geojson', 'geojson'), ('as_applied.shp', 'shapefile'),
                           ('as_applied_taskdata', 'isoxml')):
            write_as_applied(run.result.record, os.path.join(args.out, name), frame, kind)
    if args.json:
        print(json.dumps({k: _clean(v) for k, v in figures.items()}, indent=1))
        return 0
    print(f'{figures["sprayer"]} on {args.field}: {figures["area_ha"]:.3f} ha, '
          f'{args.sections} sections at {args.speed_kmh:g} km/h')
    for key in ('overlap_pct', 'skip_pct', 'outside_pct', 'volume_l', 'saved_l',
                'within_10_pct', 'dose_cv_pct'):
        print(f'  {key:15} {figures[key]:10.2f}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
