"""Identify the flow loop's CARIMA/ARMAX model from a recorded test.

The model is the one the GPC is designed from (:class:`~sprayer_control.flow.model.PolyModel`)
with a noise polynomial C:

    A(z^-1) y(k) = z^-nk beta(z^-1) u(k) + C(z^-1) e(k),   e white,

A monic of order na, beta of nb coefficients, nk >= 1 samples of dead time from a command
to its first effect on the record (:mod:`~sprayer_control.commissioning.experiment`'s
convention, so nk includes the loop's own sample), C monic of order nc (nc = 0: ARX). As a
PolyModel: ``b = [0, beta...]`` (the leading 0 the sampling delay) and ``delay = nk - 1``.

Estimation: ARX by least squares, then ARMAX by prediction-error minimisation
(Levenberg-Marquardt on the one-step errors, the noise filter's initial state estimated
with it), started from the ARX fit with C = 1 and, when nc >= na, also with C = A on an
instrumental-variable estimate of A and beta (and, when the estimate has a slow pole, from
Hannan-Rissanen estimates); the lowest cost of a predictor that runs (C's roots inside
the unit circle) is kept.
Structure: every (na, nb, nk) of the grid is fitted on the first 2/3 of the record and
scored by the simulated-output fit (NRMSE %) on the last 1/3; the smallest structure within
:data:`FIT_MARGIN_PCT` of the best whose residuals pass the tests is chosen. Checks on the
validation third: whiteness of the one-step errors (Ljung-Box at 1 %) and their
independence of past inputs; parameter standard deviations from the covariance
sigma^2 (J^T J)^-1 of the estimate (J = Phi, the regressors, for ARX).

Library decision (Apache-2.0 project; evaluated Dec 2026):
- SysIdentPy 0.9.0 (BSD-3-Clause): rejected, its metadata pins ``numpy<=2.3.5,>=1.19.2``;
  pip refuses it next to our ``numpy==2.4.6`` ("ResolutionImpossible ... sysidentpy 0.9.0
  depends on numpy<=2.3.5"). It imports with 2.4.6 when forced with --no-deps, but a pin
  that pip cannot install is no dependency.
- SIPPY (sippy_unipi 1.0.1): resolves with our pins and fits ARX/ARMAX of given orders and
  delay, but it is LGPL-3.0-or-later and brings casadi 3.8.2 (LGPL-3.0, 277 MB installed)
  and sympy (80 MB) for what is here a hundred lines of numpy/scipy; it gives no parameter
  covariance and no held-out structure selection, which we would write anyway.
Hence plain least squares and MINPACK's Levenberg-Marquardt (scipy.optimize.leastsq).
"""

from dataclasses import dataclass, field
import itertools

import numpy as np
from scipy.optimize import leastsq
from scipy.signal import lfilter, lfiltic
from scipy.stats import chi2, norm

from sprayer_control.commissioning.experiment import ExperimentError
from sprayer_control.commissioning.parameter_ellipsoid import ParameterEllipsoid
from sprayer_control.flow.model import PolyModel

#: Share of the record used for estimation; the rest validates.
ESTIMATION_SHARE = 2.0 / 3.0
#: A structure within this many fit points [%] of the best one is as good (parsimony).
FIT_MARGIN_PCT = 0.5
#: Lags of the whiteness and cross-correlation tests.
TEST_LAGS = 20
#: Significance of the residual tests (1 %: the 99 % band).
TEST_ALPHA = 0.01
#: Default grid: orders of A and B, largest delay (PolyModel.delay = nk - 1) [samples].
NA_MAX, NB_MAX, DELAY_MAX = 4, 3, 5
#: Budget of residual evaluations of one prediction-error fit.
MAX_EVALUATIONS = 100
#: Its relative tolerance on the cost and the parameters (a worse one moves the estimate by
#: far less than its standard deviation).
FIT_TOLERANCE = 1e-8
#: Largest growth a model's slowest mode may show over the samples it is simulated on: an
#: integrator's estimated root lands on either side of z = 1 (1 + 1e-5 grows by 1 % over
#: 1000 samples, 1 + 1e-3 doubles over 700), a root that more than doubles its mode over
#: the validation part is an unstable estimate, not an integrator.
MAX_MODE_GROWTH = 2.0
#: A record's constant (its operating point) is estimated when it is this many standard
#: deviations from zero.
OFFSET_T = 4.0


#: A root within this of z = 1 may be an integrator's estimate (DesignRules.integrator_tol).
NEAR_INTEGRATOR = 0.01


def is_simulable(a, samples):
    """True when A has no root outside the unit circle (1e-6 of round-off) but for an
    integrator's estimate, a root near z = 1 whose mode grows by at most
    :data:`MAX_MODE_GROWTH` over ``samples``."""
    roots = np.roots(a)
    near = np.abs(roots - 1.0) <= NEAR_INTEGRATOR
    rho = float(np.max(np.abs(roots[near]), initial=0.0))
    if np.any(np.abs(roots[~near]) > 1.0 + 1e-6):
        return False
    return rho <= 1.0 or samples * np.log(rho) <= np.log(MAX_MODE_GROWTH)


@dataclass(frozen=True)
class Structure:
    """Orders na (A), nb (coefficients of beta), nk (dead time, samples >= 1), nc (C);
    integrator: A = (1 - z^-1) A' with the root at 1 known (na >= 1 counts it), A'
    estimated from the differenced record; output_error: C = A (nc = na), the model
    y = z^-nk beta / A u + e with white e on the output (the flowmeter's noise), A and beta
    estimated alone; nd > 0: Box-Jenkins, y = z^-nk beta / A u + C / D e, the plant's A
    (na, called F in the literature) and the noise's D (nd) apart, fitted as the ARMAX
    (D A) y = z^-nk (D beta) u + (C A) e (:meth:`armax`)."""

    na: int
    nb: int
    nk: int
    nc: int
    integrator: bool = False
    output_error: bool = False
    nd: int = 0

    def __post_init__(self):
        if self.output_error and self.nc != self.na:
            raise ValueError(f'an output-error structure has C = A: nc {self.nc} != na '
                             f'{self.na}')
        if self.nd and (self.integrator or self.output_error):
            raise ValueError('a Box-Jenkins structure (nd > 0) has no known integrator and '
                             'is not output-error')

    @property
    def box_jenkins(self):
        return self.nd > 0

    def armax(self):
        """The ARMAX structure of the same predictor: itself, or for Box-Jenkins
        (na + nd, nb + nd, nk, nc + na)."""
        if not self.box_jenkins:
            return self
        return Structure(self.na + self.nd, self.nb + self.nd, self.nk, self.nc + self.na)

    @property
    def parameters(self):
        """Number of model coefficients (A's na, B's nb, C's nc, D's nd)."""
        return self.na + self.nb + self.nc + self.nd

    @property
    def free_parameters(self):
        """Number of estimated coefficients (a known integrator is not one; C = A of an
        output-error structure neither)."""
        return self.parameters - int(self.integrator) - (self.nc if self.output_error else 0)

    def label(self):
        """The structure as the CLI prints it (delay as PolyModel.delay)."""
        return (f'na={self.na} nb={self.nb} delay={self.nk - 1} nc={self.nc}'
                + (' integrator' if self.integrator else '')
                + (' output-error' if self.output_error else '')
                + (f' nd={self.nd} box-jenkins' if self.box_jenkins else ''))


@dataclass(frozen=True)
class Whiteness:
    """Residual tests on the validation one-step errors.

    autocorr: r_ee(tau)/r_ee(0), tau = 1..lags; band: the 99 % band +-z/sqrt(N);
    ljung_box_q, ljung_box_p: the statistic and its p-value (chi2 with lags dof, see
    :func:`residual_tests`); crosscorr: r_eu(tau) normalised, tau = 1..lags (past inputs;
    lag 0 is left out, a closed loop correlates it); cross_q, cross_p: the input test's
    statistic against chi2(lags).
    white: Ljung-Box passes; independent: the cross test passes; ok: both.
    """

    autocorr: np.ndarray
    band: float
    ljung_box_q: float
    ljung_box_p: float
    crosscorr: np.ndarray
    cross_q: float
    cross_p: float

    @property
    def white(self):
        return self.ljung_box_p >= TEST_ALPHA

    @property
    def independent(self):
        return self.cross_p >= TEST_ALPHA

    @property
    def ok(self):
        return self.white and self.independent

    @property
    def outside_band(self):
        """Lags of the autocorrelation outside the 99 % band."""
        return int(np.sum(np.abs(self.autocorr) > self.band))

    def as_dict(self):
        return {'white': self.white, 'independent': self.independent, 'ok': self.ok,
                'ljung_box_q': self.ljung_box_q, 'ljung_box_p': self.ljung_box_p,
                'cross_q': self.cross_q, 'cross_p': self.cross_p, 'band': self.band,
                'outside_band': self.outside_band, 'lags': int(self.autocorr.size)}


