"""Made-up fields no test has seen: seeded random boundaries for measuring the section control
on fields the plan and the rule were not tuned on.

ROS-free, with shapely. Local metric frame, x east, y north [m].

:func:`random_field` draws an irregular field: a star-shaped polygon of 5 to 8 corners at
random angles round its centre, each at a random distance (0.7 to 1.3 of the mean), scaled
to an area drawn in ``area_ha``; its sides fall at any angle to the passes, so most are
slanted to them (point rows). With ``pond`` an obstacle is cut out of it: a quadrilateral of
15 to 30 m across, turned at random, at least ``POND_CLEARANCE_M`` from the boundary.
:func:`random_fields` gives ``n`` of them from one seed, every second one with a pond.
"""

import math

import numpy as np
import shapely
from shapely.geometry import Polygon

#: The fields' area range [ha].
AREA_HA = (2.0, 3.0)
#: A pond's nearest point to the boundary at least this [m]: the boundary's lap and the
#: pond's own (a 24 m boom's, a width each) do not touch.
POND_CLEARANCE_M = 50.0
#: A pond's size across [m], and its corners' jitter (a share of the half size).
POND_SIZE_M = (15.0, 30.0)
_POND_JITTER = 0.2
#: Boundaries drawn for a field with a pond until one has room for it.
POND_ATTEMPTS = 20


def random_field(seed, area_ha=AREA_HA, pond=False):
    """A made-up field from ``seed`` (an int): a shapely Polygon [m] of an area drawn
    uniformly in ``area_ha`` [ha], with a pond (a hole) when ``pond``. A boundary that
    leaves no room for the pond (a narrow one) is drawn again from the same generator, up
    to :data:`POND_ATTEMPTS` times; ValueError when none does (an area too small)."""
    rng = np.random.default_rng(seed)
    for _ in range(POND_ATTEMPTS if pond else 1):
        ring, field = _boundary(rng, area_ha)
        if not pond:
            return field
        # The pond's centre that far in that its farthest corner keeps the clearance.
        room = field.buffer(-POND_CLEARANCE_M - POND_SIZE_M[1] / 2.0 * (1.0 + _POND_JITTER))
        if not room.is_empty:
            break
    else:
        raise ValueError(f'{POND_ATTEMPTS} fields of {area_ha[0]:g}-{area_ha[1]:g} ha left '
                         f'no room for a pond {POND_CLEARANCE_M:g} m off the boundary')
    x0, y0, x1, y1 = room.bounds
    while True:
        centre = (rng.uniform(x0, x1), rng.uniform(y0, y1))
        if room.contains(shapely.Point(centre)):
            break
    size = rng.uniform(*POND_SIZE_M)
    turn = rng.uniform(0.0, math.tau)
    # A quadrilateral: four corners round the centre, each half the size out, jittered.
    a = turn + math.pi / 2.0 * np.arange(4) + rng.uniform(-0.3, 0.3, 4)
    r = size / 2.0 * rng.uniform(1.0 - _POND_JITTER, 1.0 + _POND_JITTER, 4)
    hole = np.column_stack((centre[0] + r * np.cos(a), centre[1] + r * np.sin(a)))
    return Polygon(ring, [hole])


def _boundary(rng, area_ha):
    """(ring, Polygon): one star-shaped boundary drawn from ``rng``."""
    n = int(rng.integers(5, 9))
    # Angles at least a third of the mean gap apart: no side shorter than a few metres.
    gaps = rng.uniform(1.0 / 3.0, 5.0 / 3.0, n)
    angles = np.cumsum(gaps / gaps.sum() * math.tau) + rng.uniform(0.0, math.tau)
    radii = rng.uniform(0.7, 1.3, n)
    ring = np.column_stack((radii * np.cos(angles), radii * np.sin(angles)))
    area_m2 = rng.uniform(*area_ha) * 1e4
    ring *= math.sqrt(area_m2 / Polygon(ring).area)
    return ring, Polygon(ring)


def random_fields(n, seed=0, area_ha=AREA_HA):
    """``n`` made-up fields from ``seed``: [(name, Polygon)], the k-th drawn from seed
    ``seed · 1000 + k`` (a field does not change with ``n``), those with odd k with a
    pond."""
    out = []
    for k in range(int(n)):
        pond = k % 2 == 1
        name = f'random {seed}-{k}' + (' (pond)' if pond else '')
        out.append((name, random_field(seed * 1000 + k, area_ha, pond)))
    return out
