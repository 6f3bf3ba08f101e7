"""A design's limits over every plant of a parameter ellipsoid, bounded rather than sampled.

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
grid's smallest by a bounded scalar search in frequency at that point of F. With the loop
stable at θ̂ and ``1 + L != 0`` everywhere on the set (``-1`` is in F) every plant of the
set has a stable loop (zero exclusion: the characteristic polynomial's constant term is 1,
its roots move continuously with θ).

The set is cut to ``A(z = -1) >= 1`` (:meth:`ParameterEllipsoid.cut`), a half-space in θ: every
A whose roots lie in the right half of the z-plane meets it (``|1 + p| >= 1`` for each root
p there), which a flow plant sampled at least four times per period of its fastest mode
does. A record whose input has little power near Nyquist (a PRBS held 2 samples has none
at π/Ts) leaves A(-1) loose, and the ellipsoid then reaches plants with a root near z = -1
whose gain at Nyquist is many times the plant's: no physical valve, and no tuning meets a
gain margin on them. With the cut the smallest ``||x||`` is that of the minimum-norm
solution, or, when it is on the wrong side, of the three equations with the cut active
(its Schur complement on the 2x2 solve). The estimate itself must meet the cut (else the
set is not cut). Otherwise this is the whole ellipsoid, the plants with a root outside the
unit circle included (the identification scores those -inf: the record does not allow
them); a sampled set drops them, the bound does not, and is conservative by that much.
"""

from dataclasses import dataclass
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
    ``(0, b1, ..)`` behind ``delay`` samples); level: the confidence; right_half: the set
    cut to ``A(z = -1) >= 1`` (:meth:`ParameterEllipsoid.cut`) when the estimate meets it."""

    theta: np.ndarray
    axes: np.ndarray
    radius: float
    na: int
    delay: int
    sample_time_s: float
    level: float
    right_half: bool = False

    @classmethod
    def of(cls, model, cov, level, right_half=True):
        """The ``level`` ellipsoid of ``model`` (a PolyModel, the estimate) with the
        covariance ``cov`` of [a1.., b1..] (already scaled), cut to ``A(-1) >= 1`` when
        ``right_half`` and the estimate meets it."""
        cov = np.asarray(cov, float)
        values, vectors = np.linalg.eigh(0.5 * (cov + cov.T))
        keep = values > 1e-12 * max(float(np.max(values)), 1e-300)
        p = int(np.sum(keep))
        theta = np.concatenate([model.a[1:], model.b[1:]])
        if theta.size != cov.shape[0]:
            raise ValueError(f'the covariance is {cov.shape[0]} x {cov.shape[0]} but the '
                             f'model has {theta.size} parameters')
        radius = float(np.sqrt(chi2.ppf(level, p))) if p else 0.0
        na = len(model.a) - 1
        right_half = bool(right_half) and float(np.polyval(np.asarray(model.a)[::-1],
                                                           -1.0)) >= 1.0
        return cls(theta=theta, axes=vectors[:, keep] * np.sqrt(values[keep]),
                   radius=radius, na=na, delay=model.delay,
                   sample_time_s=model.sample_time_s, level=float(level),
                   right_half=right_half)

    def cut(self):
        """(c, e): the set's cut ``c x >= e`` in x (shape (p,), scalar), None when uncut."""
        if not self.right_half:
            return None
        sign = (-1.0) ** np.arange(1, self.na + 1)
        return sign @ self.axes[:self.na], -float(sign @ self.theta[:self.na])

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

    @property
    def passed(self):
        return self.radius > self.set_radius

    def failure(self):
        """The sentence of a miss (None when passed)."""
        if self.passed:
            return None
        level = self.radius / self.set_radius
        return (f'the {self.limit} is reached at {self.w_rad_s:.3g} rad/s by a plant '
                f'{level:.2f} of the way to the set\'s edge (A = '
                f'{[round(v, 6) for v in self.plant.a]}, B = '
                f'{[float(f"{v:.6g}") for v in self.plant.b]})')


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