@dataclass(frozen=True)
class Candidate:
    """One fitted structure: its validation fit [%], one-step residual std [l/min],
    whether its residuals pass both tests (:attr:`Whiteness.ok`) and its model (a PolyModel
    as :attr:`Identification.model`; None when the fit is degenerate)."""

    structure: Structure
    fit_pct: float
    noise_std_lpm: float
    residuals_ok: bool
    model: PolyModel = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class Fit:
    """Estimated polynomials of one structure: a (na+1,), beta (nb,), c (nc+1,), their
    covariance over [a1.., beta.., c1..], the residual variance [(l/min)^2], the initial
    state zi of 1/C, and duty0 [%]: the model is A y = z^-nk beta (u - duty0) + C e.
    plant: for a Box-Jenkins structure (whose a, beta, c are those of its ARMAX form) the
    plant's (a, beta, covariance over [a1.., beta..]) and the noise's (c, d, covariance
    over [c1.., d1..]); None otherwise."""

    structure: Structure
    a: np.ndarray
    beta: np.ndarray
    c: np.ndarray
    cov: np.ndarray
    sigma2: float
    zi: np.ndarray = field(repr=False)
    duty0: float = 0.0
    plant: tuple = field(default=None, repr=False)

    @property
    def numerator(self):
        """z^-nk beta from z^0."""
        return np.concatenate([np.zeros(self.structure.nk), self.beta])


@dataclass(frozen=True)
class Identification:
    """The identified model and its checks.

    model: the PolyModel (a, b from z^0 with the sampling 0, delay = nk - 1, Ts) as
      ``sprayer-gpc-design --a --b --delay`` and the flow controller's model_* take it;
    c: C from z^0; fit_pct: simulated-output fit on the validation third [%];
    noise_std_lpm: std of the one-step errors on it [l/min]; whiteness: :class:`Whiteness`;
    std_a, std_b: standard deviations of a (from a0, 0 for the fixed 1) and b (0 for the
    fixed zero); std_c likewise; candidates: every structure tried, best fit first;
    structure: the chosen one; n_estimation, n_validation: samples of each part;
    duty0_pct: the duty [%] at which the model's flow is 0 when the record shows a
    constant (the model is of deviations from it: A y = B (u - duty0)), else 0;
    cov: the covariance of [a1.., beta..] (shape (na + nb, na + nb)); d, std_d: a
    Box-Jenkins structure's noise denominator D from z^0 and its std ((1.0,) otherwise: C
    is then the ARMAX's, the noise C / A); cov_scale: the factor (>= 1) by which the
    validation part finds ``cov`` optimistic (:func:`validation_scale`), which
    :func:`plant_set` applies; record: the record's (flow, duty) arrays, shape (n,) each,
    from which :func:`plant_ellipsoid` scores plants by their cost on it; fit: the chosen
    structure's fit, from which it builds that cost (:class:`RecordLikelihood`).
    """

    model: PolyModel
    c: tuple
    fit_pct: float
    noise_std_lpm: float
    whiteness: Whiteness
    std_a: tuple
    std_b: tuple
    std_c: tuple
    candidates: tuple
    structure: Structure
    n_estimation: int
    n_validation: int
    duty0_pct: float = 0.0
    cov: np.ndarray = field(default=None, compare=False, repr=False)
    d: tuple = (1.0,)
    std_d: tuple = (0.0,)
    cov_scale: float = 1.0
    record: tuple = field(default=None, compare=False, repr=False)
    fit: object = field(default=None, compare=False, repr=False)

    def as_params(self):
        """The flow_controller parameters of the model."""
        m = self.model
        return {'sample_time_s': m.sample_time_s, 'model_a': list(m.a), 'model_b': list(m.b),
                'model_delay': m.delay}

    def as_dict(self):
        """JSON-able: a, b, delay as sprayer-gpc-design takes them, and the checks."""
        m = self.model
        return {'a': list(m.a), 'b': list(m.b), 'delay': m.delay,
                'sample_time_s': m.sample_time_s, 'c': list(self.c), 'fit_pct': self.fit_pct,
                'noise_std_lpm': self.noise_std_lpm, 'std_a': list(self.std_a),
                'std_b': list(self.std_b), 'std_c': list(self.std_c), 'd': list(self.d),
                'std_d': list(self.std_d),
                'structure': {'na': self.structure.na, 'nb': self.structure.nb,
                              'delay': self.structure.nk - 1, 'nc': self.structure.nc,
                              'integrator': self.structure.integrator,
                              'output_error': self.structure.output_error,
                              'nd': self.structure.nd},
                'whiteness': self.whiteness.as_dict(),
                'n_estimation': self.n_estimation, 'n_validation': self.n_validation,
                'duty0_pct': self.duty0_pct,
                'candidates': [{'na': c.structure.na, 'nb': c.structure.nb,
                                'delay': c.structure.nk - 1, 'nc': c.structure.nc,
                                'fit_pct': c.fit_pct if np.isfinite(c.fit_pct) else None,
                                'noise_std_lpm': c.noise_std_lpm,
                                'residuals_ok': c.residuals_ok}
                               for c in self.candidates]}


def _start(s):
    """First sample whose regressors are all in the record."""
    return max(s.na, s.nk + s.nb - 1)


def _arx_regressors(y, u, s):
    k0 = _start(s)
    rows = np.arange(k0, y.size)
    cols = [-y[rows - i] for i in range(1, s.na + 1)]
    cols += [u[rows - s.nk - j] for j in range(s.nb)]
    return np.column_stack(cols), y[rows]


def _fir(b, x):
    """``lfilter(b, [1.0], x)`` of a 1-D ``x``, computed as lfilter computes it (the first
    x.size samples of the convolution, the same floats) without its argument handling,
    which costs several times the convolution of these records' length (a fit evaluates
    this thousands of times)."""
    return np.convolve(b, x)[:x.size]


def _levenberg_marquardt(residuals, x0, jacobian, maxfev=MAX_EVALUATIONS, gtol=1e-8):
    """MINPACK's lmder from ``x0`` (``residuals(x)``, ``jacobian(x)``: shapes (m,) and (m,
    x.size)) with the tolerances above (``maxfev`` evaluations at most; ``gtol`` 0: no test
    on the gradient): least_squares(method='lm', x_scale='jac') calls the same routine with
    the same arguments, and adds its wrappers' cost to every evaluation. full_output: a
    search that spends its budget ends where it got, without a warning. Fewer residuals
    than unknowns is a ValueError, as least_squares raises it."""
    try:
        return leastsq(residuals, np.asarray(x0, float), Dfun=jacobian, full_output=True,
                       ftol=FIT_TOLERANCE, xtol=FIT_TOLERANCE, gtol=gtol, maxfev=maxfev)[0]
    except TypeError as exc:            # leastsq's "Improper input"
        raise ValueError(str(exc)) from exc


def _equation_error(theta, y, u, s):
    """w(k) = A y(k) - z^-nk beta u(k) for k >= the start (no initial condition needed)."""
    a = np.concatenate([[1.0], theta[:s.na]])
    beta = theta[s.na:s.na + s.nb]
    num = np.concatenate([np.zeros(s.nk), beta])
    k0 = _start(s)
    return (_fir(a, y) - _fir(num, u))[k0:]


def _split(x, s):
    """(a, beta, c, zi) of the parameter vector [a1.., beta.., c1.., zi..]."""
    a = np.concatenate([[1.0], x[:s.na]])
    beta = x[s.na:s.na + s.nb]
    c = np.concatenate([[1.0], x[s.na + s.nb:s.parameters]])
    return a, beta, c, x[s.parameters:]


def _residuals(x, y, u, s):
    """One-step errors e = w / C, the filter 1/C started from its state x[-nc:] (the
    transposed direct form of lfilter, so that C's coefficients and the state are
    independent parameters); shape (n - start,)."""
    c, zi = _split(x, s)[2:]
    w = _equation_error(x, y, u, s)
    if s.nc == 0:
        return w
    return lfilter([1.0], c, w, zi=zi)[0]


def _shifted(v, lag, k0):
    """v(k - lag) for k >= k0 (lag >= 1), zero where k - lag < k0."""
    out = np.zeros(v.size - k0)
    out[lag:] = v[k0:v.size - lag]
    return out


