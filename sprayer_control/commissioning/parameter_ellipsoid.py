"""A design's limits over every plant of a parameter ellipsoid, solved over the parameters
rather than sampled.

An identification gives the estimate θ̂ = [a1.., b1..] of a :class:`~sprayer_control.flow.
model.PolyModel` and its covariance; the plants the record allows at confidence LEVEL are
``θ = θ̂ + E x`` with ``||x|| <= r``, E the covariance's square root (its range: a known
integrator has no free direction) and r = sqrt(chi2_p(LEVEL)). At a fixed frequency the
loop broken at the valve is ``L = F_r B(θ) z^-d / (C_den A(θ))`` (:mod:`~sprayer_control.
flow.psf`), B and A affine in θ. The limits of :class:`~sprayer_control.commissioning.
design_rules.CheckLimits` are a region F that L must avoid at every frequency:

* the modulus margin m: the disc ``|1 + L| < m``;
* the gain margin g (a factor g on L, and 1/g for a loop that integrates twice): the segment
  ``L ∈ [-g, -1/g]`` (``k L = -1`` with k in [1/g, g]);
* the phase margin φ: the arc ``L = -e^{jψ}``, ``|ψ| <= φ`` (a rotation of up to φ to -1).

``L(θ) = f`` is one complex linear equation in x, ``h x = -g0`` with
``g0 = F_r B(θ̂) - f C_den A(θ̂)``, so the smallest ``||x||`` that puts L on f is the
minimum-norm solution of two real equations: ``rhsᵀ (M Mᵀ)⁻¹ rhs`` with M = [Re h; Im h]
(a 2x2 solve). The smallest of it over F and the frequencies is the radius r* of the
largest ellipsoid (of this shape) on which the limits hold; the design meets them on every
plant of the LEVEL set iff r* > r and the nominal loop is stable. F is connected and the
image of the ellipsoid at one frequency is connected, so a set whose nominal L is outside F
reaches F only through its edge: r* is the minimum over F's edge, taken on a grid (the
disc's circle every 2°, the segment every 1 % of gain, the arc every 0.5°) and on the
frequency grid of :func:`~sprayer_control.flow.robustness.bound_grid`, then refined from the
grid's smallest by a bounded scalar search in frequency at that point of F. Exact in the
parameters (no plant of the set is left between samples), it is sampled along F's edge:
r* can be above the true minimum by what a point of F between two grid points is nearer.
With the loop stable at θ̂ and ``1 + L != 0`` everywhere on the set (``-1`` is in F)
every plant of the set has a stable loop (zero exclusion: the characteristic polynomial's
constant term is 1, its roots move continuously with θ).

The set is cut to half-spaces in θ that every stable sampled flow plant meets
(:func:`plant_cuts`): ``A(z = -1) >= 1`` (each root of A in the right half of the z-plane)
and ``A(1) >= 0`` (``A'(1) >= 0`` beside a known integrator). A record whose input has
little power near Nyquist (a PRBS held 2 samples has none at π/Ts) leaves A(-1) loose, and
the ellipsoid then reaches plants with a root near z = -1 whose gain at Nyquist is many
times the plant's; a near-cancelling pole and zero at z = 1 leaves A(1) loose, and it
reaches plants with a second root past 1. No tuning meets a gain margin on those, and
neither is a flow plant. With the cuts the smallest ``||x||`` is that of the minimum-norm
solution with each set of cuts active in turn (the Schur complement of the 2x2 solve), the
smallest that meets the others. A cut the estimate itself does not meet is moved out to
the estimate. Otherwise this is
the whole ellipsoid, the plants with a root outside the unit circle included (the
identification scores those -inf: the record does not allow them); a sampled set drops
them, the bound does not, and is conservative by that much.

The plants the record allows are those whose prediction-error cost on the record is
within the chi-square bound of the minimum, ``N log(V(θ) / V(θ̂)) <= k chi2_p(LEVEL)``
(the likelihood ratio of Gaussian one-step errors, the noise model fitted again for each
plant; k the covariance's scale; Ljung, System Identification, 2nd ed. 1999, ch. 9), of
which the ellipsoid is the second-order picture about θ̂ (the prediction-error
uncertainty set of Bombois, Gevers, Scorletti and Anderson, Automatica 37(10), 2001). Where
the cost rises faster than its second-order picture (a near-cancelling pole and zero, a
pole the record cannot place) the ellipsoid reaches plants the record rules out, and a
design that meets the limits on every plant the record allows is refused.
:func:`check_allowed` scores the nearest plant on the limits on the record; one the
record rules out is cut away with the part of the set beyond the plane tangent to the
record's region where the segment from θ̂ to it leaves the region (:func:`record_cut`),
and the bound runs again over the ellipsoid with its cuts (the minimum-norm solution with
each set of active cuts, at most :data:`RECORD_CUTS` from the record), until the nearest
plant is one the record allows (the design misses) or none is left (it meets the limits
on every plant of the set the record does not rule out). The tangent planes bound the
region where it is convex, as its second-order picture is; the set is not widened where
the record's region reaches past the ellipsoid.
"""

