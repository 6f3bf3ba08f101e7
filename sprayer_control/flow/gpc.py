"""Generalized Predictive Control in Rossiter's Toeplitz/Hankel form (seed 000 §2).

The CARIMA model is ``A Δy(k) = z^-d B Δu(k) + T ε(k)`` with ``Ã = AΔ``. With
``n = z^-d B`` written ``n1 z^-1 + n2 z^-2 + ...`` the predictor is

    y→(k+1) = H Δu→(k) + P Δu←(k-1) + Q y←(k)

with ``H = C_A^-1 C_n``, ``P = C_A^-1 H_n``, ``Q = -C_A^-1 H_A`` (C = lower-triangular
Toeplitz, H_ = Hankel), ``y←(k) = [y(k) ... y(k-na)]`` and
``Δu←(k-1) = [Δu(k-1) ... Δu(k-nb+1)]``. A T-filter replaces P and Q by
``P̃ = C_T P - H H_T`` and ``Q̃ = C_T Q + H_T`` acting on the filtered past ``Δu/T``, ``y/T``.

The cost ``J = δ Σ_{N1..N2} e² + λ Σ_{1..Nu} Δu²`` gives the compact law
``Δu→ = -S^-1 a`` with ``S = δ H1ᵀH1 + λI`` and ``a = X [Δu←; y←; r]``,
``X = [δH1ᵀP, δH1ᵀQ, -δH1ᵀL]`` (seed eq 6), H1 the rows N1..N2 and first Nu columns of H.
"""

from dataclasses import dataclass, field
import math

import numpy as np
from scipy.linalg import toeplitz

from sprayer_control.flow.memory import SignalHistory
from sprayer_control.flow.model import PolyModel
from sprayer_control.flow.solvers import QpResult


def lower_toeplitz(coeffs, n):
    """n x n lower-triangular Toeplitz matrix whose first column starts with ``coeffs``."""
    col = np.zeros(n)
    c = np.asarray(coeffs, dtype=float)[:n]
    col[:c.size] = c
    return toeplitz(col, np.zeros(n))


def hankel_tail(coeffs, n, m):
    """n x m Hankel matrix with entry (i, j) = coeffs[i + j] (zero past the end)."""
    c = np.asarray(coeffs, dtype=float)
    out = np.zeros((n, m))
    for i in range(n):
        k = c[i:i + m]
        out[i, :k.size] = k
    return out


def validate_t_filter(t):
    """Return T as a monic coefficient array, or raise ValueError if it is unusable."""
    t = np.atleast_1d(np.asarray(t, dtype=float))
    if t.ndim != 1 or t.size == 0 or not np.all(np.isfinite(t)):
        raise ValueError(f'T must be a non-empty list of finite coefficients, got {t.tolist()}')
    if not np.isclose(t[0], 1.0):
        raise ValueError(f'T must be monic (t0 = 1), got t0 = {t[0]}')
    if t.size > 1:
        roots = np.roots(t)
        if roots.size and np.max(np.abs(roots)) >= 1.0:
            raise ValueError(
                f'T must have all roots inside the unit circle (the past signals are filtered '
                f'by 1/T); roots {np.round(roots, 4).tolist()}')
    return t