def _lags(y, u, s):
    """The columns of :func:`_jacobian` that do not depend on the estimate, y(k - i) for
    i = 1..na and -u(k - nk - j) for j = 0..nb-1 from the start: a list of arrays of shape
    (n - start,)."""
    rows = np.arange(_start(s), y.size)
    return ([y[rows - i] for i in range(1, s.na + 1)]
            + [-u[rows - s.nk - j] for j in range(s.nb)])


def _jacobian(x, y, u, s, e=None, lags=None):
    """d e / d x (shape (n - start, parameters + nc)): the regressors of w filtered by 1/C
    from rest, and the free responses of 1/C to its initial state. ``e``: the residuals at
    ``x`` when already computed; ``lags``: :func:`_lags` of the record, when a search
    evaluates the Jacobian many times on it."""
    c = _split(x, s)[2]
    e = _residuals(x, y, u, s) if e is None else e
    k0 = _start(s)
    cols = list(_lags(y, u, s) if lags is None else lags)
    padded = np.concatenate([np.zeros(k0), e])
    cols += [-_shifted(padded, i, k0) for i in range(1, s.nc + 1)]
    # One filter for both parts (nc >= 1): 1/C from rest on the regressors, from each unit
    # state on zeros (the same floats as two calls, zeros and their signs included).
    zi = np.zeros((s.nc, len(cols) + s.nc))
    zi[:, len(cols):] = np.eye(s.nc)
    return lfilter([1.0], c, np.column_stack(cols + [np.zeros((e.size, s.nc))]), axis=0,
                   zi=zi)[0]


def _search_errors(point, y, u, s, columns=None, lags=None):
    """(residuals(v), jacobian(v)) of a search over v: the one-step errors of structure
    ``s`` at the parameter vector ``point(v)`` ([a1.., beta.., c1.., zi..]) and their
    Jacobian in v, ``columns(J, v)`` of J = d e / d point (J itself when None); ``lags``:
    :func:`_lags` of the record. MINPACK asks for the Jacobian where it has just evaluated
    the errors: there point(v) and the errors are those it has (the same floats)."""
    last = {}

    def residuals(v):
        v = np.array(v, float)
        x = point(v)
        last.update(v=v, x=x, e=_residuals(x, y, u, s))
        return last['e']

    def jacobian(v):
        if np.array_equal(v, last.get('v')):
            x, e = last['x'], last['e']
        else:
            x, e = point(np.array(v, float)), None
        j = _jacobian(x, y, u, s, e, lags)
        return j if columns is None else columns(j, v)
    return residuals, jacobian


def _stable(c):
    """C with its roots outside the unit circle reflected inside (same spectrum)."""
    if c.size < 2:
        return c
    roots = np.roots(c)
    outside = np.abs(roots) >= 1.0
    if not np.any(outside):
        return c
    roots[outside] = 1.0 / np.conj(roots[outside])
    return np.real(np.poly(roots))


def _invertible(x, s):
    """``x`` ([a1.., beta.., c1.., zi..]) with C's roots outside the unit circle reflected
    inside: the one-step errors the search scores are those of a predictor that runs. On a
    finite record 1/C with a root outside the circle, its initial state fitted, lowers the
    cost without predicting better (white meter noise on an integrating plant puts C's true
    root on the circle, and an unconstrained search goes through it: on plant 23 of
    tests/test_plant_set.py C's root went to 1.046, and reflected at the end the estimate
    cost 5498 against the 4814 of the predictor that runs, a1 0.96 off)."""
    k = s.na + s.nb
    c = np.concatenate([[1.0], x[k:s.parameters]])
    if c.size < 2 or np.all(np.abs(np.roots(c)) < 1.0):
        return x
    out = np.array(x, float)
    out[k:s.parameters] = _stable(c)[1:]
    return out


def _instrumental(y, u, s, theta):
    """Instrumental-variable estimate [a1.., beta..] with the simulated output of the model
    ``theta`` as the instruments (uncorrelated with the noise whatever its colour, where
    the input is: open loop or a dither dominating the feedback), or None when the model
    does not simulate stably."""
    a = np.concatenate([[1.0], theta[:s.na]])
    if not is_simulable(a, y.size):
        return None
    y_sim = lfilter(np.concatenate([np.zeros(s.nk), theta[s.na:]]), a, u)
    z, _ = _arx_regressors(y_sim, u, s)
    phi, target = _arx_regressors(y, u, s)
    return np.linalg.lstsq(z.T @ phi, z.T @ target, rcond=None)[0]


#: Orders of the long ARX whose residuals start the Hannan-Rissanen regressions, tried
#: when the fit from the other starts has a pole of at least SLOW_POLE in modulus.
HR_ORDERS = (10, 20)
SLOW_POLE = 0.9


def _hannan_rissanen(y, u, s, order):
    """A starting point [a1.., beta.., c1.., zi = 0] of the prediction-error fit by
    Hannan and Rissanen (1982): a long ARX of ``order`` y and u lags estimates the noise
    e, then y is regressed on its own past, the inputs and the past of that estimate (C's
    roots reflected inside). An ARMAX cost has local minima where A has a root near z = 1
    and C one on the circle (white meter noise on an integrating plant, C = A): from the
    ARX and instrumental starts the search stops at a higher cost than from this one on
    records of tests/test_plant_set.py's integrating plants (up to 20 % on
    plant_set_demo's). None when the record is too short."""
    n = y.size
    k0 = order + s.nk
    k1 = k0 + max(s.na, s.nc, s.nk + s.nb - 1)
    if n - k1 < 5 * (2 * order + s.parameters):
        return None
    rows = np.arange(k0, n)
    long = np.column_stack([-y[rows - i] for i in range(1, order + 1)]
                           + [u[rows - s.nk - j] for j in range(order)])
    e = np.zeros(n)
    # Normal equations: a starting point needs no more accuracy, and a least-squares solve
    # of the tall regressor matrix is what the identification spent its time on.
    e[rows] = y[rows] - long @ np.linalg.lstsq(long.T @ long, long.T @ y[rows],
                                               rcond=None)[0]
    rows = np.arange(k1, n)
    reg = np.column_stack([-y[rows - i] for i in range(1, s.na + 1)]
                          + [u[rows - s.nk - j] for j in range(s.nb)]
                          + [e[rows - i] for i in range(1, s.nc + 1)])
    x = np.linalg.lstsq(reg.T @ reg, reg.T @ y[rows], rcond=None)[0]
    c = _stable(np.concatenate([[1.0], x[s.na + s.nb:]]))
    return np.concatenate([x[:s.na + s.nb], c[1:], np.zeros(s.nc)])


def _starts(theta, y, u, s):
    """Starting points [a1.., beta.., c1.., zi..] of the prediction-error fit, from the ARX
    estimate ``theta``: C = 1 (ARX noise, equation error white) and, when nc >= na, C = A
    (output-error noise, white flowmeter noise seen through 1/A) on the A, beta of two
    passes of instrumental variables (:func:`_instrumental`; the ARX ones when they do not
    simulate stably). The ARX estimate
    is biased for output-error noise, and from it Levenberg-Marquardt stops in a local
    minimum when A has a root near the unit circle (1/C then barely stable): all are tried,
    the lowest cost is kept (and :func:`_hannan_rissanen`'s when that fit has a slow
    pole, :func:`fit_structure`)."""
    zeros = np.zeros(s.nc)
    out = [np.concatenate([theta, zeros, zeros])]
    if s.nc < s.na:                     # C = A is not in the model set
        return out

    def with_c_a(t):
        # C = A padded to nc, its roots reflected inside: a predictor that runs.
        a = np.concatenate([[1.0], t[:s.na], np.zeros(s.nc - s.na)])
        return np.concatenate([t, _stable(a)[1:], zeros])
    iv = theta
    for _ in range(2):
        iv = _instrumental(y, u, s, iv)
        if iv is None:
            break
    out.append(with_c_a(theta if iv is None else iv))
    with np.errstate(all='ignore'):
        return [x for x in out if np.all(np.isfinite(_residuals(x, y, u, s)))]


