"""The coverage map: what the boom has sprayed so far, as a raster over the field, and the
field boundary it is kept against.

**Frame.** The local metric frame of the prescription map (x east, y north, metres; REP 103),
heading from x counter-clockwise. **Raster.** A :class:`CoverageGrid` of square cells
``resolution_m`` wide over the boundary's bounds plus a margin; each cell holds how many times
it was sprayed (uint8, saturating at 255). A cell is sprayed by a sweep when its centre lies
inside the swept rectangle, half-open along the track ([0, L)) and across each section
([right edge, left edge)), so consecutive sweeps and adjacent sections tile without counting a
cell twice. Outside the grid nothing is recorded and every point counts as outside the field.

Saved as ``.npz`` with its grid (:meth:`CoverageMap.save`); :meth:`CoverageMap.load` refuses a
file of another grid, with the reason. ROS-free.
"""

from dataclasses import astuple, dataclass
import math
import os

import geojson
import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon, shape
from shapely.validation import explain_validity

from sprayer_control.rate.prescription import _looks_like_lonlat, crs_problem


def boundary_from_geojson(path):
    """The field boundary of the GeoJSON file ``path``, in the local frame [m]: a Polygon
    (holes are obstacles) or a MultiPolygon, as a geometry, a Feature or the first Feature of
    a FeatureCollection. Raises ValueError naming the file for anything else (lon/lat
    included: project it first)."""
    where = f'field boundary {path}'
    try:
        with open(path, encoding='utf-8') as f:
            data = geojson.load(f, object_hook=None)
    except OSError as exc:
        raise ValueError(f'{where}: cannot read it ({exc.strerror or exc})') from exc
    except ValueError as exc:
        raise ValueError(f'{where}: not JSON ({exc})') from exc
    problem = crs_problem(data.get('crs')) if isinstance(data, dict) else None
    if problem:
        raise ValueError(f'{where}: {problem}; coordinates must be metres in the local frame')
    if isinstance(data, dict) and data.get('type') == 'FeatureCollection':
        data = (data.get('features') or [None])[0]
    if isinstance(data, dict) and data.get('type') == 'Feature':
        data = data.get('geometry')
    try:
        geom = shape(data)
    except Exception as exc:       # shapely raises several types for a bad mapping
        raise ValueError(f'{where}: not a GeoJSON geometry ({exc!r})') from exc
    if not isinstance(geom, (Polygon, MultiPolygon)) or geom.is_empty or geom.area <= 0.0:
        raise ValueError(f'{where}: a boundary must be a Polygon or MultiPolygon with an area, '
                         f'got {geom.geom_type}')
    if not geom.is_valid:
        raise ValueError(f'{where}: invalid polygon ({explain_validity(geom)})')
    if _looks_like_lonlat([geom]):
        raise ValueError(f'{where}: the coordinates look like longitude/latitude degrees; '
                         f'they must be metres in the local frame (x east, y north)')
    return geom


@dataclass(frozen=True)
class CoverageGrid:
    """x0_m, y0_m: the lower-left corner of cell (0, 0) [m]; resolution_m: cell size [m];
    nx, ny: cells along x and y."""

    x0_m: float
    y0_m: float
    resolution_m: float
    nx: int
    ny: int

    @classmethod
    def around(cls, geometry, resolution_m, margin_m=0.0):
        """The grid over ``geometry``'s bounds plus ``margin_m`` on every side, its corner on
        a multiple of the resolution (so the same field gives the same grid)."""
        if not (math.isfinite(resolution_m) and resolution_m > 0.0):
            raise ValueError(f'the coverage resolution must be > 0 m, got {resolution_m}')
        xmin, ymin, xmax, ymax = geometry.bounds
        x0 = math.floor((xmin - margin_m) / resolution_m) * resolution_m
        y0 = math.floor((ymin - margin_m) / resolution_m) * resolution_m
        nx = int(math.ceil((xmax + margin_m - x0) / resolution_m))
        ny = int(math.ceil((ymax + margin_m - y0) / resolution_m))
        if nx * ny > 100_000_000:
            raise ValueError(f'a coverage raster of {nx} x {ny} cells at {resolution_m:g} m is '
                             f'too large: use a coarser resolution')
        return cls(float(x0), float(y0), float(resolution_m), nx, ny)

    def centres(self):
        """Cell centres: (x, y), each shape (ny, nx) [m]."""
        r = self.resolution_m
        return np.meshgrid(self.x0_m + (np.arange(self.nx) + 0.5) * r,
                           self.y0_m + (np.arange(self.ny) + 0.5) * r)

    def cells(self, x_m, y_m):
        """(row, column, inside the grid) of points (arrays of the same shape)."""
        col = np.floor((np.asarray(x_m) - self.x0_m) / self.resolution_m).astype(np.int64)
        row = np.floor((np.asarray(y_m) - self.y0_m) / self.resolution_m).astype(np.int64)
        inside = (col >= 0) & (col < self.nx) & (row >= 0) & (row < self.ny)
        return np.where(inside, row, 0), np.where(inside, col, 0), inside