@dataclass(frozen=True)
class GpcTuning:
    """GPC horizons and weights.

    n1, n2: first and last predicted sample of the cost, counted from k+1 (1 <= n1 <= n2).
    nu: control horizon (1 <= nu <= n2).
    lam: weight λ on Δu² (>= 0; λ = 0 needs H1 of full column rank).
    delta: weight δ on e² (> 0).
    t: T-filter coefficients from z^0, ``[1]`` for none.
    """

    n2: int = 20
    nu: int = 3
    lam: float = 1.0
    delta: float = 1.0
    n1: int = 1
    t: tuple = (1.0,)

    def __post_init__(self):
        for name in ('n1', 'n2', 'nu'):
            v = getattr(self, name)
            if int(v) != v:
                raise ValueError(f'{name} must be a whole number, got {v}')
            object.__setattr__(self, name, int(v))
        if self.n1 < 1:
            raise ValueError(f'N1 must be >= 1, got {self.n1}')
        if self.n2 < self.n1:
            raise ValueError(f'N2 ({self.n2}) must be >= N1 ({self.n1})')
        if not 1 <= self.nu <= self.n2:
            raise ValueError(f'Nu must be in [1, N2 = {self.n2}], got {self.nu}')
        if not np.isfinite(self.lam) or self.lam < 0.0:
            raise ValueError(f'lambda must be >= 0, got {self.lam}')
        if not np.isfinite(self.delta) or self.delta <= 0.0:
            raise ValueError(f'delta must be > 0, got {self.delta}')
        object.__setattr__(self, 't', tuple(validate_t_filter(self.t).tolist()))
        object.__setattr__(self, 'lam', float(self.lam))
        object.__setattr__(self, 'delta', float(self.delta))


