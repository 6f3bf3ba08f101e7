"""The constrained step's QP: exact solver against enumeration, dual methods, bounds."""

import copy
import itertools
import math
import pickle

import numpy as np
import pytest

from sprayer_control.flow.bounds import InputBounds
from sprayer_control.flow.gpc import GpcController, GpcDesign, GpcTuning
from sprayer_control.flow.model import LOOP_DELAY, PolyModel, SEED_FLOW_MODEL
from sprayer_control.flow.solvers import ExactQp, Gpad, make_solver, Pgs


def enumerate_qp(S, a, u_prev, b):
    """Second method: the exact box QP by enumerating which of v = M_E Δu sit on a bound.

    Only amplitude bounds (no Δu bounds). Returns Δu.
    """
    nu = S.shape[0]
    D = np.eye(nu) - np.eye(nu, k=-1)
    H, f = D.T @ S @ D, D.T @ a
    lo, hi = b.u_min - u_prev, b.u_max - u_prev
    best, best_cost = None, math.inf
    for pattern in itertools.product((None, lo, hi), repeat=nu):
        fixed = [i for i, p in enumerate(pattern) if p is not None]
        free = [i for i, p in enumerate(pattern) if p is None]
        v = np.zeros(nu)
        for i in fixed:
            v[i] = pattern[i]
        if free:
            rhs = -f[free] - H[np.ix_(free, fixed)] @ v[fixed]
            v[free] = np.linalg.solve(H[np.ix_(free, free)], rhs)
        if np.any(v < lo - 1e-9) or np.any(v > hi + 1e-9):
            continue
        cost = 0.5 * v @ H @ v + f @ v
        if cost < best_cost:
            best, best_cost = v, cost
    return D @ best


def random_problem(rng, nu):
    m = rng.normal(size=(nu, nu))
    S = m @ m.T + 0.2 * np.eye(nu)
    a = rng.normal(scale=50.0, size=nu)
    u_prev = rng.uniform(-120.0, 120.0)
    return S, a, u_prev


@pytest.mark.parametrize('nu', [1, 2, 3, 4])
def test_exact_qp_matches_enumeration(nu):
    rng = np.random.default_rng(nu)
    b = InputBounds(-100.0, 100.0)
    for _ in range(200):
        S, a, u_prev = random_problem(rng, nu)
        res = ExactQp(S, b).solve(a, u_prev)
        assert res.status == 'optimal'
        np.testing.assert_allclose(res.du, enumerate_qp(S, a, u_prev, b), atol=1e-7)
        assert res.violation <= 1e-9


def test_one_exact_workspace_solves_a_sequence_and_survives_a_copy():
    """The DAQP workspace is updated, not rebuilt, per solve and warm-starts from the last
    active set: a long sequence of unrelated problems on one S must still be exact, and a
    pickled or deep-copied solver (its workspace set up afresh) must agree."""
    rng = np.random.default_rng(11)
    S, _, _ = random_problem(rng, 4)
    b = InputBounds(-100.0, 100.0)
    solver = ExactQp(S, b)
    constrained = 0
    for _ in range(300):
        a, u_prev = rng.normal(scale=400.0, size=4), rng.uniform(-100.0, 100.0)
        res = solver.solve(a, u_prev)
        constrained += res.iterations > 0
        np.testing.assert_allclose(res.du, enumerate_qp(S, a, u_prev, b), atol=1e-7)
    assert constrained > 100                  # most of them went through DAQP
    for clone in (pickle.loads(pickle.dumps(solver)), copy.deepcopy(solver)):
        a = rng.normal(scale=400.0, size=4)
        np.testing.assert_allclose(clone.solve(a, 3.0).du, solver.solve(a, 3.0).du, atol=1e-12)


def test_exact_qp_honours_rate_bounds():
    rng = np.random.default_rng(7)
    b = InputBounds(-100.0, 100.0, du_min=-5.0, du_max=3.0)
    for _ in range(200):
        S, a, u_prev = random_problem(rng, 3)
        u_prev = float(np.clip(u_prev, -100, 100))
        res = ExactQp(S, b).solve(a, u_prev)
        assert res.status == 'optimal'
        assert np.all(res.du <= 3.0 + 1e-8) and np.all(res.du >= -5.0 - 1e-8)
        u = u_prev + np.cumsum(res.du)
        assert np.all(u <= 100 + 1e-8) and np.all(u >= -100 - 1e-8)