def _with_integrator(fit, y, u, s):
    """The :class:`Fit` of the integrator structure ``s`` from ``fit``, that of A' to the
    differenced record: A = (1 - z^-1) A', the covariance mapped through the same product
    (A's coefficients a_i = a'_i - a'_(i-1)), the initial state of 1/C fitted on the record
    itself by least squares (the residuals are linear in it)."""
    a = np.convolve([1.0, -1.0], fit.a)
    s = Structure(s.na, s.nb, s.nk, fit.structure.nc, True)
    na_d = s.na - 1
    lift = np.zeros((s.na, na_d))
    for j in range(na_d):
        lift[j, j], lift[j + 1, j] = 1.0, -1.0
    t = np.zeros((s.parameters, fit.structure.parameters))
    t[:s.na, :na_d] = lift
    t[s.na:, na_d:] = np.eye(s.nb + s.nc)
    zi = np.zeros(s.nc)
    if s.nc:
        x = np.concatenate([a[1:], fit.beta, fit.c[1:], zi])
        w = _equation_error(x, y, u - fit.duty0, s)
        free = lfilter([1.0], fit.c, np.zeros((w.size, s.nc)), axis=0, zi=np.eye(s.nc))[0]
        zi = -np.linalg.lstsq(free, lfilter([1.0], fit.c, w), rcond=None)[0]
    return Fit(s, a, fit.beta, fit.c, t @ fit.cov @ t.T, fit.sigma2, zi, fit.duty0)


def _fit_output_error(y, u, s, theta, duty0):
    """The :class:`Fit` of the output-error structure ``s`` (C = A) to the record (u the
    duty0-shifted input), from the ARX estimate ``theta``: Levenberg-Marquardt over
    [a1.., beta.., zi..] on the one-step errors of the ARMAX with C tied to A (y minus the
    simulated output), started from two passes of instrumental variables; the covariance
    mapped to [a, beta, c = a] so that the validation tests see the tie."""
    na, nb = s.na, s.nb

    def full(x):
        return np.concatenate([x[:na], x[na:na + nb], x[:na], x[na + nb:]])

    def tied(j, x):
        return np.column_stack([j[:, :na] + j[:, na + nb:2 * na + nb], j[:, na:na + nb],
                                j[:, 2 * na + nb:]])
    residuals, jacobian = _search_errors(full, y, u, s, tied, _lags(y, u, s))
    start = theta
    for _ in range(2):
        iv = _instrumental(y, u, s, start)
        if iv is None:
            break
        start = iv
    x0 = np.concatenate([_stable(np.concatenate([[1.0], start[:na]]))[1:], start[na:],
                         np.zeros(na)])
    with np.errstate(all='ignore'):
        x = _levenberg_marquardt(residuals, x0, jacobian)
    x[:na] = _stable(np.concatenate([[1.0], x[:na]]))[1:]
    resid = residuals(x)
    sigma2 = float(resid @ resid) / max(resid.size - x.size, 1)
    jac = jacobian(x)
    cov_oe = sigma2 * np.linalg.pinv(jac.T @ jac)[:na + nb, :na + nb]
    tie = np.vstack([np.eye(na + nb), np.eye(na, na + nb)])
    a = np.concatenate([[1.0], x[:na]])
    return Fit(s, a, x[na:na + nb], a.copy(), tie @ cov_oe @ tie.T, sigma2, x[na + nb:],
               duty0)


def _box_jenkins_map(x, s):
    """The ARMAX vector [a'1.., beta'.., c'1..] of the Box-Jenkins [a1.., beta.., c1..,
    d1..]: a' = D A, beta' = D beta, c' = C A."""
    a = np.concatenate([[1.0], x[:s.na]])
    beta = x[s.na:s.na + s.nb]
    c = np.concatenate([[1.0], x[s.na + s.nb:s.na + s.nb + s.nc]])
    d = np.concatenate([[1.0], x[s.na + s.nb + s.nc:s.parameters]])
    return np.concatenate([np.convolve(d, a)[1:], np.convolve(d, beta),
                           np.convolve(c, a)[1:]])


def _fit_box_jenkins(y, u, s, theta, duty0):
    """The :class:`Fit` of the Box-Jenkins structure ``s`` to the record (u the
    duty0-shifted input), from the ARX estimate ``theta``: A and beta started from the
    output-error fit, C = D = 1, then Levenberg-Marquardt over [a1.., beta.., c1.., d1..,
    zi..] on the one-step errors of its ARMAX form (the map is bilinear, so its Jacobian by
    central differences is exact); C's roots reflected inside the unit circle."""
    oe = _fit_output_error(y, u, Structure(s.na, s.nb, s.nk, s.na, output_error=True),
                           theta, duty0)
    q = s.armax()
    p = s.parameters

    def full(x):
        return np.concatenate([_box_jenkins_map(x[:p], s), x[p:]])

    def derivative(x):
        cols = []
        for i in range(p):
            h = np.zeros(p)
            h[i] = 1.0
            cols.append(0.5 * (_box_jenkins_map(x[:p] + h, s) - _box_jenkins_map(x[:p] - h, s)))
        return np.column_stack(cols)

    def mapped(j, x):
        return np.column_stack([j[:, :q.parameters] @ derivative(x), j[:, q.parameters:]])
    residuals, jacobian = _search_errors(full, y, u, q, mapped, _lags(y, u, q))
    x0 = np.concatenate([oe.a[1:], oe.beta, np.zeros(s.nc + s.nd), np.zeros(q.nc)])
    with np.errstate(all='ignore'):
        x = _levenberg_marquardt(residuals, x0, jacobian)
    k = s.na + s.nb
    x[k:k + s.nc] = _stable(np.concatenate([[1.0], x[k:k + s.nc]]))[1:]
    resid = residuals(x)
    sigma2 = float(resid @ resid) / max(resid.size - x.size, 1)
    cov = sigma2 * np.linalg.pinv(jacobian(x).T @ jacobian(x))[:p, :p]
    m = derivative(x)
    eq = full(x)
    a = np.concatenate([[1.0], x[:s.na]])
    plant = (a, x[s.na:k], cov[:k, :k], np.concatenate([[1.0], x[k:k + s.nc]]),
             np.concatenate([[1.0], x[k + s.nc:p]]), cov[k:, k:])
    return Fit(q, np.concatenate([[1.0], eq[:q.na]]), eq[q.na:q.na + q.nb],
               np.concatenate([[1.0], eq[q.na + q.nb:q.parameters]]), m @ cov @ m.T, sigma2,
               x[p:], duty0, plant)


def _lm(y, u, s, x0, invertible):
    """Levenberg-Marquardt on the one-step errors from ``x0``; ``invertible``: scored with
    C's roots reflected inside the circle at every step (:func:`_invertible`). Returns
    (x with C reflected inside, the cost of that predictor, whether the search ended with
    a root of C outside the circle)."""
    score = (lambda x: _invertible(x, s)) if invertible else (lambda x: x)
    residuals, jacobian = _search_errors(score, y, u, s, lags=_lags(y, u, s))
    with np.errstate(all='ignore'):
        raw = _levenberg_marquardt(residuals, x0, jacobian)
        x = _invertible(raw, s)
        e = _residuals(x, y, u, s)
    cost = float(e @ e)
    return x, cost if np.isfinite(cost) else np.inf, x is not raw


#: The real roots of A' tried by :func:`_differenced_start`, each combination of na' of
#: them (84 for na' = 3).
DIFFERENCED_START_POLES = (0.2, 0.5, 0.7, 0.8, 0.9, 0.95, 0.98)
#: C of the differenced start: A' (1 - z^-1) with its roots pulled this far inside the
#: unit circle (the search starts from a predictor that runs).
DIFFERENCED_START_PULL = 0.999


def _tied_c(a):
    """C = A' (1 - z^-1) of white meter noise on the differenced record, from z^0."""
    return np.convolve(a, [1.0, -1.0])