from dataclasses import dataclass, field, replace
import itertools
import math

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.stats import chi2

from sprayer_control.flow.model import PolyModel
from sprayer_control.flow.psf import PsfStructure
from sprayer_control.flow.robustness import bound_grid

#: Spacing of the limits' edge on which r* is taken: the modulus circle [rad], the gain
#: segment [relative gain], the phase arc [rad].
CIRCLE_STEP_RAD = math.radians(2.0)
GAIN_STEP = 0.01
ARC_STEP_RAD = math.radians(0.5)
#: Frequencies per part of the grid (:func:`bound_grid`) on which r* is searched before
#: the refinement.
GRID_POINTS = 150
#: The grid's local minima (of r* over F's edge) refined by the scalar search.
REFINED_MINIMA = 3


@dataclass(frozen=True)
class ParameterEllipsoid:
    """``θ = theta + axes x``, ``||x|| <= radius``: the plants a record allows.

    theta: [a1.. a_na, b1.. b_nb] of the estimate, shape (na + nb,); axes: shape
    (na + nb, p), the covariance's square root on its range (p its rank); radius:
    sqrt(chi2_p(level)); delay, sample_time_s: those of the model (B from z^0 is
    ``(0, b1, ..)`` behind ``delay`` samples); level: the confidence; cuts: the half-spaces
    in θ the set is cut to (:func:`plant_cuts`, and those :func:`check_allowed` learns
    from the record; in x: :meth:`cut_in_x`); record: the record's cost of a plant (an
    object with ``radius2(θ)``, the likelihood ratio in the units of radius², and
    ``gradient(θ)``, its gradient, shape (len(θ),):
    :class:`~sprayer_control.commissioning.identification.RecordLikelihood`), None for the
    ellipsoid alone."""

    theta: np.ndarray
    axes: np.ndarray
    radius: float
    na: int
    delay: int
    sample_time_s: float
    level: float
    cuts: tuple = ()
    record: object = field(default=None, repr=False, compare=False)

    @classmethod
    def of(cls, model, cov, level, cut=True, record=None):
        """The ``level`` ellipsoid of ``model`` (a PolyModel, the estimate) with the
        covariance ``cov`` of [a1.., b1..] (already scaled); ``cut``: cut to the plants
        that can be stable and sampled flow plants (:func:`plant_cuts`); ``record``: the
        record's cost of its plants (the class docstring)."""
        cov = np.asarray(cov, float)
        values, vectors = np.linalg.eigh(0.5 * (cov + cov.T))
        keep = values > 1e-12 * max(float(np.max(values)), 1e-300)
        p = int(np.sum(keep))
        theta = np.concatenate([model.a[1:], model.b[1:]])
        if theta.size != cov.shape[0]:
            raise ValueError(f'the covariance is {cov.shape[0]} x {cov.shape[0]} but the '
                             f'model has {theta.size} parameters')
        radius = float(np.sqrt(chi2.ppf(level, p))) if p else 0.0
        axes = vectors[:, keep] * np.sqrt(values[keep])
        na = len(model.a) - 1
        return cls(theta=theta, axes=axes, radius=radius, na=na, delay=model.delay,
                   sample_time_s=model.sample_time_s, level=float(level),
                   cuts=plant_cuts(theta, axes, na) if cut else (), record=record)

    def cut_in_x(self):
        """(normals, offsets): the cuts as ``normals x >= offsets`` in x, shapes (J, p) and
        (J,)."""
        if not self.cuts:
            return np.zeros((0, self.rank)), np.zeros(0)
        normals = np.array([c for _, c, _ in self.cuts])
        offsets = np.array([e for _, _, e in self.cuts])
        return normals @ self.axes, offsets - normals @ self.theta

    @property
    def rank(self):
        return int(self.axes.shape[1])

    def model(self, x):
        """The PolyModel at ``theta + axes x``."""
        t = self.theta + self.axes @ np.asarray(x, float)
        return PolyModel((1.0,) + tuple(t[:self.na]), (0.0,) + tuple(t[self.na:]),
                         self.delay, self.sample_time_s)

    def mahalanobis(self, model):
        """``||x||`` of ``model`` (same structure): its distance from the estimate in the
        units of ``radius`` (inf when it is off the ellipsoid's range)."""
        d = np.concatenate([model.a[1:], model.b[1:]]) - self.theta
        x, *_ = np.linalg.lstsq(self.axes, d, rcond=None)
        if np.linalg.norm(self.axes @ x - d) > 1e-9 * max(1.0, np.linalg.norm(d)):
            return math.inf
        return float(np.linalg.norm(x))