@pytest.mark.parametrize('solver', ['pgs', 'gpad'])
def test_dual_methods_converge_to_the_exact_solution(solver):
    rng = np.random.default_rng(11)
    b = InputBounds(-100.0, 100.0)
    for _ in range(100):
        S, a, u_prev = random_problem(rng, 3)
        u_prev = float(np.clip(u_prev, -100, 100))
        exact = ExactQp(S, b).solve(a, u_prev).du
        res = make_solver(solver, S, b, e0=1e-10, max_iter=100000,
                          gpad_stop='gap').solve(a, u_prev)
        assert res.status == 'converged'
        np.testing.assert_allclose(res.du, exact, atol=1e-3)


def clipped_moves(du, u_prev, bounds):
    """The moves a controller applies: ``du`` clipped to the bounds along the horizon."""
    x, u = np.empty_like(du), u_prev
    for i, step in enumerate(du):
        nxt = bounds.clip(u, u + step)
        x[i], u = nxt - u, nxt
    return x


def test_the_certificate_bounds_the_applied_move():
    """The gap certifies the clipped moves' cost, and the move bound their first element."""
    rng = np.random.default_rng(12)
    b = InputBounds(-100.0, 100.0)
    inexact = 0
    for _ in range(300):
        S, a, u_prev = random_problem(rng, 3)
        u_prev = float(np.clip(u_prev, -100, 100))
        exact = ExactQp(S, b).solve(a, u_prev).du
        for solver in (Pgs(S, b), Gpad(S, b), Gpad(S, b, alpha=0.2)):
            res = solver.solve(a, u_prev)
            x = clipped_moves(res.du, u_prev, b)
            cost = 0.5 * x @ S @ x + a @ x
            best = 0.5 * exact @ S @ exact + a @ exact
            assert best - 1e-6 <= cost <= best + res.gap + 1e-6
            assert abs(x[0] - exact[0]) <= res.move_error_bound + 1e-6
            assert (res.status == 'converged') == (res.move_error_bound <= solver.move_tol)
            inexact += res.status == 'inexact'
    assert inexact > 0      # the seed's one-sided test does stop at suboptimal points


def test_solvers_report_iterations_and_exit_reason():
    model = SEED_FLOW_MODEL.with_delay(LOOP_DELAY)
    d = GpcDesign(model, GpcTuning(n2=20, nu=3, lam=1.0, delta=15.0))
    b = InputBounds(-100.0, 100.0)
    a = d.a_vector(np.zeros(d.n_du), np.zeros(d.n_y), 15.0)      # the seed's first step
    statuses = {}
    for name, s in (('pgs', Pgs(d.S, b)), ('gpad', Gpad(d.S, b)),
                    ('gpad0.2', Gpad(d.S, b, alpha=0.2))):
        res = s.solve(a, 0.0)
        assert 1 <= res.iterations <= 300
        statuses[name] = res.status
    # PGS reaches the optimum; Algorithm 1's test stops GPAD alpha = 0.2 two iterations in,
    # at a point its certificate cannot call converged.
    assert statuses['pgs'] == 'converged' and statuses['gpad0.2'] == 'inexact'
    res = Gpad(d.S, b, e0=1e-12, max_iter=3).solve(a, 0.0)
    assert (res.status, res.iterations) == ('max_iter', 3)


@pytest.mark.parametrize('solver, opts', [('exact', {}), ('pgs', {'max_iter': 1}),
                                          ('gpad', {'max_iter': 1}),
                                          ('gpad', {'alpha': 0.05, 'max_iter': 2})])
def test_applied_input_is_always_within_bounds(solver, opts):
    """Whatever a solver returns within its budget, u stays within its bounds."""
    rng = np.random.default_rng(5)
    model = PolyModel((1.0, -1.8, 0.81), (0.0, 0.4, 0.3), 1, 0.1)
    d = GpcDesign(model, GpcTuning(n2=10, nu=3, lam=0.1, delta=1.0))
    b = InputBounds(-2.0, 3.0, du_min=-0.5, du_max=0.4)
    ctrl = GpcController(d, b, make_solver(solver, d.S, b, **opts))
    u_prev = 0.0
    for _ in range(500):
        res = ctrl.step(rng.uniform(-10, 10), rng.normal(scale=5.0))
        assert -2.0 <= res.u <= 3.0
        assert -0.5 - 1e-12 <= res.u - u_prev <= 0.4 + 1e-12
        u_prev = res.u