def _differenced_start(y, u, s):
    """A starting point [a'1.., beta.., c1.., zi = 0] of the prediction-error fit of the
    differenced record (y, u: the record's differenced flow and its inputs) of an
    integrating plant, or None when C cannot hold A' (1 - z^-1) (nc < na + 1).

    White meter noise e on an integrating plant differences to A' dy = z^-nk beta u +
    A' (1 - z^-1) e: C has its root on the circle, which no estimate of the other starts
    holds (the long ARX of Hannan-Rissanen cannot invert it), and from them the search
    stopped far from the truth: on integrating plants of plant_set_demo
    (seed 3's plants 22, 48, 54, 86; 40 records each) the truth was inside the 95 %
    ellipsoid in 28-78 % of the records (with this start 92-98 %). Here C is tied to
    A' (1 - z^-1), the output-error
    model of the integrated record: for each combination of real roots of A' from
    :data:`DIFFERENCED_START_POLES` the one-step errors are linear in beta and in the
    initial state, fitted by least squares; from the lowest cost Levenberg-Marquardt runs
    over [a', beta, zi] with C kept tied; the start is that estimate, C pulled inside by
    :data:`DIFFERENCED_START_PULL`."""
    na, nb, nc = s.na, s.nb, s.nc
    if nc < na + 1:
        return None
    k0 = _start(s)
    rows = np.arange(k0, y.size)
    lagged = np.column_stack([u[rows - s.nk - j] for j in range(nb)])
    # 1/C's free responses (its initial state) span the sequences that follow C's
    # recursion from sample nc on, as do its responses to impulses at samples 0..nc-1.
    impulses = np.eye(rows.size, nc)
    best = None
    for roots in itertools.combinations_with_replacement(DIFFERENCED_START_POLES, na):
        a = np.real(np.poly(roots)) if na else np.ones(1)
        c = np.zeros(nc + 1)
        c[:na + 2] = _tied_c(a)
        # The target, the inputs and the initial states' free responses in one filtering.
        z = lfilter([1.0], c, np.column_stack([lfilter(a, [1.0], y)[k0:], lagged, impulses]),
                    axis=0)
        sol = np.linalg.lstsq(z[:, 1:], z[:, 0], rcond=None)[0]
        r = z[:, 0] - z[:, 1:] @ sol
        if best is None or float(r @ r) < best[0]:
            best = (float(r @ r), a, sol[:nb])

    def full(x):
        c = np.zeros(nc + 1)
        c[:na + 2] = _tied_c(np.concatenate([[1.0], x[:na]]))
        return np.concatenate([x[:na + nb], c[1:], x[na + nb:]])

    def tied(j, x):
        # d c_j / d a'_i = 1 for j = i, -1 for j = i + 1 (c = a' (1 - z^-1)).
        k = na + nb
        cols = [j[:, i] + j[:, k + i] - (j[:, k + i + 1] if i + 1 < nc else 0.0)
                for i in range(na)]
        return np.column_stack(cols + [j[:, na:k], j[:, k + nc:]])
    x0 = np.concatenate([best[1][1:], best[2], np.zeros(nc)])
    residuals, jacobian = _search_errors(full, y, u, s, tied, _lags(y, u, s))
    with np.errstate(all='ignore'):
        x = full(_levenberg_marquardt(residuals, x0, jacobian))
    c = np.concatenate([[1.0], x[na + nb:s.parameters]])
    x[na + nb:s.parameters] = (c * DIFFERENCED_START_PULL ** np.arange(nc + 1))[1:]
    x[s.parameters:] = 0.0
    return x if np.all(np.isfinite(x)) else None


def _prediction_error_search(y, u, s, theta, differenced=False):
    """The ARMAX estimate [a1.., beta.., c1.., zi..] of lowest one-step cost with C
    invertible, from :func:`_starts`. From each start the search runs free; when it ends
    with a root of C outside the circle (which a finite record rewards, see
    :func:`_invertible`) it runs again scored with C reflected inside, and the lower cost
    of the two predictors that run is kept (the free search's estimate reflected at the
    end may be far from that minimum; scored reflected from the start, the search may stop
    at the kink where a root meets the circle: on the differenced record of an integrating
    plant, C = A' (1 - z^-1), at 23.3 against the free search's 19.7). When the estimate
    has a pole of modulus SLOW_POLE or more, :func:`_hannan_rissanen`'s starts are
    searched as well."""
    def search(starts):
        found = []
        for x0 in starts:
            x, cost, crossed = _lm(y, u, s, x0, invertible=False)
            found.append((cost, x))
            if crossed:
                found.append(_lm(y, u, s, x0, invertible=True)[1::-1])
        return min(found, key=lambda f: f[0])
    starts = _starts(theta, y, u, s)
    if differenced:
        x0 = _differenced_start(y, u, s)
        starts += [] if x0 is None else [x0]
    best = search(starts)
    slow = s.na and np.max(np.abs(np.roots(np.concatenate([[1.0], best[1][:s.na]]))))
    if slow >= SLOW_POLE:
        # A slow pole: where the cost has its local minima (see _hannan_rissanen).
        more = [x0 for x0 in (_hannan_rissanen(y, u, s, order) for order in HR_ORDERS)
                if x0 is not None]
        if more:
            best = min([best, search(more)], key=lambda f: f[0])
    return best[1]


def fit_structure(y, u, s, differenced=False):
    """The :class:`Fit` of structure ``s`` to the record (y, u: arrays of shape (n,));
    ``differenced``: y is an integrating plant's differenced flow (the search is also
    started from :func:`_differenced_start`)."""
    if s.integrator:
        if s.na < 1:
            raise ValueError(f'{s.label()}: an integrator needs na >= 1')
        inner = fit_structure(np.diff(y), u[1:], Structure(s.na - 1, s.nb, s.nk, s.nc),
                              differenced=True)
        if s.output_error:
            raise ValueError(f'{s.label()}: a known integrator and output error together '
                             'are not supported')
        return _with_integrator(inner, y, u, s)
    phi, target = _arx_regressors(y, u, s)
    # A y = B u + k: a record about an operating point that is not the origin (a plant
    # linearised at 15 l/min and some duty) has a constant, written as the duty u0 with
    # B(1) u0 = -k (A y = B (u - u0)) so that the model stays a PolyModel of deviations. It
    # is kept when the record shows it (|k| > OFFSET_T std): estimated needlessly, it costs
    # a near-integrator's coefficients accuracy (seed 000's S 2.5 % instead of 1.6 %).
    aug = np.column_stack([phi, np.ones(target.size)])
    sol, *_ = np.linalg.lstsq(aug, target, rcond=None)
    resid = target - aug @ sol
    k = float(sol[-1])
    k_var = float(resid @ resid) / max(resid.size - sol.size, 1) * float(
        np.linalg.pinv(aug.T @ aug)[-1, -1])
    gain = float(np.sum(sol[s.na:-1]))
    if abs(k) > OFFSET_T * np.sqrt(k_var) and abs(gain) > 1e-9 * float(np.max(np.abs(sol))):
        duty0 = -k / gain
        theta = sol[:-1]
        cov_rows = aug
    else:
        duty0 = 0.0
        theta, *_ = np.linalg.lstsq(phi, target, rcond=None)
        resid = target - phi @ theta
        cov_rows = phi
    u = u - duty0
    # An exact ARX fit (noise-free data) has nothing left for C to model.
    exact = float(resid @ resid) <= 1e-20 * max(float(target @ target), 1e-300)
    if s.output_error and not exact:
        return _fit_output_error(y, u, s, theta, duty0)
    if s.box_jenkins and not exact:
        return _fit_box_jenkins(y, u, s, theta, duty0)
    if s.nc == 0 or exact:
        s = Structure(s.na, s.nb, s.nk, 0) if exact else s
        dof = max(resid.size - cov_rows.shape[1], 1)
        sigma2 = float(resid @ resid) / dof
        # An intercept is estimated with the model: its block is inverted with the rest.
        cov = sigma2 * np.linalg.pinv(cov_rows.T @ cov_rows)[:theta.size, :theta.size]
        zi = np.zeros(0)
    else:
        x = _prediction_error_search(y, u, s, theta, differenced)
        # An invertible predictor: C's roots inside the unit circle (same noise spectrum).
        x[s.na + s.nb:s.parameters] = _stable(_split(x, s)[2])[1:]
        resid = _residuals(x, y, u, s)
        dof = max(resid.size - x.size, 1)
        sigma2 = float(resid @ resid) / dof
        jac = _jacobian(x, y, u, s)
        # The initial state is estimated with the model: its block of the covariance is
        # inverted with the rest, so that the model's share keeps their correlation.
        cov = sigma2 * np.linalg.pinv(jac.T @ jac)[:s.parameters, :s.parameters]
        theta = x
    a, beta, c, zi = _split(theta, s)
    return Fit(s, a, beta, c, cov, sigma2, zi, duty0)


def simulate(fit, u, y, start):
    """Simulated output of ``fit`` driven by ``u`` from sample ``start`` to the end.

    The inputs before ``start`` are the recorded ones; the na outputs before it (the rest of
    the model's initial state) are fitted by least squares to the measured ``y[start:]``, as
    MATLAB's compare does. Taking the measured ones instead carries their flowmeter noise
    into the near-integrator mode (pole 0.9987 of seed 000), which persists over the whole
    validation part. The operating duty (``fit.duty0``) is fitted with them, as the
    response to a constant input over the record: an error of it that the estimation part
    leaves drifts a near-integrator's simulation over the whole part. Returns shape
    (n - start,)."""
    n = y.size - start
    if not is_simulable(fit.a, n):
        return np.full(n, np.nan)
    forced = lfilter([1.0], fit.a, _fir(fit.numerator, u - fit.duty0)[start:])
    na = fit.structure.na
    offset = lfilter([1.0], fit.a, _fir(fit.numerator, np.ones(y.size))[start:])
    free = np.column_stack([lfilter([1.0], fit.a, np.zeros(n),
                                    zi=lfiltic([1.0], fit.a, np.eye(na)[j]))[0]
                            for j in range(na)] + [offset])
    w, *_ = np.linalg.lstsq(free, y[start:] - forced, rcond=None)
    return forced + free @ w