@dataclass
class GpcDesign:
    """The predictor and control-law matrices of one (model, tuning) pair.

    Attributes (Np = N2, rows of the cost are N1..N2):
      H (Np x Np), P (Np x n_du), Q (Np x n_y): predictor, with P, Q the T-filtered
        P̃, Q̃ when T != 1 (then the past signals fed to :meth:`a_vector` are Δu/T, y/T).
      S (Nu x Nu), X (Nu x (n_du + n_y + 1)): compact law, columns of X ordered Δu←, y←, r.
      R (Nu x (N2 - N1 + 1)): the weights of a known future reference r(k+N1..k+N2)
        (``-δ H1ᵀ``); with a constant one its rows sum to X's last column.
      n_du = len(Δu←), n_y = len(y←).
    """

    model: PolyModel
    tuning: GpcTuning
    H: np.ndarray = field(init=False, repr=False)
    P: np.ndarray = field(init=False, repr=False)
    Q: np.ndarray = field(init=False, repr=False)
    S: np.ndarray = field(init=False, repr=False)
    X: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        # Overflow is checked for below, with a reason, instead of numpy's warnings.
        with np.errstate(over='ignore', invalid='ignore', divide='ignore'):
            try:
                self._design()
            except np.linalg.LinAlgError as exc:
                raise ValueError(f'the design model cannot be designed for ({exc}): '
                                 f'{self._degenerate()}') from None

    def _degenerate(self):
        return (f'its predictions over N2 = {self.tuning.n2} samples overflow or vanish: A or B '
                f'are far too large or small, or A is unstable; check model_a and model_b, '
                f'and their units (duty % in, flow l/min out)')

    def _design(self):
        m, tu = self.model, self.tuning
        n = m.numerator
        if n[0] != 0.0:
            raise ValueError('the GPC model must be strictly proper (b0 = 0 or delay >= 1)')
        nb_coeffs = n[1:]                      # n1 .. n_nb
        nb = nb_coeffs.size
        a_tilde = np.convolve(m.a, [1.0, -1.0])
        na = m.na
        t = np.asarray(tu.t)
        nt = t.size - 1
        npred = tu.n2

        c_a = lower_toeplitz(a_tilde, npred)
        h_a = hankel_tail(a_tilde[1:], npred, na + 1)
        c_n = lower_toeplitz(nb_coeffs, npred)
        n_du = max(nb - 1, nt)
        n_y = max(na + 1, nt)
        h_n = hankel_tail(nb_coeffs[1:], npred, n_du)
        H = np.linalg.solve(c_a, c_n)
        P = np.linalg.solve(c_a, h_n)
        Q = np.zeros((npred, n_y))
        Q[:, :na + 1] = -np.linalg.solve(c_a, h_a)
        if nt > 0:
            c_t = lower_toeplitz(t, npred)
            P = c_t @ P - H @ hankel_tail(t[1:], npred, n_du)
            Q = c_t @ Q + hankel_tail(t[1:], npred, n_y)
        if not (np.all(np.isfinite(H)) and np.all(np.isfinite(P)) and np.all(np.isfinite(Q))):
            raise ValueError(f'the design model is degenerate: {self._degenerate()}')
        rows = slice(tu.n1 - 1, tu.n2)
        h1 = H[rows, :tu.nu]
        if np.max(np.abs(h1[:, 0])) <= 1e-12 * np.max(np.abs(nb_coeffs)):
            # Else K = 0: a controller that never acts, and looks stable doing it.
            dead = int(np.flatnonzero(n)[0])
            raise ValueError(
                f'no predicted output N1..N2 = {tu.n1}..{tu.n2} responds to Δu(k): the '
                f'model answers after {dead} samples, so N2 must be at least {dead}')
        d = tu.delta
        S = d * h1.T @ h1 + tu.lam * np.eye(tu.nu)
        if not np.all(np.isfinite(S)):
            raise ValueError(f'the design model is degenerate: {self._degenerate()}')
        if np.linalg.cond(S) > 1e12:
            raise ValueError(
                'S = δ H1ᵀH1 + λI is singular: with λ = 0 the rows N1..N2 must see every '
                'move of the control horizon (increase N2 or λ, or decrease Nu)')
        R = -d * h1.T
        X = np.hstack([d * h1.T @ P[rows], d * h1.T @ Q[rows], R.sum(axis=1)[:, None]])
        if not np.all(np.isfinite(X)):
            raise ValueError(f'the design model is degenerate: {self._degenerate()}')
        self.H, self.P, self.Q, self.S, self.X, self.R = H, P, Q, S, X, R
        self.n_du, self.n_y = n_du, n_y

    @property
    def filtered(self):
        """True when a T-filter other than 1 is in use."""
        return len(self.tuning.t) > 1

    def unconstrained_gain(self):
        """First row of ``-S^-1 X``: ``Δu(k) = K [Δu←; y←; r]`` without constraints."""
        return -np.linalg.solve(self.S, self.X)[0]

    def future_rows(self, future):
        """The reference over the cost's rows, r(k+N1..k+N2) (shape N2 - N1 + 1), from a
        known future ``future`` = r(k+1), r(k+2), ... (at least one value; one shorter than
        N2 is held at its last value, one longer is cut)."""
        f = np.asarray(future, dtype=float).ravel()
        if f.size == 0:
            raise ValueError('a future reference needs at least one value')
        n1, n2 = self.tuning.n1, self.tuning.n2
        if f.size < n2:
            f = np.concatenate([f, np.full(n2 - f.size, f[-1])])
        return f[n1 - 1:n2]

    def a_vector(self, du_past, y_past, r, future=None):
        """``a = X [Δu←; y←; r]`` (shape Nu) for the (filtered, if T != 1) past signals;
        with ``future`` (see :meth:`future_rows`) the constant r is replaced by it."""
        a = self.X[:, :self.n_du] @ du_past + self.X[:, self.n_du:-1] @ y_past
        if future is None:
            return a + self.X[:, -1] * r
        return a + self.R @ self.future_rows(future)

    def polynomial_law(self):
        """The unconstrained law as polynomials in z^-1.

        ``(T - C) Δũ = F ỹ + g r`` with ``Δũ = Δu/T``, ``ỹ = y/T``, so that
        ``Δu = (F y + g T r) / (T - C)``. Returns ``(c, f, g)``: c = [0, c1, ...] (C from
        z^0), f = [f0, f1, ...] (F from z^0) and the reference gain g.
        """
        k = self.unconstrained_gain()
        c = np.concatenate([[0.0], k[:self.n_du]])
        f = k[self.n_du:self.n_du + self.n_y]
        return c, f, float(k[-1])

    def closed_loop_poles(self, plant=None):
        """Poles of the unconstrained loop with ``plant`` (default: the design model).

        Roots of ``AΔ(T - C) - z^-d B F``: with the design model they are the nominal
        closed-loop poles and include the roots of T.
        """
        plant = self.model if plant is None else plant
        c, f, _ = self.polynomial_law()
        t = np.asarray(self.tuning.t)
        n = max(t.size, c.size)
        t_minus_c = np.zeros(n)
        t_minus_c[:t.size] += t
        t_minus_c[:c.size] -= c
        lhs = np.convolve(np.convolve(plant.a, [1.0, -1.0]), t_minus_c)
        rhs = np.convolve(plant.numerator, f)
        m = max(lhs.size, rhs.size)
        char = np.zeros(m)
        char[:lhs.size] += lhs
        char[:rhs.size] -= rhs
        return np.roots(np.trim_zeros(char, 'b'))

    def as_dict(self):
        """Matrices as nested lists, for JSON output."""
        return {
            'S': self.S.tolist(), 'X': self.X.tolist(), 'H': self.H.tolist(),
            'P': self.P.tolist(), 'Q': self.Q.tolist(),
            'columns': {'du_past': self.n_du, 'y_past': self.n_y, 'r': 1},
        }


