"""The limits over a whole parameter ellipsoid, bounded (sprayer_control/commissioning/
parameter_ellipsoid.py), against the margins of check_design plant by plant."""

import math
import numpy as np
import pytest
from scipy.optimize import minimize

from sprayer_control.commissioning.design_rules import check_design, CheckLimits, design_for
from sprayer_control.commissioning.identification import (
    identify, plant_ellipsoid, plant_set, Structure)
from sprayer_control.commissioning.parameter_ellipsoid import (
    _radii, _responses, check_allowed, check_ellipsoid, limit_edge, ParameterEllipsoid,
    record_cut)
from sprayer_control.flow.gpc import GpcDesign, GpcTuning
from sprayer_control.flow.model import PolyModel
from sprayer_control.flow.psf import PsfStructure
from sprayer_control.flow.robustness import bound_grid
from sprayer_sim.demos.plant_set_demo import draw

#: A second-order plant with a delay, and a covariance of [a1, a2, b1, b2] that a record
#: of it might give.
MODEL = PolyModel((1.0, -1.3, 0.4), (0.0, 0.05, 0.03), 2, 0.1)
COV = np.diag([4e-3, 3e-3, 2e-5, 2e-5]) + 1e-3 * np.array(
    [[0, -1, 0, 0], [-1, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]], float)


def _x(ell, plant):
    d = np.concatenate([plant.a[1:], plant.b[1:]]) - ell.theta
    return np.linalg.lstsq(ell.axes, d, rcond=None)[0]


def test_the_nearest_plant_is_on_the_limit_and_every_nearer_plant_meets_them():
    """r* is where a limit is reached: the plant it names has that margin to 1e-6 and meets
    the set's cuts; 40 random plants nearer than r* that meet the cuts meet every limit,
    plant by plant; the nearest plant pushed 3 % further out in the same direction
    misses."""
    made = design_for(MODEL, 0.05)
    ell = ParameterEllipsoid.of(MODEL, COV, 0.95)
    limits = CheckLimits()
    bound = check_ellipsoid(made.design, ell, limits)
    assert 0.0 < bound.radius < np.inf
    at = check_design(made.design, bound.plant, limits=limits)
    value = {'gain margin': min(at.gain_margin, 1.0 / max(at.gain_margin_low, 1e-300)),
             'phase margin': at.phase_margin_deg,
             'modulus margin': at.modulus_margin}[bound.limit]
    target = {'gain margin': limits.min_gain_margin,
              'phase margin': limits.min_phase_margin_deg,
              'modulus margin': limits.min_modulus_margin}[bound.limit]
    assert value == pytest.approx(target, rel=1e-6)
    normals, offsets = ell.cut_in_x()
    assert np.linalg.norm(_x(ell, bound.plant)) == pytest.approx(bound.radius, rel=1e-9)
    assert np.all(normals @ _x(ell, bound.plant) >= offsets - 1e-9)
    assert len(ell.cuts) == 2 and np.all(offsets <= 0.0)        # the estimate inside both
    rng = np.random.default_rng(0)
    checked = 0
    while checked < 40:
        z = rng.standard_normal(ell.rank)
        x = z / np.linalg.norm(z) * bound.radius * rng.uniform(0.0, 0.999) ** 0.25
        if np.all(normals @ x >= offsets):
            assert check_design(made.design, ell.model(x), limits=limits).passed
            checked += 1
    beyond = ell.model(1.03 * _x(ell, bound.plant))
    assert not check_design(made.design, beyond, limits=limits).passed


def _theta(plant):
    return np.concatenate([plant.a[1:], plant.b[1:]])


def test_a_plant_between_the_sampled_points_is_caught_and_judged_by_the_record():
    """Plant 63 of plant_set_demo's narrow mix, seed 3 (an integrator and two complex
    poles), identified with its integrator known. The sampled check (2p + 8 points of the
    95 % set) wrote N2 20, λ 7738.42, T 1 - 0.9 z^-1: it meets the limits on every sampled
    point, yet a plant of the ellipsoid (0.87 of its radius in the bound's direction, taken
    here at the set's edge) misses the gain margin. Both are plants the record rules out:
    their cost on the record puts them at 1.62 and 2.03 times the radius (the truth at
    0.80); with the set cut where the record rules its plants out the same design meets
    the limits on every plant left (check_allowed). The retuning writes a design that meets
    them on the cut set, and on every sampled point but those the record rules out."""
    plant, structure, _, data, _ = draw(3, 63)
    s = Structure(structure.na, structure.nb, structure.nk, structure.nc, integrator=True)
    ident = identify(data, structures=[s])
    sampled = GpcDesign(ident.model, GpcTuning(n2=20, nu=3, lam=7738.420532876316,
                                               delta=15.0, t=(1.0, -0.9)))
    points = plant_set(ident)
    assert check_design(sampled).passed
    assert all(check_design(sampled, p).passed for _, p in points)
    ell = plant_ellipsoid(ident)
    bound = check_ellipsoid(sampled, ell, CheckLimits())
    assert bound.radius / ell.radius == pytest.approx(0.873, abs=0.005)
    assert bound.limit == 'gain margin'
    edge = ell.model(_x(ell, bound.plant) * ell.radius / bound.radius * 0.999)
    assert not check_design(sampled, edge).passed
    rho = [np.sqrt(ell.record.radius2(_theta(m))) / ell.radius
           for m in (bound.plant, edge, plant.with_delay(1))]
    assert rho == pytest.approx([1.62, 2.03, 0.80], abs=0.01)
    allowed, cut = check_allowed(sampled, ell, CheckLimits())
    assert allowed.passed and len(cut.cuts) > len(ell.cuts)
    made = design_for(ident.model, ident.noise_std_lpm, ellipsoid=ell)
    assert made.check.passed
    assert check_allowed(made.design, ell, CheckLimits())[0].passed
    missed = [p for _, p in points if not check_design(made.design, p).passed]
    assert all(ell.record.radius2(_theta(p)) > ell.radius ** 2 for p in missed)