def fit_percent(y, y_hat):
    """NRMSE fit 100 (1 - ||y - y_hat|| / ||y - mean y||) [%]."""
    spread = np.linalg.norm(y - np.mean(y))
    return float(100.0 * (1.0 - np.linalg.norm(y - y_hat) / spread)) if spread > 0 else 0.0


def _corr(x, z, lags):
    """Normalised cross-correlation sum_k x(k) z(k - tau) / (N std x std z), tau = lags."""
    x = x - np.mean(x)
    z = z - np.mean(z)
    scale = np.sqrt(np.sum(x * x) * np.sum(z * z))
    if scale == 0.0:                    # an exact fit leaves no residual to correlate
        return np.zeros(len(lags))
    return np.array([np.sum(x[tau:] * z[:x.size - tau]) for tau in lags]) / scale


def _quadratic_form(v, cov):
    """``v^T cov^-1 v`` (pseudo-inverse: a singular cov, e.g. a constant input, tests the
    directions it has)."""
    return float(v @ np.linalg.lstsq(cov, v, rcond=None)[0])


def _lagged(z, lags, past=None):
    """The matrix [z(k - tau)] over the instants of ``z`` (shape (n,)), one column per tau
    in ``lags`` (all >= 1): ``past`` holds the max(lags) values before z[0] (zeros where
    None)."""
    m = int(max(lags))
    ext = np.concatenate([np.zeros(m) if past is None else np.asarray(past, float)[-m:], z])
    return np.column_stack([ext[m - tau:ext.size - tau] for tau in lags])


def residual_tests(e, u, s, psi=None, cov=None, lags=TEST_LAGS, u_past=None):
    """The :class:`Whiteness` of the one-step errors ``e`` (shape (n,)) against the inputs
    ``u`` (same instants; ``u_past``: the ``lags`` inputs before them), of a model fitted
    on other data.

    Ljung-Box's K - p - q degrees of freedom (Ljung & Box 1978, for the residuals of an
    ARMA(p, q); of a transfer-function model, p and q its noise model's) are for residuals
    of the record the model was fitted on, which the fit makes orthogonal to its own
    gradients. These residuals come from parameters estimated on the other part of the
    record; what they carry instead is that estimate's error ``delta``, independent of them:
    ``e(theta_hat) = e + psi delta``. With ``psi`` (d e / d theta on these instants, shape
    (n, p)) and ``cov`` (the estimate's covariance, (p, p)) both statistics are quadratic
    forms in their total covariance, chi2 with K = ``lags`` degrees of freedom:

    - whiteness: r_ee(tau), tau = 1..K, of covariance diag((n - tau) / (n (n + 2))) (the
      Ljung-Box weights) plus X cov X^T, X = d r_ee / d theta;
    - independence (Ljung, System Identification, 2nd ed., §16.6): R_eu(tau) = sum e(k)
      u(k - tau) / n has covariance lambda U^T U / n^2 for white residuals, U the n x K
      matrix of past inputs (the input's own autocorrelation: a PRBS held 3 samples is far
      from white), plus G cov G^T, G = d R_eu / d theta.

    Without ``psi`` the estimate's error is left out (a model known in advance)."""
    n = e.size
    taus = np.arange(1, lags + 1)
    mean_u = np.mean(u)
    ec = e - np.mean(e)
    lam = float(ec @ ec) / n
    r = _corr(e, e, taus)
    ru_norm = _corr(e, u, taus)
    past_u = None if u_past is None else np.asarray(u_past, float) - mean_u
    big_u = _lagged(u - mean_u, taus, past_u)
    r_eu = big_u.T @ ec / n
    cov_r = np.diag((n - taus) / (n * (n + 2.0)))
    cov_eu = lam * (big_u.T @ big_u) / n ** 2
    if psi is not None and cov is not None and lam > 0.0:
        x = _lagged(ec, taus).T @ psi / (n * lam)
        g = big_u.T @ psi / n
        cov_r = cov_r + x @ cov @ x.T
        cov_eu = cov_eu + g @ cov @ g.T
    if lam == 0.0:                      # an exact fit leaves no residual to test
        q = qu = 0.0
    else:
        q, qu = _quadratic_form(r, cov_r), _quadratic_form(r_eu, cov_eu)
    band = float(norm.ppf(1.0 - TEST_ALPHA / 2.0) / np.sqrt(n))
    return Whiteness(r, band, q, float(chi2.sf(q, lags)), ru_norm, qu,
                     float(chi2.sf(qu, lags)))


def minimum_samples(na_max=NA_MAX, nb_max=NB_MAX, delay_max=DELAY_MAX):
    """Shortest record the grid can be identified from: the validation third must hold
    the residual tests' lags and the estimation part ten samples per parameter."""
    longest = max(na_max, delay_max + nb_max) + 1
    est = longest + 10 * (2 * na_max + nb_max)
    val = longest + 2 * TEST_LAGS
    return int(max(np.ceil(est / ESTIMATION_SHARE), np.ceil(val / (1 - ESTIMATION_SHARE))))


def candidate_structures(na_max=NA_MAX, nb_max=NB_MAX, delay_max=DELAY_MAX, nc=None,
                         na_min=1, integrator=False, output_error=False, box_jenkins=False):
    """Every (na, nb, nk) of the grid; nc = na (None: ARMAX whose C can hold white
    flowmeter noise seen through 1/A) or a fixed order (0: ARX); ``integrator``: A has the
    known root at z = 1 (the valve plunger), one of its na; ``output_error``: C = A (nc
    ignored); ``box_jenkins``: the noise C / D apart from the plant, C and D both of order
    nc (None: 1)."""
    if box_jenkins:
        order = 1 if nc is None else nc
        return [Structure(na, nb, d + 1, order, nd=max(order, 1))
                for na, nb, d in itertools.product(range(na_min, na_max + 1),
                                                   range(1, nb_max + 1), range(delay_max + 1))]
    return [Structure(na, nb, d + 1, na if nc is None or output_error else nc, integrator,
                      output_error)
            for na, nb, d in itertools.product(range(na_min, na_max + 1),
                                               range(1, nb_max + 1), range(delay_max + 1))]