#: A known integrator's A(1) = 0, and no direction of the set moves it, to within this.
CUT_TOL = 1e-9


def plant_cuts(theta, axes, na):
    """The half-spaces ``c θ >= e`` (tuples (name, c, e), c of shape (len(theta),)) the
    plants of the set are cut to, each moved out to the estimate when the estimate is on
    its wrong side (the set must hold the estimate, whose loop is the one checked stable:
    an estimate with a root near -1, or its integrator just past 1, is cut at its own
    A(-1) or A(1)):

    * ``A(-1) >= 1``: every root of A in the right half of the z-plane meets it
      (``|1 + p| >= 1`` for each such root p), as a flow plant sampled at least four
      times per period of its fastest mode does;
    * ``A(1) >= 0`` (a stable A has ``A(1) = Π(1 - p) > 0``), or, when the estimate's A has
      a known integrator (A(1) = 0 and no direction of the set moves it),
      ``A'(1) = -Σ i a_i >= 0`` for the rest of A: no second root at or past z = 1 on the
      real axis, where B's zero near 1 would cancel it (the pair the record cannot
      place)."""
    theta, axes = np.asarray(theta, float), np.asarray(axes, float)
    k = np.arange(1, na + 1)
    pad = np.zeros(theta.size - na)
    at_minus_1 = np.concatenate([(-1.0) ** k, pad])
    at_1 = np.concatenate([np.ones(na), pad])
    known = abs(1.0 + at_1 @ theta) <= CUT_TOL and np.all(np.abs(at_1 @ axes) <= CUT_TOL)
    cuts = [('A(-1) >= 1', at_minus_1, 0.0)]
    if known:
        cuts.append(("A'(1) >= 0", np.concatenate([-k.astype(float), pad]), 0.0))
    else:
        cuts.append(('A(1) >= 0', at_1, -1.0))
    return tuple((name, c, min(e, float(c @ theta))) for name, c, e in cuts)


def limit_edge(limits):
    """Points (complex, shape (n,)) on the edge of the region L must avoid for ``limits``
    (a CheckLimits), each with the limit it belongs to (shape (n,) of str): the modulus
    circle, the gain segment [-g, -1/g] and the phase arc within φ of -1 (the parts
    inside the disc as well: F is their union, any of its points is a miss)."""
    m, g = limits.min_modulus_margin, limits.min_gain_margin
    phi = math.radians(limits.min_phase_margin_deg)
    circle = -1.0 + m * np.exp(1j * np.arange(0.0, 2.0 * math.pi, CIRCLE_STEP_RAD))
    gains = np.exp(np.arange(-math.log(g), math.log(g) + 1e-12, math.log1p(GAIN_STEP)))
    segment = -gains.astype(complex)
    psi = np.arange(-phi, phi + 1e-12, ARC_STEP_RAD)
    arc = -np.exp(1j * psi)
    points = np.concatenate([circle, segment, arc])
    which = np.array(['modulus margin'] * circle.size + ['gain margin'] * segment.size
                     + ['phase margin'] * arc.size)
    return points, which


@dataclass(frozen=True)
class EllipsoidCheck:
    """r* of one design over one ellipsoid.

    radius: r* (``||x||`` of the nearest plant whose loop touches the limits; inf: none);
    limit: which limit it touches ('modulus margin', 'gain margin', 'phase margin');
    w_rad_s: at which frequency; plant: that plant (PolyModel); set_radius: the
    ellipsoid's own radius; passed: r* > set_radius."""

    radius: float
    limit: str
    w_rad_s: float
    plant: object
    set_radius: float
    record_radius: float = math.nan

    @property
    def passed(self):
        return self.radius > self.set_radius

    def failure(self):
        """The sentence of a miss (None when passed)."""
        if self.passed:
            return None
        level = self.radius / self.set_radius
        record = '' if math.isnan(self.record_radius) else (
            f', which the record allows: its cost on the record puts it at '
            f'{self.record_radius / self.set_radius:.2f} times the radius'
            if self.record_radius <= self.set_radius else
            f'; its cost on the record puts it at {self.record_radius / self.set_radius:.2f} '
            f'times the radius, outside, but the check makes no further cut (at most '
            f'{RECORD_CUTS})')
        return (f'the {self.limit} is reached at {self.w_rad_s:.3g} rad/s by a plant at '
                f'{level:.2f} times the set\'s radius (A = '
                f'{[round(v, 6) for v in self.plant.a]}, B = '
                f'{[float(f"{v:.6g}") for v in self.plant.b]}){record}')


