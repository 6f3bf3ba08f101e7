"""Constrained GPC step: the quadratic program and its three solvers.

Each step solves ``min ½ Δuᵀ S Δu + aᵀ Δu`` over the control horizon subject to the
amplitude bounds ``u_min <= u(k-1) + Σ_{0..i} Δu <= u_max`` (seed eq 13: ``C Δu <= r_t``
with ``C = [M_E; -M_E]``) and, optionally, ``du_min <= Δu <= du_max``.

* :class:`ExactQp` solves it exactly with DAQP (MIT licence), posed as a box QP in
  ``v = M_E Δu`` (the future inputs relative to u(k-1)): the dual of the ±M_E form is
  singular, the box form is well conditioned.
* :class:`Pgs`, projected Gauss-Seidel on the dual, stops after the first sweep that moves
  no multiplier by e0 or more, or after ``max_iter`` sweeps.
* :class:`Gpad`, the accelerated dual gradient projection of seed Algorithm 1 with the step
  scaling α. With ``gpad_stop='seed'`` it stops at the first iteration j >= 1 where
  ``wᵀ(C Δu - r_t) < e0`` (the seed's test ``wᵀs < e0/L``). That test is one-sided: it
  also accepts a feasible point that is not optimal, and with α < 1 (longer steps that
  overshoot into the feasible set) it does so early; that is what shrinks the time spent
  saturated in seed §6. ``gpad_stop='gap'`` instead requires ε-optimality: violation <= e0 and
  ``|wᵀ(C Δu - r_t)|`` (the duality gap) <= e0. Both give up after ``max_iter``.

Every result carries the violation and, for the dual methods, a certificate: the duality
gap ``f(x) - g(φ)`` of the feasible point x the controller will apply (the returned moves
clipped to the bounds along the horizon) and the multipliers φ >= 0 the method ended with.
Since g(φ) <= f* and f is S-strongly convex, ``|x_0 - x*_0| <= sqrt(2 gap / λ_min(S))``:
a bound on the error of the applied first move against the exact QP, whatever the
stopping test. A dual method reports 'converged' only when its own test fired and that
bound is within ``move_tol``, 'inexact' when its test fired but the bound is larger, and
'max_iter' when its budget ran out.

Solvers return what they found; the controller clips the applied input to its bounds.
A solver given a time budget (:meth:`ControlQp.set_time_budget`) stops a solve that
overruns it with status 'over_budget' and returns the unconstrained optimum: that step
applies the unconstrained GPC's move clipped to the bounds (the law of ``psf_sat``), as it
does when DAQP fails.

:data:`SOLVER_MAP` names every law the controller can run: the QP solvers here and the
explicit laws of :mod:`~sprayer_control.flow.explicit_laws`; each entry's class declares the
options it takes (``OPTIONS``, with their defaults), and :func:`make_solver` builds one by
name. A new solver is one class and one line in :data:`SOLVER_MAP`.
"""

from dataclasses import dataclass
import math
import time

import daqp
import numpy as np

from sprayer_control.flow import explicit_laws

_DAQP_STATUS = {1: 'optimal', 2: 'optimal', -7: 'over_budget', -1: 'infeasible', -2: 'cycling',
                -3: 'unbounded', -4: 'max_iter', -5: 'nonconvex', -6: 'overdetermined'}


@dataclass(slots=True)
class QpResult:
    """What a solver returned for one step.

    du: the increments over the control horizon, shape (Nu,), as the solver left them.
    iterations: iterations performed (0 when the unconstrained optimum was feasible).
    status: 'optimal' | 'converged' | 'inexact' | 'max_iter' | 'infeasible' | ... (DAQP's
      flags) | 'explicit'.
    violation: largest constraint violation of ``du`` before clipping [u units], >= 0.
    gap: duality gap ``f(x) - g(φ)`` of the clipped, feasible moves x and the method's last
      multipliers φ >= 0 (dual methods; 0 for the exact solver).
    move_error_bound: certified bound on the applied first move's distance to the exact
      QP's [u units]: ``sqrt(2 gap / λ_min(S))`` (dual methods; 0 for the exact solver).
    """

    du: np.ndarray
    iterations: int
    status: str
    violation: float
    gap: float = 0.0
    move_error_bound: float = 0.0