class CoverageMap:
    """What was sprayed over ``grid`` (:class:`CoverageGrid`), and which cells lie in the
    field ``boundary`` (a shapely polygon; None: every cell does)."""

    def __init__(self, grid, boundary=None):
        self.grid = grid
        self.counts = np.zeros((grid.ny, grid.nx), dtype=np.uint8)
        if boundary is None:
            self.in_field = np.ones_like(self.counts, dtype=bool)
        else:
            x, y = grid.centres()
            self.in_field = shapely.contains_xy(boundary, x, y)

    @classmethod
    def for_boundary(cls, boundary, resolution_m, margin_m):
        """An empty map of ``boundary`` at ``resolution_m`` with ``margin_m`` around it [m]."""
        return cls(CoverageGrid.around(boundary, resolution_m, margin_m), boundary)

    def sweep(self, x0_m, y0_m, x1_m, y1_m, heading_rad, left_m, right_m,
              heading1_rad=None):
        """Count the area the boom's spraying stretch [right_m, left_m) across (left of the
        centre positive [m]; sequences for several stretches) sweeps from the boom centre at
        (x0, y0) across ``heading_rad`` to (x1, y1) across ``heading1_rad`` (None: the same)
        [m, rad]: between the boom's line at the start, included, and at the end, excluded,
        each point across the boom line turned and moved in proportion between the two (on a
        turn the outer end sweeps more than the inner; a stretch inside the turning centre
        sweeps back). A cell swept by several stretches counts once."""
        left = np.atleast_1d(np.asarray(left_m, dtype=float))
        right = np.atleast_1d(np.asarray(right_m, dtype=float))
        h0 = float(heading_rad)
        h1 = h0 if heading1_rad is None else h0 + math.remainder(heading1_rad - h0, math.tau)
        if left.size == 0 or (x0_m == x1_m and y0_m == y1_m and h0 == h1):
            return
        lo, hi = float(right.min()), float(left.max())
        ends = ((x0_m, y0_m, h0), (x1_m, y1_m, h1))
        corners = np.array([(x - b * math.sin(h), y + b * math.cos(h))
                            for x, y, h in ends for b in (lo, hi)])
        g = self.grid
        c0 = max(int(math.floor((corners[:, 0].min() - g.x0_m) / g.resolution_m)), 0)
        c1 = min(int(math.ceil((corners[:, 0].max() - g.x0_m) / g.resolution_m)) + 1, g.nx)
        r0 = max(int(math.floor((corners[:, 1].min() - g.y0_m) / g.resolution_m)), 0)
        r1 = min(int(math.ceil((corners[:, 1].max() - g.y0_m) / g.resolution_m)) + 1, g.ny)
        if c0 >= c1 or r0 >= r1:
            return
        px, py = np.meshgrid(g.x0_m + (np.arange(c0, c1) + 0.5) * g.resolution_m,
                             g.y0_m + (np.arange(r0, r1) + 0.5) * g.resolution_m)
        # Along: ahead of the start line and behind the end line (each square to its
        # heading); or, beyond a turn's centre, the other way round.
        s0 = (px - x0_m) * math.cos(h0) + (py - y0_m) * math.sin(h0)
        s1 = (px - x1_m) * math.cos(h1) + (py - y1_m) * math.sin(h1)
        hit = ((s0 >= 0.0) & (s1 < 0.0)) | ((s0 < 0.0) & (s1 >= 0.0))
        with np.errstate(divide='ignore', invalid='ignore'):
            f = np.where(hit, s0 / (s0 - s1), 0.0)
        # Across: from the boom line at that share of the way, turned by that share.
        h = h0 + f * (h1 - h0)
        across = ((px - x0_m - f * (x1_m - x0_m)) * -np.sin(h) +
                  (py - y0_m - f * (y1_m - y0_m)) * np.cos(h))
        lateral = np.zeros_like(hit)
        for lt, rt in zip(left, right):
            lateral |= (across >= rt) & (across < lt)
        hit &= lateral
        block = self.counts[r0:r1, c0:c1]
        block[hit & (block < 255)] += 1

    def covered(self, x_m, y_m):
        """True where points (arrays) were sprayed at least once; False outside the grid."""
        row, col, inside = self.grid.cells(x_m, y_m)
        return inside & (self.counts[row, col] > 0)

    def in_boundary(self, x_m, y_m):
        """True where points (arrays) lie in a cell of the field."""
        row, col, inside = self.grid.cells(x_m, y_m)
        return inside & self.in_field[row, col]

    def sprayed_or_outside(self, x_m, y_m):
        """True where points (arrays) were sprayed or lie outside the field (outside the
        grid included): ``covered | ~in_boundary``, the points' cells found once."""
        row, col, inside = self.grid.cells(x_m, y_m)
        return ~inside | (self.counts[row, col] > 0) | ~self.in_field[row, col]

    def summary(self):
        """{field_m2, sprayed_m2, skip_pct, overlap_pct, outside_pct}: the field's area, the
        area sprayed in it, the share of the field never sprayed, sprayed twice or more, and
        the area sprayed outside the field, each in % of the field's area (from the
        raster)."""
        cell = self.grid.resolution_m ** 2
        field = self.in_field.sum() * cell
        c = self.counts
        return {'field_m2': float(field),
                'sprayed_m2': float(((c > 0) & self.in_field).sum() * cell),
                'skip_pct': float(100.0 * ((c == 0) & self.in_field).sum() * cell / field),
                'overlap_pct': float(100.0 * ((c >= 2) & self.in_field).sum() * cell / field),
                'outside_pct': float(100.0 * ((c > 0) & ~self.in_field).sum() * cell / field)}

    def save(self, path):
        """Write the counts and the grid to ``path`` (.npz), atomically."""
        tmp = f'{path}.tmp.npz'
        np.savez_compressed(tmp, counts=self.counts, grid=np.array(astuple(self.grid)))
        os.replace(tmp, path)

    def restore(self, path):
        """Read the counts saved at ``path`` into this map. Raises ValueError with the reason
        when the file cannot be read or holds another grid (another field, origin or
        resolution)."""
        try:
            with np.load(path) as data:
                counts, saved = data['counts'], data['grid']
        except (OSError, ValueError, KeyError) as exc:
            raise ValueError(f'coverage map {path}: cannot read it ({exc})') from exc
        grid = CoverageGrid(float(saved[0]), float(saved[1]), float(saved[2]), int(saved[3]),
                            int(saved[4]))
        if grid != self.grid or counts.shape != self.counts.shape:
            raise ValueError(f'coverage map {path}: saved on another grid ({_describe(grid)}), '
                             f'not this field\'s ({_describe(self.grid)}); delete it or point '
                             f'coverage_file elsewhere to start the field anew')
        self.counts[...] = counts


def _describe(grid):
    return (f'corner ({grid.x0_m:g}, {grid.y0_m:g}) m, {grid.resolution_m:g} m cells, '
            f'{grid.nx} x {grid.ny}')