def _responses(ell, psf, w):
    """(g0 parts, h) at frequencies ``w`` (shape (n,)): F_r B z^-d and C_den A at θ̂,
    shape (n,) each, and their gradients in x, shape (n, p) each."""
    z_inv = np.exp(-1j * np.asarray(w, float) * ell.sample_time_s)
    fr = np.polyval(psf.fr[::-1], z_inv) / np.polyval(psf.t[::-1], z_inv)
    cden = np.polyval(psf.ceq_den[::-1], z_inv) / np.polyval(psf.t[::-1], z_inv)
    nb = ell.theta.size - ell.na
    za = z_inv[:, None] ** np.arange(1, ell.na + 1)[None, :]
    zb = z_inv[:, None] ** (np.arange(1, nb + 1) + ell.delay)[None, :]
    num0 = fr * (zb @ ell.theta[ell.na:])
    den0 = cden * (1.0 + za @ ell.theta[:ell.na])
    dnum = (fr[:, None] * zb) @ ell.axes[ell.na:]
    dden = (cden[:, None] * za) @ ell.axes[:ell.na]
    return num0, den0, dnum, dden


#: Points :func:`_with_cuts` solves at once (its arrays over the pairs of cuts stay small).
CHUNK_POINTS = 2048


def _with_cuts(r0, t, k, offsets, nn, rank):
    """Squared norm of the smallest x with ``R x = rhs`` and the cuts ``N x >= e``, from
    the free solution x0 = Rᵀ(RRᵀ)⁻¹rhs: r0 = ||x0||² (shape (m,)), t = N x0 (m, J),
    e = offsets (J,), and K = N Nᵀ - N Rᵀ(RRᵀ)⁻¹R Nᵀ, asked only where x0 misses a cut:
    ``k(i)`` (i an index array into m) returns ``entries(sel, rows, cols)``, K's entries
    (rows, cols: arrays of cut indices, broadcast together, of leading length 1 or
    len(sel)) at the points ``i[sel]`` (all of them when sel is None), one a row. With
    the cuts S active the solution is x0 moved by the Schur complement:
    ``r0 + δᵀ K_SS⁻¹ δ``, δ = e_S - t_S, and ``N x = t + K_·S K_SS⁻¹ δ``; with the cuts
    of a pair alone the smallest is the least of x0, each cut active alone and both active
    that meets the pair (a convex problem: it is one of them). The minimum over all the
    cuts is at least each pair's (fewer cuts), and is the largest of them when at most two
    cuts are active at the solution (a pair that holds them has the same solution), which
    a point with at most two active that meets every cut then reaches; where none does,
    more are active, and the larger active sets are solved there alone (up to ``rank`` at
    once). ``rank``: the free dimensions of x (no pair is active with fewer than 2).
    nn = N Nᵀ (J, J) scales the test of a degenerate K_SS (a cut the equations fix, as
    A(-1) at Nyquist: it is met by every solution or by none, and is no active set)."""
    if not offsets.size:
        return r0
    floor = offsets - 1e-9 * (1.0 + np.abs(offsets))
    met = t >= floor                                                    # (m, J)
    # Where the free solution meets the cuts it is the minimum.
    feasible = np.all(met, axis=-1)
    out = np.where(feasible, r0, np.inf)
    where = np.flatnonzero(~feasible)
    for first in range(0, where.size, CHUNK_POINTS):
        i = where[first:first + CHUNK_POINTS]
        out[i] = _cut_minimum(r0[i], t[i], met[i], k(i), offsets, floor, nn, rank)
    return out