class ControlQp:
    """The GPC step's QP for a fixed S and bounds; ``solve(a, u_prev)`` per sample.

    OPTIONS: the options a solver takes by :func:`make_solver`'s keyword, with defaults.
    """

    name = 'abstract'
    explicit = False
    OPTIONS = {}
    #: Wall time a solve may take [s] (None: no limit); see :meth:`set_time_budget`.
    time_budget_s = None

    def __init__(self, S, bounds):
        S = np.asarray(S, dtype=float)
        self.S = S
        self.bounds = bounds
        nu = S.shape[0]
        self.nu = nu
        self.S_inv = np.linalg.inv(S)
        m_e = np.tril(np.ones((nu, nu)))
        # Only finite bounds become rows: an infinite right-hand side would poison the dual
        # methods (inf multipliers' gradients, inf - inf) and mean nothing anyway.
        rows, r_const, r_sign = [], [], []
        if math.isfinite(bounds.u_max):
            rows.append(m_e)
            r_const.append(np.full(nu, bounds.u_max))
            r_sign.append(-np.ones(nu))
        if math.isfinite(bounds.u_min):
            rows.append(-m_e)
            r_const.append(np.full(nu, -bounds.u_min))
            r_sign.append(np.ones(nu))
        if math.isfinite(bounds.du_max):
            rows.append(np.eye(nu))
            r_const.append(np.full(nu, bounds.du_max))
            r_sign.append(np.zeros(nu))
        if math.isfinite(bounds.du_min):
            rows.append(-np.eye(nu))
            r_const.append(np.full(nu, -bounds.du_min))
            r_sign.append(np.zeros(nu))
        self.C = np.vstack(rows) if rows else np.zeros((0, nu))
        self._r_const = np.concatenate(r_const) if rows else np.zeros(0)
        self._r_sign = np.concatenate(r_sign) if rows else np.zeros(0)

    @property
    def constrained(self):
        """False when every bound is infinite: the QP is the unconstrained law."""
        return self.C.shape[0] > 0

    def rhs(self, u_prev):
        """``r_t`` of ``C Δu <= r_t`` for the previous applied input."""
        return self._r_const + self._r_sign * u_prev

    def violation(self, du, u_prev):
        """Largest violation of ``C du <= r_t`` (0 when feasible)."""
        if not self.constrained:
            return 0.0
        return max(0.0, float(np.max(self.C @ du - self.rhs(u_prev))))

    def set_time_budget(self, seconds):
        """Stop a solve that runs longer than ``seconds`` (None: never) with status
        'over_budget'; the result's moves are then the unconstrained optimum, which the
        controller clips to the bounds."""
        self.time_budget_s = None if seconds is None else float(seconds)

    def _deadline(self):
        """perf_counter() value past which a solve gives up (inf without a budget)."""
        budget = self.time_budget_s
        return math.inf if budget is None else time.perf_counter() + budget

    def _over_budget(self, du_free, iterations, u_prev):
        """The result of a solve stopped by its time budget: the unconstrained optimum."""
        return QpResult(du_free, iterations, 'over_budget', self.violation(du_free, u_prev))

    def solve(self, a, u_prev):
        """Return a :class:`QpResult` for ``a`` (shape Nu) and the previous input."""
        raise NotImplementedError