@pytest.fixture(scope='module')
def narrow_plant_1():
    """(identification, the rules' design) of plant 1 of the narrow mix, seed 3, identified
    with the integrator known."""
    plant, structure, _, data, _ = draw(3, 1)
    s = Structure(structure.na, structure.nb, structure.nk, structure.nc, integrator=True)
    ident = identify(data, structures=[s])
    design = design_for(ident.model, ident.noise_std_lpm).design
    return ident, design


def test_the_cut_keeps_plants_with_a_root_near_minus_1_out_of_the_set(narrow_plant_1):
    """Plant 1 of the narrow mix, seed 3 (an integrator and two poles, recorded with a PRBS
    held 2 samples: no power at Nyquist). Over the whole 95 % ellipsoid the rules' design
    reaches its gain margin at Nyquist on a plant whose A(-1) is below 1 (a root near
    z = -1); cut to A(-1) >= 1 the nearest plant meets the cut and lies further out."""
    ident, design = narrow_plant_1
    cov = ident.cov_scale * ident.cov
    whole = check_ellipsoid(design, ParameterEllipsoid.of(ident.model, cov, 0.95, False),
                            CheckLimits())
    cut = check_ellipsoid(design, ParameterEllipsoid.of(ident.model, cov, 0.95),
                          CheckLimits())
    a_at = [float(np.polyval(np.asarray(b.plant.a)[::-1], -1.0)) for b in (whole, cut)]
    assert whole.w_rad_s == pytest.approx(np.pi / 0.1, rel=1e-3)
    assert a_at[0] < 1.0 <= a_at[1] + 1e-9
    assert cut.radius > whole.radius


def test_the_nearest_plant_with_the_cuts_is_the_minimum_a_general_solver_finds(narrow_plant_1):
    """Plant 1 of the narrow mix: at the point of the limits' edge where the uncut set
    reaches the gain margin (Nyquist, where L is real and the two equations are one) and at
    0.9 and 0.5 of Nyquist, the closed form's nearest plant with the cuts is no further than
    what SLSQP finds (minimise ||x||² with L = f and both cuts as constraints, 12 random
    starts), and at Nyquist the uncut one is on the wrong side of a cut."""
    ident, design = narrow_plant_1
    ell = plant_ellipsoid(ident)
    uncut = ParameterEllipsoid.of(ident.model, ident.cov_scale * ident.cov, 0.95, cut=False)
    whole = check_ellipsoid(design, uncut, CheckLimits())
    psf = PsfStructure.from_design(design)
    normals, offsets = ell.cut_in_x()
    assert np.any(normals @ _x(ell, whole.plant) < offsets)
    nyquist = np.pi / ell.sample_time_s
    assert whole.w_rad_s == pytest.approx(nyquist)

    def loop(x, w):
        z_inv = np.exp(-1j * w * ell.sample_time_s)
        m = ell.model(x)
        return (np.polyval(psf.fr[::-1], z_inv) * np.polyval(m.numerator[::-1], z_inv)) / (
            np.polyval(psf.ceq_den[::-1], z_inv) * np.polyval(np.asarray(m.a)[::-1], z_inv))

    f = complex(loop(_x(ell, whole.plant), nyquist).real)
    for w in (nyquist, 0.9 * nyquist, 0.5 * nyquist):
        closed = float(_radii(*_responses(ell, psf, np.array([w])), np.array([f]),
                              (normals, offsets))[0, 0])
        # at Nyquist L is real for every plant: one equation
        parts = 1 if w == nyquist else 2
        constraints = [{'type': 'eq', 'fun': lambda x: [(loop(x, w) - f).real,
                                                        (loop(x, w) - f).imag][:parts]},
                       {'type': 'ineq', 'fun': lambda x: normals @ x - offsets}]
        found, rng = [], np.random.default_rng(3)
        for _ in range(12):
            x0 = 3.0 * rng.standard_normal(ell.rank)
            out = minimize(lambda x: x @ x, x0, method='SLSQP', constraints=constraints,
                           options={'ftol': 1e-14, 'maxiter': 1000})
            if out.success and abs(loop(out.x, w) - f) < 1e-7 * abs(f) and np.all(
                    normals @ out.x >= offsets - 1e-9):
                found.append(float(np.linalg.norm(out.x)))
        assert found, w
        assert min(found) == pytest.approx(closed, rel=1e-4), w