def _cut_minimum(r0, t, met, entries, offsets, floor, nn, rank):
    """:func:`_with_cuts` at points whose free solution misses a cut (floor: the offsets
    less the tolerance a cut is met to). The candidates (a cut or a pair active) that meet
    the cut x0 misses most are tested against every cut in increasing order of their norm
    (1, 2, 4, .. at a time), until one meets them: the least of those that do."""
    j = offsets.size
    norm = np.sqrt(np.diag(nn))
    cuts = np.arange(j)[None, :]
    with np.errstate(divide='ignore', invalid='ignore'):
        d = (offsets - t) / norm                                        # (m, J)
        diag = entries(None, cuts, cuts) / (norm * norm)
        one_ok = (diag > 1e-9) & (rank >= 1)
        w = d / np.where(one_ok, diag, 1.0)
        r1 = np.where(one_ok, r0[:, None] + d * w, np.inf)              # (m, J)
        if j == 1:
            return np.where(one_ok[:, 0], r1[:, 0], np.inf)
        # Each pair's minimum alone (x0, one active that meets the other, both) is a
        # bound from below.
        a, b = (np.array(x)[None, :] for x in zip(*itertools.combinations(range(j), 2)))
        k_ab = entries(None, a, b)                                      # (m, pairs)
        kn_ab = k_ab / (norm[a] * norm[b])
        d_a, d_b, diag_a, diag_b = d[:, a[0]], d[:, b[0]], diag[:, a[0]], diag[:, b[0]]
        det = diag_a * diag_b - kn_ab ** 2
        ok = (rank >= 2) & one_ok[:, a[0]] & (det > 1e-9)
        det = np.where(ok, det, 1.0)
        w_a = (diag_b * d_a - kn_ab * d_b) / det
        w_b = (diag_a * d_b - kn_ab * d_a) / det
        both = np.where(ok, r0[:, None] + d_a * w_a + d_b * w_b, np.inf)
        shift, s_a, s_b = w / norm, w_a / norm[a], w_b / norm[b]
        pair = np.where(met[:, a[0]] & met[:, b[0]], r0[:, None], np.inf)
        pair = np.minimum(pair, np.where(t[:, b[0]] + k_ab * shift[:, a[0]] >= floor[b],
                                         r1[:, a[0]], np.inf))
        pair = np.minimum(pair, np.where(t[:, a[0]] + entries(None, b, a) * shift[:, b[0]]
                                         >= floor[a], r1[:, b[0]], np.inf))
        best = np.max(np.minimum(pair, both), axis=-1)
        # The points of the whole problem: a cut or a pair active that meets every cut.
        # Each is tested on the cut x0 misses most first, then on every cut in increasing
        # order of its norm, until one meets them.
        v = np.argmax(d, axis=-1)[:, None]
        t_v, floor_v = np.take_along_axis(t, v, axis=1), floor[v]
        value = np.concatenate([r1, both], axis=1)                      # (m, J + pairs)
        on_v = np.concatenate([
            t_v + entries(None, cuts, v) * shift,
            t_v + (entries(None, v, a) * s_a + entries(None, v, b) * s_b)], axis=1) >= floor_v

        def meets(p, c):
            # Whether candidate c (a cut < J, else the pair c - J) meets every cut at p.
            moved = np.empty((p.size, j))
            single, i = c < j, c[c < j]
            moved[single] = t[p[single]] + entries(p[single], i[:, None], cuts) * \
                shift[p[single], i][:, None]
            pp, q = p[~single], c[~single] - j
            moved[~single] = t[pp] + (entries(pp, cuts, a[0, q][:, None]) * s_a[pp, q][:, None]
                                      + entries(pp, cuts, b[0, q][:, None]) * s_b[pp, q][:, None])
            return np.all(moved >= floor, axis=-1)
        upper = np.full(r0.shape, np.inf)
        # (A candidate of nan or -inf norm, which the minimum takes, is tested whatever
        # its rank.)
        p, c = np.nonzero(on_v & (np.isnan(value) | (value == -np.inf)))
        np.minimum.at(upper, p, np.where(meets(p, c), value[p, c], np.inf))
        ranked = on_v & np.isfinite(value)
        order = np.argsort(np.where(ranked, value, np.inf), axis=1, kind='stable')
        count = np.sum(ranked, axis=1)
        active, first, width = np.flatnonzero(count), 0, 1
        while active.size:
            slots = np.arange(first, first + width)[None, :]
            p, slot = np.nonzero(slots < count[active, None])
            p, c = active[p], order[active[p], first + slot]
            np.minimum.at(upper, p, np.where(meets(p, c), value[p, c], np.inf))
            first, width = first + width, 2 * width
            active = active[(count[active] > first) & ~(upper[active] < np.inf)]
        # Where no point with at most two cuts active reaches the pairs' bound, more are
        # active at the minimum: the larger active sets there.
        open_ = np.nonzero(upper > best * (1.0 + 1e-9) + 1e-300)[0]
        if not (open_.size and min(j, rank) >= 3):
            return upper
        k_o = entries(open_, cuts[:, :, None], cuts[:, None, :])        # (o, J, J)
        kn_o = k_o / (norm[:, None] * norm[None, :])
        d_o, r0_o, t_o = d[open_], r0[open_], t[open_]
        for size in range(3, min(j, rank) + 1):
            for act in itertools.combinations(range(j), size):
                act = list(act)
                kss = kn_o[:, act][:, :, act]
                ok = np.linalg.det(kss) > 1e-9 ** (size - 1)
                safe = np.where(ok[:, None, None], kss, np.eye(size))
                wv = np.linalg.solve(safe, d_o[:, act, None])[..., 0]
                r2 = r0_o + np.sum(d_o[:, act] * wv, axis=-1)
                mv = t_o + np.einsum('mja,ma->mj', k_o[:, :, act], wv / norm[act])
                ok &= np.all(mv >= floor, axis=-1)
                upper[open_] = np.where(ok & (r2 < upper[open_]), r2, upper[open_])
    return upper