class ExactQp(ControlQp):
    """Exact solution with DAQP in the coordinates ``v = M_E Δu`` (box bounds on v).

    One DAQP workspace (``daqp.Model``) is set up with the design and updated with each
    step's cost vector and bounds: no allocation per solve, and the active set of the last
    step warm-starts the next. After a step with no active bound the unconstrained optimum
    is tried first and returned without calling DAQP when it is feasible (``iterations``
    0); after a step with one, DAQP is called directly.
    """

    name = 'exact'

    def __init__(self, S, bounds):
        super().__init__(S, bounds)
        nu = self.nu
        self._d = np.eye(nu) - np.eye(nu, k=-1)          # Δu = D v, D = M_E^-1
        self._dt = np.ascontiguousarray(self._d.T)
        self._hv = np.ascontiguousarray(self._d.T @ self.S @ self._d)
        self._neg_s_inv = np.ascontiguousarray(-self.S_inv)
        rows = nu if bounds.rate_limited else 0
        self._a = np.ascontiguousarray(self._d) if rows else np.zeros((0, nu))
        # An infinite bound stays infinite: DAQP treats |bound| >= 1e30 (inf included) as
        # absent, so no constraint is ever made of it.
        self._hi = np.full(nu + rows, float(bounds.du_max))
        self._lo = np.full(nu + rows, float(bounds.du_min))
        self._f = np.zeros(nu)
        self._rate = bounds.rate_limited
        self._limits = (float(bounds.u_min), float(bounds.u_max), float(bounds.du_min),
                        float(bounds.du_max))
        self._was_active = False
        self._setup_workspace()

    def _setup_workspace(self):
        self._model = daqp.Model()
        self._model.setup(self._hv, self._f, self._a, self._hi, self._lo,
                          np.zeros(self._hi.size, dtype=np.intc))
        self._model.settings = {'time_limit': self.time_budget_s or 0.0}   # 0: no limit

    def set_time_budget(self, seconds):
        super().set_time_budget(seconds)
        self._model.settings = {'time_limit': self.time_budget_s or 0.0}

    # The DAQP workspace is a C object that neither pickles nor copies: a copy gets its own,
    # set up afresh (the optimum is unique, so only the warm start is lost).
    def __getstate__(self):
        state = self.__dict__.copy()
        del state['_model']
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._setup_workspace()

    # The two helpers below run per step on Nu floats: plain Python beats numpy on a few
    # elements (measured in bench/qp_bench.py's breakdown).
    def _violation(self, du, u_prev):
        """Largest violation of the bounds by the moves ``du`` (floats) after ``u_prev``."""
        u_min, u_max, du_min, du_max = self._limits
        worst, u = 0.0, u_prev
        if self._rate:
            for step in du:
                u += step
                worst = max(worst, u - u_max, u_min - u, step - du_max, du_min - step)
        else:
            for step in du:
                u += step
                worst = max(worst, u - u_max, u_min - u)
        # max() drops a NaN, the running sum keeps it: a NaN move is never feasible.
        return worst if u == u else math.nan

    def _moves(self, v, u_prev):
        """``(Δu, violation)`` from DAQP's ``v = M_E Δu`` (shape (Nu,)) after ``u_prev``."""
        u_min, u_max, du_min, du_max = self._limits
        lo, hi = u_min - u_prev, u_max - u_prev
        worst, prev, total, du = 0.0, 0.0, 0.0, []
        for vi in v.tolist():
            step = vi - prev
            prev = vi
            total += vi
            du.append(step)
            worst = max(worst, vi - hi, lo - vi)
        if self._rate:
            worst = max(worst, max(du) - du_max, du_min - min(du))
        return np.array(du), (worst if total == total else math.nan)

    def solve(self, a, u_prev):
        if not self._was_active:
            du_free = self._neg_s_inv @ a
            if self._violation(du_free.tolist(), u_prev) <= 0.0:
                return QpResult(du_free, 0, 'optimal', 0.0)
        nu = self.nu
        self._hi[:nu] = self._limits[1] - u_prev
        self._lo[:nu] = self._limits[0] - u_prev
        np.dot(self._dt, a, out=self._f)
        self._model.update(f=self._f, bupper=self._hi, blower=self._lo)
        v, _, flag, info = self._model.solve()
        iterations = info['iterations']
        status = _DAQP_STATUS.get(flag) or f'daqp_{flag}'
        if status != 'optimal':
            self._was_active = False
            du_free = self._neg_s_inv @ a
            return QpResult(du_free, iterations, status,
                            self._violation(du_free.tolist(), u_prev))
        # A bound held this step: the next is likely constrained too (the loop moves
        # slowly), so it goes to DAQP, warm-started, without first trying the free optimum.
        self._was_active = any(info['lam'].tolist())
        du, violation = self._moves(v, u_prev)
        return QpResult(du, iterations, status, violation)