def identify(data, na_max=NA_MAX, nb_max=NB_MAX, delay_max=DELAY_MAX, nc=None,
             structures=None, margin_pct=FIT_MARGIN_PCT, integrator=False,
             output_error=False, progress=None, box_jenkins=False):
    """The :class:`Identification` of ``data`` (an ExperimentData).

    Each structure (default :func:`candidate_structures`) is fitted on the first
    :data:`ESTIMATION_SHARE` and scored on the rest; the chosen one is the one with the fewest
    parameters (then the best fit) among those within ``margin_pct`` of the best fit whose
    residuals pass both tests (all within the margin when none does). It keeps its
    estimation-part fit, so that the validation figures printed are those of the model
    written. ``progress``: called ``progress(done, total)`` after each structure's fit.
    Raises :class:`ExperimentError` for a record too short for the grid."""
    structures = list(structures) if structures is not None else candidate_structures(
        na_max, nb_max, delay_max, nc, integrator=integrator, output_error=output_error,
        box_jenkins=box_jenkins)
    y, u = np.asarray(data.flow_lpm, float), np.asarray(data.duty_pct, float)
    need = minimum_samples(max(s.na for s in structures), max(s.nb for s in structures),
                           max(s.nk for s in structures) - 1)
    if y.size < need:
        raise ExperimentError(f'{data.source}: {y.size} samples: too short, this grid needs '
                              f'at least {need} (estimation 2/3, validation 1/3); record a '
                              'longer test or lower --na-max/--nb-max/--delay-max')
    n_est = int(round(ESTIMATION_SHARE * y.size))
    fits, scored, tests = {}, [], {}
    for s in structures:
        f = fit_structure(y[:n_est], u[:n_est], s)
        e, psi = validation_errors(f, y, u, n_est)
        fits[s] = (f, e)
        tests[s] = residual_tests(e, u[n_est:], s, psi, f.cov,
                                  u_past=u[n_est - TEST_LAGS:n_est])
        with np.errstate(all='ignore'):
            # An unstable estimate (a wrong structure) may overflow: it scores -inf.
            y_sim = simulate(f, u, y, n_est) if np.all(np.abs(f.a) < 1e6) else None
        fit = fit_percent(y[n_est:], y_sim) if y_sim is not None and np.all(
            np.isfinite(y_sim)) else -np.inf
        scored.append(Candidate(s, fit, float(np.std(e)), tests[s].ok,
                                _model_of(f, data.sample_time_s)))
        if progress is not None:
            progress(len(scored), len(structures))
    scored.sort(key=lambda c: -c.fit_pct)
    best = scored[0].fit_pct
    if not np.isfinite(best):
        raise ExperimentError(f'{data.source}: no structure of the grid simulates the '
                              'validation part stably; check that duty_pct drives flow_lpm '
                              '(units, sign, the right columns)')
    near = [c for c in scored if c.fit_pct >= best - margin_pct]
    chosen = min([c for c in near if c.residuals_ok] or near,
                 key=lambda c: (c.structure.free_parameters, -c.fit_pct))
    f, e = fits[chosen.structure]
    s = f.structure
    std = np.sqrt(np.maximum(np.diag(f.cov), 0.0))
    c, d, std_d, cov = tuple(f.c), (1.0,), (0.0,), f.cov[:s.na + s.nb, :s.na + s.nb]
    if f.plant is not None:                     # Box-Jenkins: the plant's and the noise's
        s = chosen.structure
        c, d = tuple(f.plant[3]), tuple(f.plant[4])
        cov = f.plant[2]
        std = np.sqrt(np.maximum(np.concatenate([np.diag(cov), np.diag(f.plant[5])]), 0.0))
        std_d = (0.0,) + tuple(std[s.na + s.nb + s.nc:])
    model = chosen.model
    if model is None:
        raise ExperimentError(f'{data.source}: the chosen structure {s.label()} has B all '
                              'zeros: duty_pct does not drive flow_lpm in this record')
    return Identification(
        model=model, c=c, fit_pct=chosen.fit_pct, noise_std_lpm=chosen.noise_std_lpm,
        whiteness=tests[chosen.structure],
        std_a=(0.0,) + tuple(std[:s.na]), std_b=(0.0,) + tuple(std[s.na:s.na + s.nb]),
        std_c=(0.0,) + tuple(std[s.na + s.nb:s.na + s.nb + s.nc]), candidates=tuple(scored),
        structure=s, n_estimation=n_est, n_validation=y.size - n_est,
        duty0_pct=f.duty0, cov=cov, d=d, std_d=std_d,
        cov_scale=validation_scale(f, y, u, n_est), record=(y, u), fit=f)


#: The plant set's confidence level and its number of random points (besides the 2 p ends
#: of the ellipsoid's axes).
PLANT_SET_LEVEL = 0.95
PLANT_SET_DRAWS = 8


def plant_set(ident, level=PLANT_SET_LEVEL, draws=PLANT_SET_DRAWS, seed=0):
    """[(label, PolyModel)] of the plants the record allows: points on the boundary of the
    ``level`` confidence ellipsoid of the estimate [a1.., beta..] (Gaussian, covariance
    :attr:`Identification.cov` times :attr:`Identification.cov_scale`, radius
    sqrt(chi2_p(level)), p its rank): the two ends of each principal axis and ``draws``
    directions drawn at random (seeded). A root the boundary pushes outside the unit circle
    within NEAR_INTEGRATOR of z = 1 is put on the circle: an integrator's estimate is an
    integrator, not an unstable plant. A point with any other root outside the circle is
    left out: the identification scores a model that does not simulate the record stably
    -inf, so the record does not allow it. A known integrator stays at z = 1 (the
    covariance has no component that moves it)."""
    s, m = ident.structure, ident.model
    ell = ParameterEllipsoid.of(m, ident.cov_scale * ident.cov, level, cut=False)
    p = ell.rank
    if p == 0:
        return []
    z = np.random.default_rng(seed).standard_normal((draws, p))
    directions = np.vstack([np.eye(p), -np.eye(p), z / np.linalg.norm(z, axis=1)[:, None]])
    out = []
    for i, d in enumerate(directions):
        x = ell.theta + ell.radius * ell.axes @ d
        a = _integrators_on_the_circle(np.concatenate([[1.0], x[:s.na]]))
        if np.any(np.abs(np.roots(a)) > 1.0 + UNIT_ROOT_TOL):
            continue
        try:
            out.append((f'point {i + 1} of the {100 * level:g} % ellipsoid',
                        PolyModel(a, (0.0,) + tuple(x[s.na:]), m.delay, m.sample_time_s)))
        except ValueError:              # B all zeros: no plant
            continue
    return out


def plant_ellipsoid(ident, level=PLANT_SET_LEVEL):
    """The :class:`~sprayer_control.commissioning.parameter_ellipsoid.ParameterEllipsoid`
    of the plants the record allows: the ``level`` confidence ellipsoid of the estimate
    [a1.., beta..] whose boundary :func:`plant_set` samples (covariance
    :attr:`Identification.cov` times :attr:`Identification.cov_scale`), all of it, with the
    record's cost of its plants (:class:`RecordLikelihood`) by which the check cuts away
    the parts the record rules out."""
    record = None
    if ident.record is not None and ident.fit is not None:
        y, u = ident.record
        n = ident.n_estimation
        record = RecordLikelihood.of(ident.fit, y[:n], u[:n], ident.cov_scale)
    return ParameterEllipsoid.of(ident.model, ident.cov_scale * ident.cov, level,
                                 record=record)


#: Levenberg-Marquardt's budget of residual evaluations for the noise model of one plant
#: (:class:`RecordLikelihood`).
PROFILE_EVALUATIONS = 200
#: Profiles a :class:`RecordLikelihood` keeps (the first kept goes first when full).
PROFILES_KEPT = 32