def _pick(x, sel, cut):
    """x (shape (m, J)) at the points ``sel`` (all of them when None) and the cut indices
    ``cut`` (an int array of leading length 1 or len(sel)): shape (len(sel),
    *cut.shape[1:]), an entry of :func:`_with_cuts`' ``entries`` factor by factor."""
    if sel is None and cut.shape[0] == 1:
        return x[:, cut[0]]
    p = np.arange(x.shape[0]) if sel is None else sel
    return x[p.reshape((-1,) + (1,) * (cut.ndim - 1)), cut]


#: The lower bound of a point :func:`_row_least` leaves unsolved is above what its row
#: reaches by this fraction of it, at least (the bound and the solution are rounded).
BOUND_MARGIN = 1e-6


def _row_least(r0, t, k, offsets, nn, rank, rows, reached):
    """:func:`_with_cuts` where only each row's least value is wanted: rows (m,) the row of
    each point, reached (n,) a value each row reaches already (inf: none known). A point
    that misses cuts is at least ``r0 + δ_i² / K_ii`` for each cut i it misses (the
    minimum with that cut alone, the cut relaxed by the tolerance it is met to, δ in the
    units of its normal); one whose largest such bound is over what its row reaches (by
    :data:`BOUND_MARGIN`) is left inf unsolved, after the point of least bound in each row
    is solved: the rows' least values and where they are stay those of
    :func:`_with_cuts`."""
    if not offsets.size:
        return _with_cuts(r0, t, k, offsets, nn, rank)
    floor = offsets - 1e-9 * (1.0 + np.abs(offsets))
    met = np.all(t >= floor, axis=-1)
    out = np.where(met, r0, np.inf)
    reached = np.array(reached, float)
    np.minimum.at(reached, rows[met], r0[met])
    miss = np.flatnonzero(~met)
    if not miss.size:
        return out
    norm = np.sqrt(np.diag(nn))
    entries = k(miss)
    every = np.arange(offsets.size)[None, :]
    with np.errstate(divide='ignore', invalid='ignore'):
        diag = entries(None, every, every) / (norm * norm)
        d = (floor - t[miss]) / norm
        bound = r0[miss] + np.max(np.where((d > 0.0) & (diag > 1e-9), d * d / diag, 0.0),
                                  axis=-1)

    def solve(i):
        out[miss[i]] = _with_cuts(r0[miss[i]], t[miss[i]], lambda j: k(miss[i][j]), offsets,
                                  nn, rank)
        np.minimum.at(reached, rows[miss[i]], out[miss[i]])
    by_row = np.lexsort((bound, rows[miss]))
    first = np.ones(by_row.size, bool)
    first[1:] = rows[miss][by_row][1:] != rows[miss][by_row][:-1]
    solve(by_row[first])
    rest = by_row[~first]
    solve(rest[~(bound[rest] * (1.0 - BOUND_MARGIN) > reached[rows[miss][rest]])])
    return out