def default_move_tol(bounds):
    """1 % of the bounds' :attr:`~sprayer_control.flow.bounds.InputBounds.span`."""
    return 0.01 * bounds.span


class _DualSolver(ControlQp):
    """Shared set-up of the dual methods: ``M = C S^-1 Cᵀ`` and the certificate.

    move_tol: largest certified error of the applied first move [u units] for 'converged'
    (default :func:`default_move_tol`).
    """

    OPTIONS = {'e0': 0.1, 'max_iter': 300}

    def __init__(self, S, bounds, e0=0.1, max_iter=300, move_tol=None):
        super().__init__(S, bounds)
        check_options(e0=e0, max_iter=max_iter)
        self.e0 = float(e0)
        self.max_iter = int(max_iter)
        self.move_tol = default_move_tol(bounds) if move_tol is None else float(move_tol)
        if not self.move_tol > 0.0:
            raise ValueError(f'move_tol must be > 0, got {self.move_tol}')
        self._sict = self.S_inv @ self.C.T
        self.M = self.C @ self._sict
        self._lam_min = float(np.linalg.eigvalsh(self.S)[0])

    def _result(self, du, iterations, stopped, phi, du_free, a, rt, u_prev):
        """The QpResult with the certificate of the moves the controller will apply."""
        x = np.empty_like(du)
        u = u_prev
        for i, step in enumerate(du):
            nxt = self.bounds.clip(u, u + step)
            x[i], u = nxt - u, nxt
        xd = du_free - self._sict @ phi          # minimiser of the Lagrangian at phi
        dual = 0.5 * xd @ self.S @ xd + a @ xd + phi @ (self.C @ xd - rt)
        gap = max(0.0, float(0.5 * x @ self.S @ x + a @ x - dual))
        bound = math.sqrt(2.0 * gap / self._lam_min)
        if not stopped:
            status = 'max_iter'
        else:
            status = 'converged' if bound <= self.move_tol else 'inexact'
        return QpResult(du, iterations, status, self.violation(du, u_prev), gap, bound)


class Pgs(_DualSolver):
    """Projected Gauss-Seidel on the dual ``min_{φ>=0} ½φᵀMφ + φᵀ(r_t - C Δu_free)``.

    One iteration is a sweep over every multiplier; it stops when a sweep changes none of
    them by e0 or more.
    """

    name = 'pgs'

    def __init__(self, S, bounds, e0=0.1, max_iter=300, move_tol=None):
        super().__init__(S, bounds, e0, max_iter, move_tol)
        self._diag = np.diag(self.M).copy()

    def solve(self, a, u_prev):
        du_free = -self.S_inv @ a
        if not self.constrained:
            return QpResult(du_free, 0, 'optimal', 0.0)
        rt = self.rhs(u_prev)
        M, diag = self.M, self._diag
        phi = np.zeros(M.shape[0])
        grad = rt - self.C @ du_free              # ∇ of the dual = -(C Δu(φ) - r_t)
        stopped = False
        j = 0
        deadline = self._deadline()
        while j < self.max_iter:
            if time.perf_counter() > deadline:
                return self._over_budget(du_free, j, u_prev)
            largest = 0.0
            for i in range(phi.size):
                new = max(0.0, phi[i] - grad[i] / diag[i])
                step = new - phi[i]
                if step != 0.0:
                    phi[i] = new
                    grad += M[:, i] * step
                    largest = max(largest, abs(step))
            j += 1
            if largest < self.e0:
                stopped = True
                break
        du = du_free - self._sict @ phi
        return self._result(du, j, stopped, phi, du_free, a, rt, u_prev)