@dataclass(frozen=True)
class RecordLikelihood:
    """The record's prediction-error cost of a plant θ = [a1.., beta..] of one structure,
    against the estimate's: ``radius2(θ) = N log(V(θ) / V(θ̂)) / scale``, V the sum of
    the one-step errors' squares on the estimation part with the noise model at its best
    for that plant (C and the initial state of 1/C fitted again; C = A for output error,
    none for ARX), N their number, ``scale`` the covariance scale (>= 1,
    :func:`validation_scale`). N log(V / V̂) is the likelihood ratio statistic of Gaussian
    one-step errors, asymptotically chi2_p at the true plant (Ljung, System
    Identification, 2nd ed. 1999, ch. 9; its profile over the noise model: the noise
    parameters are nuisance parameters), and to second order about θ̂ it is the
    confidence ellipsoid's ``(θ - θ̂)ᵀ Cov⁻¹ (θ - θ̂)``: the plants whose radius2 is within
    chi2_p(level) are those the record allows, of which the ellipsoid is the first-order
    picture (the prediction-error uncertainty set of Bombois et al., Automatica 37(10),
    2001, is that ellipsoid).

    structure: the fit's (a known integrator's A whole, on the record itself); y, u: the
    estimation part (u less the operating duty), shape (n,); start: [c1.., zi..] of the
    estimate; cost: V(θ̂), the lowest found (the estimate's noise model fitted again)."""

    structure: Structure
    y: np.ndarray = field(repr=False)
    u: np.ndarray = field(repr=False)
    start: np.ndarray = field(repr=False)
    scale: float = 1.0
    cost: float = np.inf
    # The last profiles, by θ's bytes: the check's record cut asks for the gradient where
    # its search along the segment has just profiled the plant.
    profiles: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @classmethod
    def of(cls, fit, y, u, scale=1.0):
        """The cost of ``fit``'s structure on the estimation part (y, u: shape (n,), u
        the recorded duty); None for a Box-Jenkins fit (its plant's noise model is C / D,
        not scored here)."""
        if fit.plant is not None:
            return None
        s = fit.structure
        start = np.concatenate([[] if s.output_error else fit.c[1:], fit.zi])
        y, u = np.asarray(y, float), np.asarray(u, float) - fit.duty0
        theta = np.concatenate([fit.a[1:], fit.beta])
        out = cls(s, y, u, start, float(scale))
        k = s.na + s.nb
        _, vectors, keep = _covariance_range(fit.cov, k)
        basis = vectors[:, keep]
        return cls(s, y, u, start, float(scale), out._minimum(theta, basis))

    def _minimum(self, theta, basis):
        """The lowest cost of the plants ``theta + basis v`` (basis: shape (len(θ), p),
        the covariance's range: a known integrator's A(1) = 0 kept) over v and the noise
        model, from the estimate: the fit's search spends its budget and stops short of
        the minimum by more than the cost's curvature across a small part of the set,
        and V(θ̂) is the log ratio's zero."""
        s, p = self.structure, basis.shape[1]
        first = s.na + s.nb + (s.nc if s.output_error else 0)

        def full(v):
            return _invertible(self._full(theta + basis @ v[:p], v[p:]), s)

        def columns(j, v):
            return np.column_stack([self._theta_columns(j) @ basis, j[:, first:]])
        residuals, jacobian = _search_errors(full, self.y, self.u, s, columns,
                                             _lags(self.y, self.u, s))
        v0 = np.concatenate([np.zeros(p), self.start])
        with np.errstate(all='ignore'):
            v = _levenberg_marquardt(residuals, v0, jacobian, PROFILE_EVALUATIONS, gtol=0.0)
            e = residuals(v)
        found = float(e @ e)
        here = self.profile(theta)[0]
        return min(here, found) if np.isfinite(found) else here

    def _theta_columns(self, j):
        """d e / d θ from the Jacobian of [a.., beta.., c.., zi..]: C tied to A for output
        error."""
        s = self.structure
        k = s.na + s.nb
        jt = j[:, :k].copy()
        if s.output_error:
            jt[:, :s.na] += j[:, k:k + s.na]
        return jt

    def _full(self, theta, z):
        s = self.structure
        k = s.na + s.nb
        c = theta[:s.na] if s.output_error else z[:s.nc]
        return np.concatenate([theta[:k], c, z[len(z) - s.nc:] if s.nc else []])

    def profile(self, theta):
        """(V, e, x): the lowest cost of plant ``theta`` over the noise model (from the
        estimate's and, when C can hold it, C = A pulled inside, white meter noise's), the
        one-step errors, shape (N,), and the whole parameter vector [a.., beta.., c..,
        zi..] (C inside the unit circle)."""
        theta = np.asarray(theta, float)
        key = theta.tobytes()
        if key not in self.profiles:
            while len(self.profiles) >= PROFILES_KEPT:
                del self.profiles[next(iter(self.profiles))]
            self.profiles[key] = self._profile(theta.copy())
        v, e, x = self.profiles[key]
        return v, None if e is None else e.copy(), None if x is None else x.copy()

    def _profile(self, theta):
        s = self.structure
        if s.nc == 0:
            e = _residuals(theta, self.y, self.u, s)
            return float(e @ e), e, theta
        starts = [self.start]
        if not s.output_error and s.nc >= s.na:
            a = np.zeros(s.nc + 1)
            a[:s.na + 1] = np.concatenate([[1.0], theta[:s.na]])
            starts.append(np.concatenate([_stable(a * DIFFERENCED_START_PULL
                                                  ** np.arange(a.size))[1:],
                                          np.zeros(s.nc)]))
        # The noise model's columns of the Jacobian: C's and the initial state's (the
        # state's alone when C is A's).
        first = s.na + s.nb + (s.nc if s.output_error else 0)
        best = (np.inf, None, None)
        residuals, jacobian = _search_errors(
            lambda z: _invertible(self._full(theta, z), s), self.y, self.u, s,
            lambda j, z: j[:, first:], _lags(self.y, self.u, s))
        for z0 in starts:
            # Scored with C's roots reflected inside: the predictor that runs (_lm).
            with np.errstate(all='ignore'):
                z = _levenberg_marquardt(residuals, z0, jacobian, PROFILE_EVALUATIONS,
                                         gtol=0.0)
            for found in (z, z0):
                with np.errstate(all='ignore'):
                    x = _invertible(self._full(theta, found), s)
                    e = _residuals(x, self.y, self.u, s)
                v = float(e @ e)
                if np.isfinite(v) and v < best[0]:
                    best = (v, e, x)
        return best

    def radius2(self, theta):
        """``N log(V(θ) / V(θ̂)) / scale`` (>= 0; inf where no predictor runs)."""
        v, e, _ = self.profile(theta)
        if not np.isfinite(v):
            return np.inf
        return max(0.0, e.size * float(np.log(v / self.cost)) / self.scale)

    def gradient(self, theta):
        """d radius2 / d θ, shape (na + nb,): ``N / (scale V) 2 eᵀ de/dθ`` with the noise
        model at its best for θ (which its own gradient leaves out)."""
        s = self.structure
        v, e, x = self.profile(theta)
        jt = self._theta_columns(_jacobian(x, self.y, self.u, s))
        return e.size / (self.scale * v) * 2.0 * (e @ jt)


#: A root of A this far outside the unit circle is unstable (an integrator put on the
#: circle lands within rounding of it).
UNIT_ROOT_TOL = 1e-9


def _covariance_range(cov, k):
    """The eigen-decomposition of ``cov``'s leading k × k block (the plant's parameters),
    symmetrised: (values (k,), vectors (k, k), the directions it spans: values above 1e-12
    of the largest (k,) bool)."""
    values, vectors = np.linalg.eigh(0.5 * (cov + cov.T)[:k, :k])
    return values, vectors, values > 1e-12 * max(float(np.max(values)), 1e-300)


def validation_scale(fit, y, u, n_est):
    """The factor (>= 1) by which the estimate's covariance is optimistic, as the
    validation part tells: the Gauss-Newton step d that the validation part's one-step
    errors ask of the estimate (its own estimate, to first order) has, if both
    covariances are right, d^T (cov + cov_v)^-1 d ~ chi2_p (two independent estimates of
    the same parameters; p the rank of cov, in its range: a known integrator's direction
    is not free). The factor is that statistic over chi2_p's median, at least 1. On the
    integrating plants of tests/test_plant_set.py, identified in free structures, the
    asymptotic covariance is too small (the truth up to 73.5 from the estimate in squared
    Mahalanobis distance, against a 95 % radius of 6-11); this finds part of it (73.5 is
    20.3 with the factor).
    """
    e, psi = validation_errors(fit, y, u, n_est)
    k = fit.structure.na + fit.structure.nb
    values, vectors, keep = _covariance_range(fit.cov, k)
    p = int(np.sum(keep))
    if p == 0 or e.size <= psi.shape[1]:
        return 1.0
    step = -np.linalg.lstsq(psi, e, rcond=None)[0]
    sigma2 = float(e @ e) / (e.size - psi.shape[1])
    cov_v = sigma2 * np.linalg.pinv(psi.T @ psi)
    basis = vectors[:, keep]
    d = basis.T @ step[:k]
    total = np.diag(values[keep]) + basis.T @ cov_v[:k, :k] @ basis
    stat = float(d @ np.linalg.lstsq(total, d, rcond=None)[0])
    return max(1.0, stat / float(chi2.ppf(0.5, p))) if np.isfinite(stat) else 1.0


def _integrators_on_the_circle(a):
    """A with its roots within NEAR_INTEGRATOR of z = 1 and outside the unit circle put on
    it (an integrator's estimate, the identification's convention), as a tuple."""
    roots = np.roots(a).astype(complex)
    moved = (np.abs(roots - 1.0) <= NEAR_INTEGRATOR) & (np.abs(roots) > 1.0)
    if not np.any(moved):
        return tuple(a)
    roots[moved] /= np.abs(roots[moved])
    return tuple(np.real(np.poly(roots)))


def alternatives(ident, margin_pct=2 * FIT_MARGIN_PCT):
    """[(structure label, model)] of the other candidates of ``ident`` the record can
    hardly tell from the chosen one: a validation fit within ``margin_pct`` of it and
    residuals as good (passing both tests, or the chosen one does not either)."""
    chosen = ident.structure
    return [(c.structure.label(), c.model) for c in ident.candidates
            if c.structure != chosen and c.model is not None and np.isfinite(c.fit_pct)
            and c.fit_pct >= ident.fit_pct - margin_pct
            and (c.residuals_ok or not ident.whiteness.ok)]


def _model_of(fit, sample_time_s):
    """The PolyModel of a :class:`Fit` (a Box-Jenkins fit's plant), None when its B is all
    zeros."""
    s = fit.structure
    a, beta = (fit.a, fit.beta) if fit.plant is None else fit.plant[:2]
    try:
        return PolyModel(tuple(a), (0.0,) + tuple(beta), s.nk - 1, sample_time_s)
    except ValueError:
        return None


def validation_errors(fit, y, u, n_est):
    """One-step errors of ``fit`` on the validation part, shape (n - n_est,), and their
    gradient in the model's parameters there, shape (n - n_est, parameters): the predictor
    run over the whole record from its estimated initial state, so that it enters the
    validation part warm."""
    s = fit.structure
    x = np.concatenate([fit.a[1:], fit.beta, fit.c[1:], fit.zi])
    u = u - fit.duty0
    e = _residuals(x, y, u, s)
    first = n_est - _start(s)
    if s.nc == 0:
        psi = -_arx_regressors(y, u, s)[0]
    else:
        psi = _jacobian(x, y, u, s, e)[:, :s.parameters]
    return e[first:], psi[first:]