@pytest.mark.parametrize('kwargs, reason', [
    (dict(u_min=1.0, u_max=1.0), 'must be below'),
    (dict(u_min=2.0, u_max=1.0), 'must be below'),
    (dict(u_min=math.nan, u_max=1.0), 'NaN'),
    (dict(u_min=0.0, u_max=1.0, du_min=0.1), 'du_min <= 0 <= du_max'),
    (dict(u_min=0.0, u_max=-math.inf), 'must be below'),
    (dict(u_min=math.inf, u_max=math.inf), 'must be below'),
    (dict(u_min=-math.inf, u_max=math.nan), 'NaN'),
])
def test_bounds_validation(kwargs, reason):
    with pytest.raises(ValueError, match=reason):
        InputBounds(**kwargs)


def enumerate_one_sided(S, a, u_prev, u_max):
    """Second method for an upper bound only: v = M_E Δu <= u_max - u_prev, enumerating
    which components sit on it."""
    nu = S.shape[0]
    D = np.eye(nu) - np.eye(nu, k=-1)
    H, f = D.T @ S @ D, D.T @ a
    hi = u_max - u_prev
    best, best_cost = None, math.inf
    for on in itertools.product((False, True), repeat=nu):
        fixed = [i for i in range(nu) if on[i]]
        free = [i for i in range(nu) if not on[i]]
        v = np.full(nu, hi)
        if free:
            rhs = -f[free] - H[np.ix_(free, fixed)] @ v[fixed]
            v[free] = np.linalg.solve(H[np.ix_(free, free)], rhs)
        if np.any(v > hi + 1e-9):
            continue
        cost = 0.5 * v @ H @ v + f @ v
        if cost < best_cost:
            best, best_cost = v, cost
    return D @ best


@pytest.mark.parametrize('solver', ['exact', 'pgs', 'gpad'])
def test_an_infinite_lower_bound_is_no_constraint(solver):
    """u_min = -inf: only the u_max rows exist, and every solver finds the one-sided QP's
    optimum (the integrating case of seed 002 has no lower bound)."""
    rng = np.random.default_rng(21)
    b = InputBounds(-math.inf, 1.0)
    opts = {} if solver == 'exact' else dict(e0=1e-10, max_iter=100000, gpad_stop='gap')
    for _ in range(100):
        S, a, u_prev = random_problem(rng, 3)
        u_prev = min(u_prev, 1.0)
        qp = make_solver(solver, S, b, **opts)
        assert qp.C.shape == (3, 3) and np.all(np.isfinite(qp.rhs(u_prev)))
        res = qp.solve(a, u_prev)
        assert res.status in ('optimal', 'converged')
        np.testing.assert_allclose(res.du, enumerate_one_sided(S, a, u_prev, 1.0),
                                   atol=1e-7 if solver == 'exact' else 1e-3)
        assert np.isfinite(res.gap)


def test_no_finite_bound_at_all_is_the_unconstrained_law():
    rng = np.random.default_rng(22)
    b = InputBounds(-math.inf, math.inf)
    for name in ('exact', 'pgs', 'gpad'):
        S, a, u_prev = random_problem(rng, 3)
        qp = make_solver(name, S, b)
        assert not qp.constrained
        res = qp.solve(a, u_prev)
        np.testing.assert_allclose(res.du, -np.linalg.solve(S, a), rtol=1e-12)
        assert (res.iterations, res.violation) == (0, 0.0)


def test_saturation_flag_with_a_one_sided_bound():
    model = PolyModel((1.0, -1.0), (0.0, 0.5), 0, 1.0)           # an integrator
    d = GpcDesign(model, GpcTuning(n2=10, nu=3, lam=0.1))
    b = InputBounds(-math.inf, 1.0)
    ctrl = GpcController(d, b, make_solver('exact', d.S, b))
    up = ctrl.step(100.0, 0.0)
    assert up.u == pytest.approx(1.0) and up.saturated
    ctrl.reset(0.0, 0.0)
    down = ctrl.step(-100.0, 0.0)
    assert down.u < -1.0 and not down.saturated
    free = InputBounds(-math.inf, math.inf)
    assert not free.on_bound(1e300) and not free.on_bound(-1e300)


def test_solver_option_validation():
    S = np.eye(2)
    b = InputBounds(-1.0, 1.0)
    with pytest.raises(ValueError, match='alpha'):
        Gpad(S, b, alpha=0.0)
    with pytest.raises(ValueError, match='e0'):
        Pgs(S, b, e0=0.0)
    with pytest.raises(ValueError, match='unknown solver'):
        make_solver('quadprog', S, b)