class Gpad(_DualSolver):
    """Accelerated dual gradient projection, seed Algorithm 1 with step scaling α.

    ``L = α ||C S^-1 Cᵀ||_F``; α < 1 takes longer steps than the Lipschitz-safe 1/L.
    gpad_stop: 'seed' (Algorithm 1's test) or 'gap' (ε-optimality), see the module docstring.
    """

    name = 'gpad'
    STOPS = ('seed', 'gap')
    OPTIONS = {'alpha': 1.0, 'e0': 0.1, 'max_iter': 300, 'gpad_stop': 'seed'}

    def __init__(self, S, bounds, alpha=1.0, e0=0.1, max_iter=300, gpad_stop='seed',
                 move_tol=None):
        check_options(alpha=alpha, gpad_stop=gpad_stop)
        super().__init__(S, bounds, e0, max_iter, move_tol)
        self.alpha = float(alpha)
        self.stop = gpad_stop
        self.L = self.alpha * float(np.linalg.norm(self.M, 'fro'))

    def solve(self, a, u_prev):
        du_free = -self.S_inv @ a
        if not self.constrained:
            return QpResult(du_free, 0, 'optimal', 0.0)
        rt = self.rhs(u_prev)
        inv_l = 1.0 / self.L
        phi = np.zeros(self.C.shape[0])
        phi_prev = phi
        stopped = False
        du = du_free
        j = 0
        seed_test = self.stop == 'seed'
        w = phi
        deadline = self._deadline()
        while j < self.max_iter:
            if time.perf_counter() > deadline:
                return self._over_budget(du_free, j, u_prev)
            gamma = 0.0 if j == 0 else (j - 1.0) / (j + 2.0)
            w = phi + gamma * (phi - phi_prev)
            du = du_free - self._sict @ w
            residual = self.C @ du - rt
            j += 1
            if j > 1:
                complementarity = float(w @ residual)
                if seed_test:
                    done = complementarity < self.e0
                else:
                    done = abs(complementarity) <= self.e0 and residual.max() <= self.e0
                if done:
                    stopped = True
                    break
            phi_prev, phi = phi, np.maximum(w + residual * inv_l, 0.0)
        return self._result(du, j, stopped, np.maximum(w, 0.0), du_free, a, rt, u_prev)


def _check_alpha(v):
    if not (math.isfinite(v) and 0.0 < v <= 1.0):
        raise ValueError(f'GPAD alpha must be in (0, 1], got {v}')


def _check_e0(v):
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f'e0 must be > 0, got {v}')


def _check_max_iter(v):
    if int(v) != v or v < 1:
        raise ValueError(f'max_iter must be a whole number >= 1, got {v}')


def _check_stop(v):
    if v not in Gpad.STOPS:
        raise ValueError(f'GPAD stop must be one of {Gpad.STOPS}, got {v!r}')


#: Every solver option by :func:`make_solver`'s keyword, with its check.
OPTION_CHECKS = {'alpha': _check_alpha, 'e0': _check_e0, 'max_iter': _check_max_iter,
                 'gpad_stop': _check_stop}


def check_options(**options):
    """Raise ValueError for an unknown or invalid solver option."""
    for name, value in options.items():
        if name not in OPTION_CHECKS:
            raise ValueError(f'unknown solver option {name!r}; known: {sorted(OPTION_CHECKS)}')
        OPTION_CHECKS[name](value)


#: Every law the flow controller can run, by name: the QP solvers of the constrained GPC and
#: the explicit PSF laws (seed 002 §3.3), as cvxpy's ``SOLVER_MAP_QP`` maps names to solvers.
SOLVER_MAP = {cls.name: cls for cls in (ExactQp, Pgs, Gpad) + explicit_laws.LAWS}
#: The QP solvers' names.
SOLVERS = tuple(name for name, cls in SOLVER_MAP.items() if not cls.explicit)
#: The explicit laws' names.
EXPLICIT_LAWS = tuple(name for name, cls in SOLVER_MAP.items() if cls.explicit)


def make_solver(name, S, bounds, **options):
    """Build the law called ``name`` (a key of :data:`SOLVER_MAP`) for S and the bounds.

    options: any of :data:`OPTION_CHECKS` (``alpha``, ``e0``, ``max_iter``, ``gpad_stop``);
    each is checked once, including those the chosen law does not take, so a configuration
    is valid or not whatever law it selects.
    """
    cls = SOLVER_MAP.get(name)
    if cls is None:
        raise ValueError(f'unknown solver {name!r}; choose one of {", ".join(SOLVER_MAP)}')
    unused = {k: v for k, v in options.items() if k not in cls.OPTIONS}
    check_options(**unused)
    return cls(S, bounds, **{k: v for k, v in options.items() if k in cls.OPTIONS})