def _radii(num0, den0, dnum, dden, f, cut=(np.zeros((0, 1)), np.zeros(0)), least=False):
    """||x|| of the minimum-norm x with L = f and ``normals x >= offsets`` (``cut``, at
    most two): shape (n, len(f)) (inf: no such x). ``least``: only each row's least value
    (and where it is) is wanted; a point that cannot be it may be left inf
    (:func:`_row_least`)."""
    normals, offsets = cut
    if normals.shape[0] == 0:
        normals = np.zeros((0, dnum.shape[-1]))
    nn = normals @ normals.T
    g0 = num0[:, None] - f[None, :] * den0[:, None]                     # (n, k)
    h = dnum[:, None, :] - f[None, :, None] * dden[:, None, :]          # (n, k, p)
    hr, hi = h.real, h.imag
    a = np.einsum('nkp,nkp->nk', hr, hr)
    b = np.einsum('nkp,nkp->nk', hr, hi)
    c = np.einsum('nkp,nkp->nk', hi, hi)
    gr, gi = g0.real, g0.imag
    qr, qi = hr @ normals.T, hi @ normals.T                             # (n, k, J)
    det = a * c - b * b
    s = a + c
    rank = dnum.shape[-1]
    r2 = np.full(det.shape, np.inf)
    # R Rᵀ of full rank, and of rank one (h's parts parallel, as at 0 and Nyquist).
    full = det > 1e-12 * s * s
    with np.errstate(divide='ignore', invalid='ignore'):
        gr_, gi_, a_, b_, c_, det_ = gr[full], gi[full], a[full], b[full], c[full], det[full]
        qr_, qi_ = qr[full], qi[full]
        # rhs = -g0; (RRᵀ)⁻¹ = [[c, -b], [-b, a]] / det.
        wr, wi = -(c_ * gr_ - b_ * gi_) / det_, -(a_ * gi_ - b_ * gr_) / det_
        r0 = -(gr_ * wr + gi_ * wi)
        t = qr_ * wr[..., None] + qi_ * wi[..., None]

        def k(i):
            # K = N Nᵀ - (Re q) vrᵀ - (Im q) viᵀ, v = (R Rᵀ)⁻¹ R Nᵀ's parts.
            pr, pi = qr_[i], qi_[i]
            vr = (c_[i, None] * pr - b_[i, None] * pi) / det_[i, None]
            vi = (a_[i, None] * pi - b_[i, None] * pr) / det_[i, None]

            def entries(sel, rows, cols):
                return nn[rows, cols] - (_pick(pr, sel, rows) * _pick(vr, sel, cols)
                                         + _pick(pi, sel, rows) * _pick(vi, sel, cols))
            return entries
        one = ~full
        if np.any(one):
            # The one equation u_r Re + u_i Im, if the other holds already.
            gr1, gi1, a1, b1, c1, s1 = gr[one], gi[one], a[one], b[one], c[one], s[one]
            u_r, u_i = np.sqrt(a1 / s1), np.where(b1 < 0.0, -1.0, 1.0) * np.sqrt(c1 / s1)
            rhs1 = -(gr1 * u_r + gi1 * u_i)
            q1 = u_r[:, None] * qr[one] + u_i[:, None] * qi[one]
            t1 = q1 * (rhs1 / s1)[:, None]

            def k1(i):
                q, s_i = q1[i], s1[i]

                def entries(sel, rows, cols):
                    scale = s_i if sel is None else s_i[sel]
                    return nn[rows, cols] - _pick(q, sel, rows) * _pick(q, sel, cols) / \
                        scale.reshape((-1,) + (1,) * (np.ndim(rows) - 1))
                return entries
            across = np.abs(gr1 * u_i - gi1 * u_r)
            r2[one] = np.where(across <= 1e-9 * (np.abs(g0[one]) + 1e-300),
                               _with_cuts(rhs1 * rhs1 / s1, t1, k1, offsets, nn, rank - 1),
                               np.inf)
        if least:
            # The rank-one points first: what they reach bounds the rest of their row.
            reached = np.where(one, np.where(np.isnan(r2), np.inf, r2), np.inf).min(axis=1)
            r2[full] = _row_least(r0, t, k, offsets, nn, rank - 2, np.nonzero(full)[0],
                                  reached)
        else:
            r2[full] = _with_cuts(r0, t, k, offsets, nn, rank - 2)
    r2 = np.where(np.isnan(r2), np.inf, r2)
    return np.sqrt(np.maximum(r2, 0.0))


def _nearest(ell, psf, w, f):
    """x of the minimum-norm solution of L = f at ``w`` (scalars), with the cut."""
    num0, den0, dnum, dden = _responses(ell, psf, np.array([w]))
    g0 = num0[0] - f * den0[0]
    h = dnum[0] - f * dden[0]
    m, rhs = np.vstack([h.real, h.imag]), -np.array([g0.real, g0.imag])
    x = np.linalg.pinv(m) @ rhs
    normals, offsets = ell.cut_in_x()
    best = None
    for size in range(len(offsets) + 1):
        for act in itertools.combinations(range(len(offsets)), size):
            act = list(act)
            y = np.linalg.pinv(np.vstack([m, normals[act]])) @ np.append(rhs, offsets[act])
            if np.all(normals @ y >= offsets - 1e-9 * (1.0 + np.abs(offsets))) and (
                    best is None or y @ y < best @ best):
                best = y
    return x if best is None else best