def test_each_frequency_s_least_r_is_that_of_the_whole_edge_with_points_left_unsolved():
    """check_ellipsoid reads each frequency's least r* over the limits' edge and where it
    is (_radii(least=True)): on MODEL's set cut further by two planes across its first two
    axes (four cuts), those of every point solved, the same floats, though points that
    cannot be their row's least are left inf unsolved."""
    made = design_for(MODEL, 0.05)
    ell = ParameterEllipsoid.of(MODEL, COV, 0.95)
    planes = []
    for i in range(2):
        c = -ell.axes[:, i] / np.linalg.norm(ell.axes[:, i])
        planes.append(('a plane', c, float(c @ (ell.theta + 0.3 * ell.radius * ell.axes[:, i]))))
    ell = ParameterEllipsoid(ell.theta, ell.axes, ell.radius, ell.na, ell.delay,
                             ell.sample_time_s, ell.level, ell.cuts + tuple(planes))
    edge, _ = limit_edge(CheckLimits())
    parts = _responses(ell, PsfStructure.from_design(made.design),
                       bound_grid(ell.sample_time_s, 40))
    whole = _radii(*parts, edge, ell.cut_in_x())
    least = _radii(*parts, edge, ell.cut_in_x(), least=True)
    assert np.all(np.isfinite(whole.min(axis=1)))
    assert np.array_equal(least.min(axis=1), whole.min(axis=1))
    assert np.array_equal(least.argmin(axis=1), whole.argmin(axis=1))
    assert np.array_equal(least[np.isfinite(least)], whole[np.isfinite(least)])
    assert np.sum(np.isinf(least) & np.isfinite(whole)) > 0.5 * whole.size


def test_a_limit_of_zero_asks_for_no_margin_and_what_is_no_margin_is_refused(narrow_plant_1):
    """The retuning scores each margin over its limit: 0 (no phase or modulus margin asked)
    is any margin over it, not a division by zero; a negative or NaN limit is refused."""
    ident, _ = narrow_plant_1
    made = design_for(ident.model, ident.noise_std_lpm, limits=CheckLimits(0.0, 1.0, 0.0),
                      ellipsoid=plant_ellipsoid(ident))
    assert made.check.passed
    for bad in ((-1.0, 2.0, 0.4), (30.0, 0.5, 0.4), (30.0, 2.0, math.nan), (math.nan, 2, 0.4)):
        with pytest.raises(ValueError, match='margin limit'):
            CheckLimits(*bad)


@pytest.mark.parametrize('k', [0, 2])
def test_the_record_s_cost_is_the_ellipsoid_to_second_order(k):
    """Plants 0 and 2 of the narrow mix, seed 3 (stable, ARMAX with C of A's order): the
    record's cost of a plant, N log(V / V̂) over the covariance scale with the noise model
    fitted again (RecordLikelihood), is the ellipsoid's squared distance ||x||² to within
    5 % at 0.5 and 1, 7 % at 2 (of the radius 3.08), in 12 random directions; its gradient is the
    central difference quotient's (cosine 1 - 1e-6); the tangent cut (record_cut) of a
    plant at 2.5 times the radius keeps the estimate, drops the plant, and passes through
    the record's boundary (its cost there the radius² to 2 %, the bisection's step)."""
    plant, structure, _, data, _ = draw(3, k)
    ident = identify(data, structures=[structure])
    ell = plant_ellipsoid(ident)
    rec, rng = ell.record, np.random.default_rng(1)
    for size in (0.5, 1.0, 2.0):
        for _ in range(4):
            z = rng.standard_normal(ell.rank)
            x = size * z / np.linalg.norm(z)
            assert rec.radius2(ell.theta + ell.axes @ x) / (x @ x) == pytest.approx(
                1.0, abs=0.05 if size < 2.0 else 0.07)
    theta = ell.theta + ell.axes @ x
    g = rec.gradient(theta)
    h = 1e-3 * np.max(np.abs(theta))
    fd = np.array([(rec.radius2(theta + h * e) - rec.radius2(theta - h * e)) / (2 * h)
                   for e in np.eye(theta.size)])
    assert fd @ g / np.linalg.norm(fd) / np.linalg.norm(g) > 1.0 - 1e-6
    far = ell.theta + ell.axes @ (2.5 * ell.radius * z / np.linalg.norm(z))
    name, c, e = record_cut(ell, far)
    assert c @ ell.theta > e and c @ far < e
    # The plane's point on the segment: where the record's cost crosses the radius².
    t = (e - c @ ell.theta) / (c @ (far - ell.theta))
    assert rec.radius2(ell.theta + t * (far - ell.theta)) / ell.radius ** 2 == \
        pytest.approx(1.0, abs=0.02)