@dataclass(slots=True)
class StepResult:
    """One controller step.

    u: applied input [model u units], within the bounds. du: u - u(k-1).
    r, y: reference and measurement used. qp: the solver's
    :class:`~sprayer_control.flow.solvers.QpResult`.
    saturated: True when u sits on a finite u_min or u_max.
    """

    u: float
    du: float
    r: float
    y: float
    qp: object
    saturated: bool


class GpcController:
    """GPC that steps once per sample: ``step(r, y) -> StepResult``.

    design: :class:`GpcDesign`; bounds: :class:`~sprayer_control.flow.bounds.InputBounds`;
    solver (see :func:`~sprayer_control.flow.solvers.make_solver`): either a
    :class:`~sprayer_control.flow.solvers.ControlQp` built for ``design.S`` and ``bounds``
    (the constrained GPC), or an :class:`~sprayer_control.flow.explicit_laws.ExplicitLaw`:
    the unconstrained law ``Δu = K x`` (the equivalent filtered Smith predictor, seed 002)
    with one of the anti-windup schemes of :mod:`~sprayer_control.flow.explicit_laws`.

    Every memory is kept up to date at every step whatever runs: the measured y, the applied
    Δu, the Δu the explicit laws computed (the applied one when the running law computes
    none), the output-modified y (the measured one unless Alg 5 clipped) and the internal
    u of ``psf_none`` (the applied one unless it runs). So :meth:`configure` can swap the
    design, bounds or solver between two steps without a bump: u continues from the last
    applied value, the past signals are re-filtered for a new T, and a law switched in
    finds the memory it would have had if the input had been its own.
    """

    HISTORY = 256
    #: Largest |r| and |y| a step takes [model units]: beyond it the law could overflow.
    MAX_MAGNITUDE = 1e100

    def __init__(self, design, bounds, solver, u0=0.0):
        self._y = SignalHistory(self.HISTORY)          # measured y
        self._du = SignalHistory(self.HISTORY)         # applied Δu
        self._du_law = SignalHistory(self.HISTORY)     # Δu computed by psf_none / psf_incremental
        self._y_mod = SignalHistory(self.HISTORY)      # y, or y* where psf_output_mod clipped
        self.initialized = False
        self.u = float(u0)
        #: The free-running law's own, unclipped input (the applied one unless it runs).
        self.u_free = self.u
        self.design = self.bounds = self.solver = None
        self.configure(design, bounds, solver)

    @staticmethod
    def check(design, bounds, solver):
        """Raise ValueError unless ``solver`` fits ``design`` and ``bounds``; returns the
        unconstrained gain K (shape n_du + n_y + 1) for an explicit law, else None."""
        longest = max(design.n_du, design.n_y, len(design.tuning.t))
        if longest > GpcController.HISTORY:
            raise ValueError(f'the law reads {longest} past samples; the controller keeps '
                             f'{GpcController.HISTORY} (shorten A, B, the delay or T)')
        if solver.S.shape != design.S.shape or not np.allclose(solver.S, design.S):
            raise ValueError('the solver was built for a different design (S differs)')
        if solver.bounds != bounds:
            raise ValueError('the solver was built for different bounds')
        if not solver.explicit:
            return None
        k = design.unconstrained_gain()
        solver.check(design, k)
        return k

    def configure(self, design, bounds, solver):
        """Use a new design, bounds and solver from the next step on."""
        k = self.check(design, bounds, solver)
        new_t = np.asarray(design.tuning.t)
        old_t = None if self.design is None else np.asarray(self.design.tuning.t)
        self.design, self.bounds, self.solver = design, bounds, solver
        self._law = law = solver if solver.explicit else None
        self._free_running = law is not None and law.free_running
        if k is not None:
            n_du, n_y = design.n_du, design.n_y
            self._k_du, self._k_y = k[:n_du].tolist(), k[n_du:n_du + n_y].tolist()
            self._k_r = float(k[-1])
            self._k_future = -np.linalg.solve(design.S, design.R)[0]
            self._law_du = self._du_law if law.reads_own_du else self._du
            self._law_y = self._y_mod if law.reads_modified_y else self._y
        self._t = new_t
        self._t_seq = tuple(new_t.tolist())
        if self.initialized and (old_t is None or old_t.shape != new_t.shape or
                                 not np.array_equal(old_t, new_t)):
            for history in (self._y, self._du, self._du_law, self._y_mod):
                history.refilter(new_t)

    def reset(self, y0, u0=None):
        """Start from steady state: past outputs all ``y0``, past increments zero."""
        if u0 is not None:
            self.u = float(u0)
        self.u_free = self.u
        for history in (self._y, self._y_mod):
            history.fill(float(y0), self._t)
        for history in (self._du, self._du_law):
            history.fill(0.0, self._t)
        self.initialized = True

    def step(self, r, y, future=None):
        """Compute and apply the input for this sample from reference r and measurement y.

        ``future``: the reference ahead when it is known, r(k+1), r(k+2), ... (held at its
        last value up to N2, see :meth:`GpcDesign.future_rows`): the cost then tracks it
        instead of a constant r (preview); ``[r] * N2`` gives the same step as None.

        Raises ValueError for a non-finite r, y or future, or when they make the law's
        input non-finite (a value so large that the law overflows), leaving the controller
        as it was: one NaN in the memory would poison every later step.
        """
        r, y = float(r), float(y)
        if not (abs(r) <= self.MAX_MAGNITUDE and abs(y) <= self.MAX_MAGNITUDE):
            raise ValueError(f'reference and measurement must be finite and within '
                             f'±{self.MAX_MAGNITUDE:g}, got r={r}, y={y}')
        if future is not None:
            future = np.asarray(future, dtype=float).ravel()
            if future.size == 0 or not np.all(np.abs(future) <= self.MAX_MAGNITUDE):
                raise ValueError(f'the future reference must be non-empty, finite and within '
                                 f'±{self.MAX_MAGNITUDE:g}, got {future.tolist()}')
        if not self.initialized:
            self.reset(y)
        d, t = self.design, self._t_seq
        self._y.push_undoable(y, t)
        self._y_mod.push_undoable(y, t)
        u_prev, u_free = self.u, self.u_free
        if self._law is None:
            a = d.a_vector(self._du.newest_filt(d.n_du), self._y.newest_filt(d.n_y), r,
                           future)
            if self.bounds.conflict(u_prev):
                # No input meets both bounds: no QP to solve; clip() keeps the amplitude.
                du_free = -self.solver.S_inv @ a
                qp = QpResult(du_free, 0, 'bounds_conflict',
                              self.bounds.violation(u_prev, u_prev + float(du_free[0])))
            else:
                qp = self.solver.solve(a, u_prev)
            asked = u_prev + float(qp.du[0])
            u = self.bounds.clip(u_prev, asked)
            du_law = u - u_prev
        else:
            qp, u, du_law, asked = self._explicit(r, u_prev, future)
        if not math.isfinite(asked):
            self._y.undo_push()
            self._y_mod.undo_push()
            self.u_free = u_free
            raise ValueError(f'the law\'s input is not finite for r={r}, y={y} (they overflow '
                             f'the law): step refused, the controller is as it was')
        du = u - u_prev
        self._du.push(du, t)
        self._du_law.push(du_law, t)
        self.u = u
        if not self._free_running:
            self.u_free = u
        return StepResult(u, du, r, y, qp, self.bounds.on_bound(u))

    def _explicit(self, r, u_prev, future=None):
        """One step of the explicit law: (QpResult, applied u, Δu for the law memory, the
        input the law asked for)."""
        law = self._law
        reference = self._k_r * r if future is None else \
            float(self._k_future @ self.design.future_rows(future))
        du_law = (self._law_du.dot_filt(self._k_du) + self._law_y.dot_filt(self._k_y)) + \
            reference
        u_asked = law.asked(self, u_prev, du_law)
        u = self.bounds.clip(u_prev, u_asked)
        law.clipped(self, u, u_asked)
        # clip() returns u_asked unchanged only when it is within every bound.
        status, violation = 'explicit', 0.0
        if u != u_asked:
            violation = self.bounds.violation(u_prev, u_asked)
            if self.bounds.conflict(u_prev):
                status = 'bounds_conflict'
        qp = QpResult(np.array([u_asked - u_prev]), 0, status, violation)
        return qp, u, (du_law if self._law_du is self._du_law else u - u_prev), u_asked

    @property
    def gain_on_y0(self):
        """The explicit law's gain on y(k) (K_y0)."""
        return self._k_y[0]

    def modify_newest_output(self, delta):
        """Shift the output-modified y(k) by ``delta``: the y*(k) of seed eq 3.26, such that
        K x* is the applied Δu (only the y(k) term of x changes)."""
        self._y_mod.shift_newest(delta)

    def hold(self, y, u=None):
        """Record a sample during which the controller did not control: the input was held
        (``u`` None) or set to ``u``, e.g. while it waits for a setpoint, so that a later
        :meth:`step` starts bumplessly. Raises ValueError for a non-finite y or u."""
        y = float(y)
        if not (math.isfinite(y) and (u is None or math.isfinite(float(u)))):
            raise ValueError(f'measurement and input must be finite, got y={y}, u={u}')
        if not self.initialized:
            self.reset(y)
        du = 0.0 if u is None else float(u) - self.u
        for history in (self._y, self._y_mod):
            history.push(y, self._t_seq)
        for history in (self._du, self._du_law):
            history.push(du, self._t_seq)
        self.u += du
        self.u_free = self.u

    def predicted_measurement(self):
        """The design model's one-step prediction of this sample's y from the memory:
        ``Δy(k) = -Σ a_i Δy(k-i) + Σ n_j Δu(k-j)``, ``ŷ(k) = y(k-1) + Δy(k)``. What a step
        uses when its measurement is missing (raw, unfiltered signals; call before
        :meth:`step`)."""
        if not self.initialized:
            raise ValueError('no memory to predict from yet')
        m = self.design.model
        a = np.asarray(m.a[1:])
        n = m.numerator[1:]
        y = self._y.raw
        dy = y[:a.size] - y[1:a.size + 1]                  # Δy(k-1), Δy(k-2), ...
        return float(y[0] - a @ dy + n @ self._du.raw[:n.size])

    def stop(self, u=0.0):
        """Set the input to ``u`` with no measurement to record (a stale sensor): the
        memory restarts, from steady state, at the next :meth:`step` or :meth:`hold`."""
        self.u = self.u_free = float(u)
        self.initialized = False