def check_ellipsoid(design, ell, limits, points=GRID_POINTS):
    """The :class:`EllipsoidCheck` of ``design`` (a GpcDesign) over ``ell`` (a
    :class:`ParameterEllipsoid` in the design model's structure) for ``limits``."""
    psf = PsfStructure.from_design(design)
    if ell.rank == 0:
        return EllipsoidCheck(math.inf, '', math.nan, None, ell.radius)
    edge, which = limit_edge(limits)
    w = bound_grid(ell.sample_time_s, points)
    num0, den0, dnum, dden = _responses(ell, psf, w)
    cut = ell.cut_in_x()
    r = _radii(num0, den0, dnum, dden, edge, cut, least=True)
    per_w = np.min(r, axis=1)
    if not np.any(np.isfinite(per_w)):
        return EllipsoidCheck(math.inf, '', math.nan, None, ell.radius)
    # The grid's local minima in frequency, smallest first: a narrow dip the grid
    # straddles is found by the search from its neighbour.
    inner = np.flatnonzero((per_w[1:-1] <= per_w[:-2]) & (per_w[1:-1] <= per_w[2:])) + 1
    ends = [k for k in (0, w.size - 1) if np.isfinite(per_w[k])]
    minima = sorted(set(inner.tolist() + ends), key=lambda k: per_w[k])[:REFINED_MINIMA]
    best, w_best, j_best = math.inf, math.nan, 0
    for i in minima:
        j = int(np.argmin(r[i]))
        value, w_i = float(r[i, j]), float(w[i])
        lo, hi = w[max(i - 1, 0)], w[min(i + 1, w.size - 1)]
        f = edge[j:j + 1]

        def at(x):
            return float(_radii(*_responses(ell, psf, np.array([x])), f, cut)[0, 0])

        refined = minimize_scalar(at, bounds=(lo, hi), method='bounded',
                                  options={'xatol': 1e-9 * hi})
        if refined.fun < value:
            value, w_i = float(refined.fun), float(refined.x)
        if value < best:
            best, w_best, j_best = value, w_i, j
    plant = ell.model(_nearest(ell, psf, w_best, complex(edge[j_best])))
    return EllipsoidCheck(best, str(which[j_best]), w_best, plant, ell.radius)


#: The most cuts :func:`check_allowed` adds to a set from the record.
RECORD_CUTS = 6
#: The boundary's position on the segment from the estimate, to this fraction of it.
BOUNDARY_TOL = 1e-3


def record_cut(ell, theta):
    """The half-space ``c θ >= e`` (a cut of :func:`plant_cuts`' form) tangent to the
    record's region ``radius2 <= radius²`` where the segment from the estimate to the
    plant ``theta`` (shape (len(θ),), outside the region) leaves it, its normal the
    gradient of the record's cost there: the region lies on its side where it is convex
    (as its second-order picture, the ellipsoid, is). The crossing is placed to
    :data:`BOUNDARY_TOL` of the segment on its far side (the cut keeps that much more).
    None when the cost does not rise across the crossing towards ``theta``."""
    r2 = ell.radius ** 2
    d = np.asarray(theta, float) - ell.theta

    def over(t):
        return ell.record.radius2(ell.theta + t * d) - r2
    lo, hi = 0.0, 1.0
    while hi - lo > BOUNDARY_TOL:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if over(mid) <= 0.0 else (lo, mid)
    boundary = ell.theta + hi * d
    g = np.asarray(ell.record.gradient(boundary), float)
    if not (g @ d > 0.0 and np.all(np.isfinite(g))):
        return None
    return ('the record', -g, float(-g @ boundary))


def check_allowed(design, ell, limits, points=GRID_POINTS):
    """(the :class:`EllipsoidCheck` of ``design`` over the plants of ``ell`` the record
    allows, the set with the cuts it learnt): the nearest plant on the limits
    (:func:`check_ellipsoid`) is scored on the record (``ell.record``); one the record
    rules out (radius2 above the set's radius²) is cut away with the part of the set
    beyond the tangent plane of the record's region (:func:`record_cut`) and the check
    runs again, until the nearest plant is one the record allows (the design misses, the
    check's ``record_radius`` says where the record puts it), none is left (passed), or
    the set has :data:`RECORD_CUTS` cuts from the record. Without ``ell.record``, the
    ellipsoid alone. The cuts hold for every design (they are the record's): a retuning
    passes the set returned to the next check."""
    check = check_ellipsoid(design, ell, limits, points)
    while not check.passed and ell.record is not None and check.plant is not None:
        theta = np.concatenate([check.plant.a[1:], check.plant.b[1:]])
        rho = math.sqrt(ell.record.radius2(theta))
        learnt = sum(name == 'the record' for name, _, _ in ell.cuts)
        cut = record_cut(ell, theta) if rho > ell.radius and learnt < RECORD_CUTS \
            else None
        if cut is None:
            return replace(check, record_radius=rho), ell
        ell = replace(ell, cuts=ell.cuts + (cut,))
        check = check_ellipsoid(design, ell, limits, points)
    return check, ell