def _radii(num0, den0, dnum, dden, f, cut=None):
    """||x|| of the minimum-norm x with L = f (and ``c x >= e`` when ``cut`` is (c, e)):
    shape (n, len(f)) (inf: no such x)."""
    g0 = num0[:, None] - f[None, :] * den0[:, None]                     # (n, k)
    h = dnum[:, None, :] - f[None, :, None] * dden[:, None, :]          # (n, k, p)
    hr, hi = h.real, h.imag
    a = np.einsum('nkp,nkp->nk', hr, hr)
    b = np.einsum('nkp,nkp->nk', hr, hi)
    c = np.einsum('nkp,nkp->nk', hi, hi)
    det = a * c - b * b
    gr, gi = g0.real, g0.imag
    with np.errstate(divide='ignore', invalid='ignore'):
        full = (c * gr * gr - 2.0 * b * gr * gi + a * gi * gi) / det
        # M Mᵀ of rank one (h's parts parallel, as at 0 and Nyquist): the one equation's
        # solution, if the other holds already.
        s = a + c
        u_r, u_i = np.sqrt(a / s), np.sign(b) * np.sqrt(c / s)
        along = (gr * u_r + gi * u_i) ** 2 / s
        across = np.abs(gr * u_i - gi * u_r)
        scale = np.abs(g0) + 1e-300
        rank1 = np.where(across <= 1e-9 * scale, along, np.inf)
        if cut is not None:
            cv, e = cut
            q_r, q_i = hr @ cv, hi @ cv                                  # M c
            w_r = (c * gr - b * gi) / det                                # G^-1 rhs
            w_i = (a * gi - b * gr) / det
            v_r = (c * q_r - b * q_i) / det                              # G^-1 M c
            v_i = (a * q_i - b * q_r) / det
            # rhs = -g0: c x0 = -(q . w); with the cut active the Schur complement.
            at_x0 = -(q_r * w_r + q_i * w_i)
            schur = float(cv @ cv) - (q_r * v_r + q_i * v_i)
            extra = np.where((at_x0 < e) & (schur > 1e-12 * float(cv @ cv)),
                             (e - at_x0) ** 2 / schur, 0.0)
            full = full + extra
            # and on the one equation of the rank-one case
            q1 = q_r * u_r + q_i * u_i
            at_x1 = -(gr * u_r + gi * u_i) * q1 / s
            schur1 = float(cv @ cv) - q1 * q1 / s
            rank1 = rank1 + np.where((at_x1 < e) & (schur1 > 1e-12 * float(cv @ cv)),
                                     (e - at_x1) ** 2 / schur1, 0.0)
    singular = ~(det > 1e-12 * s * s)
    r2 = np.where(singular, rank1, full)
    r2 = np.where(np.isfinite(r2) & (r2 >= 0.0), r2, np.where(np.isnan(r2), np.inf, r2))
    return np.sqrt(np.maximum(r2, 0.0))


def _nearest(ell, psf, w, f):
    """x of the minimum-norm solution of L = f at ``w`` (scalars), with the cut."""
    num0, den0, dnum, dden = _responses(ell, psf, np.array([w]))
    g0 = num0[0] - f * den0[0]
    h = dnum[0] - f * dden[0]
    m, rhs = np.vstack([h.real, h.imag]), -np.array([g0.real, g0.imag])
    x = np.linalg.pinv(m) @ rhs
    cut = ell.cut()
    if cut is not None and cut[0] @ x < cut[1]:
        x = np.linalg.pinv(np.vstack([m, cut[0]])) @ np.append(rhs, cut[1])
    return x


def check_ellipsoid(design, ell, limits, points=GRID_POINTS):
    """The :class:`EllipsoidCheck` of ``design`` (a GpcDesign) over ``ell`` (a
    :class:`ParameterEllipsoid` in the design model's structure) for ``limits``."""
    psf = PsfStructure.from_design(design)
    if ell.rank == 0:
        return EllipsoidCheck(math.inf, '', math.nan, None, ell.radius)
    edge, which = limit_edge(limits)
    w = bound_grid(ell.sample_time_s, points)
    num0, den0, dnum, dden = _responses(ell, psf, w)
    cut = ell.cut()
    r = _radii(num0, den0, dnum, dden, edge, cut)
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
