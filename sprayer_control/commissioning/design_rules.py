"""From an identified flow model to a GPC tuning, and the checks a design must pass.

The rules (docs/commissioning.md) turn a :class:`~sprayer_control.flow.model.PolyModel`
(duty [%] to flow [l/min], its delay the flow controller's ``model_delay``) and the measured
flowmeter noise into horizons, weights and a T-filter:

* ``N1 = 1``; ``N2`` the sample at which the model's step response, its integrators
  (poles within ``integrator_tol`` of z = 1) taken out, has settled within
  ``settle_band_pct`` of its final value: the dead time and the transient that follows a
  move; clipped to ``[s + min_span, max_n2]``, s the first sample that answers a move. A
  response, unlike a pole, does not move with the near-cancelling pole-zero pairs an
  identification leaves. Seed 000's model (s = 4, then its 0.7608 mode) gets 19 (the seed
  chose 20).
* ``Nu = 3`` and ``δ = 15`` as seed 000; ``λ = κ δ mean(diag(H1ᵀH1))`` with κ taken from
  seed 000's own tuning on its own model (λ = 1), so the seed's model gets λ = 1 back and a
  plant of gain g gets λ g²: the closed loop does not depend on the units of u and y.
* ``T = 1 - t1 z^-1`` with t1 the smallest of :attr:`DesignRules.t_grid` whose duty noise
  ``σ_u = ||U/N||_2 σ_y`` (seed 002 §4.2.4, with the model in the loop) is within
  ``duty_noise_budget_pct``; when none is, the largest, with a warning.

:func:`check_design` reports what the design does with a plant (by default its own model):
the closed-loop poles, the gain, phase and modulus margins of the loop broken at the valve
(``L = F_r C_eq P``, :func:`~sprayer_control.flow.robustness.loop_margins`), the delay
margin, and the duty noise.
"""

from dataclasses import dataclass, field
import math

import numpy as np
from scipy.signal import lfilter

from sprayer_control.commissioning.parameter_ellipsoid import check_allowed
from sprayer_control.flow.gpc import GpcDesign, GpcTuning
from sprayer_control.flow.model import LOOP_DELAY, SEED_FLOW_MODEL
from sprayer_control.flow.psf import PsfStructure
from sprayer_control.flow.robustness import loop_margins, RobustnessBound

#: Seed 000's tuning (Np 20, Nc 3, λ 1, δ 15), from which κ of the λ rule is taken.
SEED_TUNING = GpcTuning(n2=20, nu=3, lam=1.0, delta=15.0)


def _h1_energy(model, n2, nu):
    """mean(diag(H1ᵀH1)) of ``model`` over rows 1..n2 and nu moves (δ = 1, λ = 0)."""
    h = GpcDesign(model, GpcTuning(n2=n2, nu=nu, lam=0.0, delta=1.0)).H[:, :nu]
    return float(np.mean(np.sum(h * h, axis=0)))


def _seed_kappa():
    t = SEED_TUNING
    return t.lam / (t.delta * _h1_energy(SEED_FLOW_MODEL.with_delay(LOOP_DELAY), t.n2, t.nu))


#: κ of the λ rule: seed 000's λ / (δ mean(diag(H1ᵀH1))) on its own model (0.854).
SEED_KAPPA = _seed_kappa()


@dataclass(frozen=True)
class DesignRules:
    """The constants of the rules (module docstring).

    settle_band_pct: N2 is where the step response without its integrators stays within
    this band of its final value [%]; min_span, max_n2: bounds of N2 [samples];
    integrator_tol: a pole within this of z = 1 is an integrator; nu, delta, kappa: as the
    module docstring; t_grid: candidate T roots t1 in increasing order (0 for no filter);
    duty_noise_budget_pct: the duty std [%] that white flowmeter noise of the measured std
    may cause. The retuning when the design misses its limits on the plants the record
    allows climbs over a grid of four axes, each in increasing order, from the rules' own
    tuning: lambda_factors (on λ, both ways: a slower loop is not always the safer one when
    the plant integrates), n2_factors (on N2, up to max_n2; λ scaled with that horizon's H1
    energy), nu_values (Nu, at most the horizon) and retune_t_grid (t1, those at or above
    the noise rule's; the finer climb's go up to fine_t_max); retune_steps: the most moves
    each climb makes.
    """

    settle_band_pct: float = 2.0
    min_span: int = 10
    max_n2: int = 60
    integrator_tol: float = 0.01
    nu: int = 3
    delta: float = 15.0
    kappa: float = SEED_KAPPA
    t_grid: tuple = (0.0, 0.5, 0.7, 0.8, 0.9)
    duty_noise_budget_pct: float = 5.0
    lambda_factors: tuple = (1.0 / 64, 1.0 / 16, 0.25, 0.5, 1.0, 2.0, 4.0, 16.0, 64.0, 256.0)
    n2_factors: tuple = (1.0, 1.25, 1.5, 2.0, 3.0)
    nu_values: tuple = (1, 2, 3)
    retune_t_grid: tuple = (0.0, 0.5, 0.7, 0.8, 0.9, 0.95, 0.98)
    fine_t_max: float = 0.99
    retune_steps: int = 12

    def __post_init__(self):
        if not (math.isfinite(self.settle_band_pct) and 0.0 < self.settle_band_pct < 100.0):
            raise ValueError(f'settle_band_pct must be in (0, 100), got '
                             f'{self.settle_band_pct}')
        if not 1 <= self.min_span <= self.max_n2:
            raise ValueError(f'need 1 <= min_span <= max_n2, got {self.min_span}, '
                             f'{self.max_n2}')
        if not (math.isfinite(self.duty_noise_budget_pct) and self.duty_noise_budget_pct > 0):
            raise ValueError(f'duty_noise_budget_pct must be > 0, got '
                             f'{self.duty_noise_budget_pct}')
        grid = tuple(float(t) for t in self.t_grid)
        if not grid or any(not 0.0 <= t < 1.0 for t in grid) or list(grid) != sorted(grid):
            raise ValueError(f't_grid must be increasing values in [0, 1), got {self.t_grid}')
        object.__setattr__(self, 't_grid', grid)
        for name in ('lambda_factors', 'n2_factors', 'nu_values', 'retune_t_grid'):
            axis = tuple(getattr(self, name))
            if not axis or list(axis) != sorted(set(axis)):
                raise ValueError(f'{name} must be increasing, got {axis}')
        if not 0.0 <= self.fine_t_max < 1.0:
            raise ValueError(f'fine_t_max must be in [0, 1), got {self.fine_t_max}')
        if 1.0 not in self.lambda_factors or 1.0 not in self.n2_factors:
            raise ValueError('lambda_factors and n2_factors must hold 1 (the rules\' own)')

    def lam(self, model, n2, nu, factor=1.0, energy=None):
        """The λ rule's weight for ``model`` (a :class:`~sprayer_control.flow.model.
        PolyModel`) at horizon ``n2`` and ``nu`` moves [samples]: ``factor`` κ δ
        mean(diag(H1ᵀH1)) (module docstring; ``factor`` the retuning's on it; ``energy``
        that mean when the caller has it already)."""
        if energy is None:
            energy = _h1_energy(model, n2, nu)
        return factor * self.kappa * self.delta * energy


@dataclass(frozen=True)
class CheckLimits:
    """What a design must show with the plant it is checked on: a stable loop with at
    least these margins (the usual minimum for a loop that meets a model error)."""

    min_phase_margin_deg: float = 30.0
    min_gain_margin: float = 2.0
    min_modulus_margin: float = 0.4

    def __post_init__(self):
        # 0 asks for no margin (1 for the gain); what cannot be a margin is refused here,
        # before a check divides by it.
        if not 0.0 <= self.min_phase_margin_deg < 180.0:
            raise ValueError('the phase margin limit must be in [0, 180) deg, got '
                             f'{self.min_phase_margin_deg}')
        if not 1.0 <= self.min_gain_margin < math.inf:
            raise ValueError(f'the gain margin limit must be >= 1, got {self.min_gain_margin}')
        if not 0.0 <= self.min_modulus_margin <= 1.0:
            raise ValueError('the modulus margin limit must be in [0, 1], got '
                             f'{self.min_modulus_margin}')


@dataclass(frozen=True)
class DesignCheck:
    """The closed loop of a design with one plant.

    poles: closed-loop poles (complex); max_pole: their largest modulus; gain_margin (a
    factor > 1; inf if no crossover of -180° takes a pole out), gain_margin_low (the factor
    < 1 at which a loop that integrates twice turns unstable; 0: none), phase_margin_deg,
    modulus_margin
    (min |1 + L|), crossover_rad_s (gain crossover; nan if none), delay_margin_samples
    (extra dead time the loop tolerates at that crossover); noise_gain: ||U/N||_2 [% duty
    per l/min]; duty_noise_std_pct: noise_gain × the flowmeter noise std;
    robust_gain_error_pct, robust_dead_time_samples: the gain error [%] and the dead-time
    error [samples, either sign] seed 002's robust-stability bound guarantees
    (:class:`~sprayer_control.flow.robustness.RobustnessBound`); failures: the limits missed
    (empty: passed); warnings: what the operator should know.
    """

    poles: tuple
    max_pole: float
    gain_margin: float
    phase_margin_deg: float
    modulus_margin: float
    crossover_rad_s: float
    delay_margin_samples: float
    noise_gain: float
    duty_noise_std_pct: float
    robust_gain_error_pct: float
    robust_dead_time_samples: int
    gain_margin_low: float = 0.0
    failures: tuple = ()
    warnings: tuple = ()

    @property
    def stable(self):
        return self.max_pole < 1.0

    @property
    def passed(self):
        return not self.failures

    def as_dict(self):
        def num(v):
            return None if not math.isfinite(v) else float(v)
        return {'closed_loop_poles': [[float(p.real), float(p.imag)] for p in self.poles],
                'max_pole': float(self.max_pole), 'stable': self.stable,
                'gain_margin': num(self.gain_margin),
                'gain_margin_db': num(20.0 * math.log10(self.gain_margin))
                if self.gain_margin > 0 else None,
                'gain_margin_low': float(self.gain_margin_low),
                'phase_margin_deg': num(self.phase_margin_deg),
                'modulus_margin': num(self.modulus_margin),
                'crossover_rad_s': num(self.crossover_rad_s),
                'delay_margin_samples': num(self.delay_margin_samples),
                'noise_gain_pct_per_lpm': float(self.noise_gain),
                'duty_noise_std_pct': float(self.duty_noise_std_pct),
                'robust_gain_error_pct': float(self.robust_gain_error_pct),
                'robust_dead_time_samples': int(self.robust_dead_time_samples),
                'passed': self.passed, 'failures': list(self.failures),
                'warnings': list(self.warnings)}


def response_start(model):
    """The first sample k >= 1 at which ``model``'s output answers an input move at 0."""
    return int(np.flatnonzero(model.numerator)[0])


def settling_sample(model, band_pct=2.0, integrator_tol=0.01, horizon=2000):
    """The first sample k after which the unit-step response of ``model`` without its
    integrators (the roots of A within ``integrator_tol`` of z = 1 removed) stays within
    ``band_pct`` % of its final value; ``horizon`` if it has not by then."""
    roots = model.poles()
    kept = [p for p in roots if abs(p - 1.0) > integrator_tol]
    a = np.real(np.poly(kept)) if kept else np.ones(1)
    if np.any(np.abs(kept) >= 1.0):
        return horizon              # unstable without the integrators: no settling
    y = lfilter(model.numerator, a, np.ones(horizon))
    final = float(np.sum(model.numerator) / np.sum(a))
    outside = np.flatnonzero(np.abs(y - final) > band_pct / 100.0 * abs(final))
    return int(outside[-1]) + 1 if outside.size else 0


def check_design(design, plant=None, noise_std_lpm=0.0, limits=CheckLimits()):
    """:class:`DesignCheck` of ``design`` (a :class:`GpcDesign`) in closed loop with
    ``plant`` (a :class:`PolyModel`, default the design model), with white flowmeter noise
    of std ``noise_std_lpm`` [l/min]."""
    plant = design.model if plant is None else plant
    poles = tuple(complex(p) for p in design.closed_loop_poles(plant))
    max_pole = max(abs(p) for p in poles)
    psf = PsfStructure.from_design(design)
    margins = loop_margins(design, plant, psf)
    gm, pm, sm = margins.gain_margin, margins.phase_margin_deg, margins.modulus_margin
    stable = max_pole < 1.0
    noise_gain = psf.noise_gain(plant) if stable else math.inf
    bound = RobustnessBound.from_design(design, psf)     # about the design model
    robust = bound.nominal_stable
    duty_noise = noise_gain * noise_std_lpm
    failures = []
    if not stable:
        failures.append(f'the closed loop is unstable (largest pole |{max_pole:.4f}|)')
    else:
        if not pm >= limits.min_phase_margin_deg:
            failures.append(f'phase margin {pm:.1f}° below {limits.min_phase_margin_deg:g}°')
        if not gm >= limits.min_gain_margin:
            failures.append(f'gain margin {gm:.2f} below {limits.min_gain_margin:g}')
        if not margins.gain_margin_low <= 1.0 / limits.min_gain_margin:
            failures.append(f'the loop turns unstable when the gain drops to '
                            f'{margins.gain_margin_low:.2f} of the model\'s (above '
                            f'1/{limits.min_gain_margin:g})')
        if not sm >= limits.min_modulus_margin:
            failures.append(f'modulus margin {sm:.3f} below {limits.min_modulus_margin:g}')
    return DesignCheck(poles=poles, max_pole=max_pole, gain_margin=gm, phase_margin_deg=pm,
                       modulus_margin=float(sm), crossover_rad_s=margins.crossover_rad_s,
                       delay_margin_samples=margins.delay_margin_samples,
                       noise_gain=noise_gain, gain_margin_low=margins.gain_margin_low,
                       duty_noise_std_pct=duty_noise,
                       robust_gain_error_pct=bound.gain_error_pct if robust else 0.0,
                       robust_dead_time_samples=bound.dead_time_error_samples if robust else 0,
                       failures=tuple(failures))


@dataclass(frozen=True)
class Commissioning:
    """A design made by the rules: the model, the noise it was made for, the tuning, the
    design, its check with its own model and the reasoning (one line per rule)."""

    model: object
    noise_std_lpm: float
    tuning: GpcTuning
    design: GpcDesign = field(repr=False)
    check: DesignCheck
    reasons: tuple

    def params(self):
        """The flow_controller parameters of this design (the names of
        FLOW_CONTROLLER_PARAMS)."""
        m, t = self.model, self.tuning
        return {'sample_time_s': m.sample_time_s, 'model_a': list(m.a), 'model_b': list(m.b),
                'model_delay': m.delay, 'n1': t.n1, 'n2': t.n2, 'nu': t.nu, 'lambda': t.lam,
                'delta': t.delta, 't_filter': list(t.t)}


def horizons(model, rules=DesignRules()):
    """(n2, reason) of the N2 rule for ``model``."""
    start = response_start(model)
    settled = settling_sample(model, rules.settle_band_pct, rules.integrator_tol)
    n2 = min(max(settled, start + rules.min_span), rules.max_n2)
    reason = (f'N2 = {n2}: the output answers from sample {start}, the step response '
              f'without its integrators is within {rules.settle_band_pct:g} % from sample '
              f'{settled} (clipped to [{start + rules.min_span}, {rules.max_n2}])')
    return max(n2, start), reason


#: A pole and a zero of the model this close [in z] nearly cancel.
NEAR_CANCELLATION = 0.01


def _root_text(r):
    r = complex(r)
    return f'{r.real:.4g}' if abs(r.imag) < 1e-12 else f'{r:.4g}'


def near_cancellations(model, tol=NEAR_CANCELLATION):
    """Warnings for each pole of ``model`` within ``tol`` of one of its zeros: the record
    fits a lower order as well, and the pair (often near z = 1) is what the data cannot
    place; a plant whose true pole is elsewhere behaves differently at low frequency."""
    b = np.trim_zeros(np.asarray(model.b, float), 'f')
    zeros = np.roots(b) if b.size > 1 else np.zeros(0)
    out = []
    for p in model.poles():
        if zeros.size and np.min(np.abs(zeros - p)) <= tol:
            z = zeros[int(np.argmin(np.abs(zeros - p)))]
            out.append(f'the model\'s pole {_root_text(p)} and zero {_root_text(z)} nearly '
                       f'cancel: the record does not tell this order from a lower one; '
                       f'compare the lower orders\' designs or record a richer test')
    return out


def _with_t_filter(model, n2, nu, lam, noise_std_lpm, rules, limits):
    """(tuning, design, check) of the T rule at these horizons and λ: the smallest t1 of
    the grid within the duty-noise budget, the largest when none is."""
    chosen = None
    for t1 in rules.t_grid:
        t = (1.0,) if t1 == 0.0 else (1.0, -t1)
        tuning = GpcTuning(n2=n2, nu=nu, lam=lam, delta=rules.delta, t=t)
        design = GpcDesign(model, tuning)
        check = check_design(design, noise_std_lpm=noise_std_lpm, limits=limits)
        chosen = (tuning, design, check)
        if check.duty_noise_std_pct <= rules.duty_noise_budget_pct:
            break
    return chosen


#: Frequencies per part of the grid on which the retuning reads a candidate's margins with
#: the model (the tuning it writes is checked on check_design's own grid).
MARGIN_SEARCH_POINTS = 300


def _over(value, limit):
    """A margin over its limit; any margin is over a limit of 0 (none asked)."""
    return value / limit if limit > 0.0 else math.inf


class _Retuning:
    """The tunings the retuning climbs over (:class:`DesignRules`), each scored by the
    radius r* of the largest ellipsoid of the set's shape on which it meets the limits over
    the set's radius (> 1: it meets them on every plant of the set). A climb on the rules'
    grid first; where it stalls below 1, a second on a grid twice as fine around its end
    (λ steps of √2 of the coarse ones, every N2, t1 every 0.01 up to fine_t_max)."""

    def __init__(self, model, n2, nu, own_t1, rules, limits, ellipsoid, set_limits):
        self.model, self.rules = model, rules
        self.limits, self.ellipsoid, self.set_limits = limits, ellipsoid, set_limits
        n2s = sorted({min(max(int(round(k * n2)), n2), rules.max_n2)
                      for k in rules.n2_factors})
        nus = sorted({min(v, n2) for v in rules.nu_values} | {nu})
        t1s = sorted({t for t in rules.retune_t_grid if t >= own_t1} | {own_t1})
        self.coarse = (nus, n2s, list(rules.lambda_factors), t1s)
        lams = sorted(set(rules.lambda_factors) | {math.sqrt(x * y) for x, y in zip(
            rules.lambda_factors[:-1], rules.lambda_factors[1:])})
        fine_t = [float(t) for t in np.round(np.arange(own_t1, rules.fine_t_max + 1e-9, 0.01), 2)
                  if t >= own_t1]
        self.fine = (nus, list(range(n2s[0], n2s[-1] + 1)), lams,
                     sorted(set(fine_t) | set(t1s)))
        self.start = (nu, n2, 1.0, own_t1)
        self.seen = {}

    def tuning(self, values):
        nu, n2, factor, t1 = values
        nu = min(nu, n2)
        lam = self.rules.lam(self.model, n2, nu, factor)
        return GpcTuning(n2=n2, nu=nu, lam=lam, delta=self.rules.delta,
                         t=(1.0,) if t1 == 0.0 else (1.0, -t1))

    def score(self, values):
        """(score, tuning, design, set check): r* over the set's radius when the design
        meets its limits on the model; when it does not, its smallest margin over its
        limit, less 1 (in [-1, 0)); -2 when the loop with the model is unstable."""
        if values not in self.seen:
            tuning = self.tuning(values)
            design = GpcDesign(self.model, tuning)
            on_set = None
            if not np.max(np.abs(design.closed_loop_poles())) < 1.0:
                value = -2.0
            else:
                m = loop_margins(design, points=MARGIN_SEARCH_POINTS)
                lim = self.limits
                low = lim.min_gain_margin * m.gain_margin_low
                ratio = min(_over(m.gain_margin, lim.min_gain_margin),
                            1.0 / low if low > 0 else math.inf,
                            _over(m.phase_margin_deg, lim.min_phase_margin_deg)
                            if math.isfinite(m.phase_margin_deg) else 0.0,
                            _over(m.modulus_margin, lim.min_modulus_margin))
                if ratio < 1.0:
                    value = ratio - 1.0
                else:
                    # The set keeps the cuts it learns for the tunings after.
                    on_set, self.ellipsoid = check_allowed(design, self.ellipsoid,
                                                           self.set_limits)
                    value = on_set.radius / on_set.set_radius
                    if value > 1.0 and not check_design(design, limits=lim).passed:
                        value = 0.0
            self.seen[values] = (value, tuning, design, on_set)
        return self.seen[values]

    @staticmethod
    def _neighbours(axes, values):
        for k, axis in enumerate(axes):
            i = min(range(len(axis)), key=lambda j: abs(axis[j] - values[k]))
            for step in (-1, 1):
                if 0 <= i + step < len(axis) and axis[i + step] != values[k]:
                    yield values[:k] + (axis[i + step],) + values[k + 1:]

    def _climb(self, axes, here):
        for _ in range(self.rules.retune_steps + 1):
            if self.score(here)[0] > 1.0:
                return here, True
            step = max(self._neighbours(axes, here), key=lambda v: self.score(v)[0],
                       default=here)
            if not self.score(step)[0] > self.score(here)[0]:
                break
            here = step
        return here, False

    def climb(self):
        """The first tuning of the climbs (steepest ascent of the score from the rules'
        own) that meets the limits on the set, else the best reached; and whether it
        does."""
        here, held = self._climb(self.coarse, self.start)
        if not held:
            here, held = self._climb(self.fine, here)
        return self.score(here), held


def design_for(model, noise_std_lpm=0.0, rules=DesignRules(), limits=CheckLimits(),
               alternatives=(), ellipsoid=None, set_limits=None):
    """The :class:`Commissioning` of ``model`` (duty [%] to flow [l/min], delay as the
    flow controller's ``model_delay``) for white flowmeter noise of std ``noise_std_lpm``
    [l/min] (the identification's residual std). ``alternatives``: [(label, PolyModel)]
    the data fit as well (other structures, see
    :func:`~sprayer_control.commissioning.identification.alternatives`): the check fails
    when the design's loop is unstable with any of them. ``ellipsoid``: the plants the
    record allows (a :class:`~sprayer_control.commissioning.parameter_ellipsoid.
    ParameterEllipsoid`, :func:`~sprayer_control.commissioning.identification.
    plant_ellipsoid`): the design must meet ``set_limits`` (default ``limits``) on every one
    of them (bounded over the whole ellipsoid, cut where the record rules its plants out,
    :func:`~sprayer_control.commissioning.parameter_ellipsoid.check_allowed`) and
    ``limits`` on ``model``; when the rules'
    design does not, the retuning climbs over λ, N2, Nu and T (:class:`DesignRules`) until
    one does, and the check fails when none it reaches does."""
    if not (math.isfinite(noise_std_lpm) and noise_std_lpm >= 0.0):
        raise ValueError(f'noise std must be >= 0 l/min, got {noise_std_lpm}')
    n2, n2_reason = horizons(model, rules)
    nu = min(rules.nu, n2)
    energy = _h1_energy(model, n2, nu)
    lam = rules.lam(model, n2, nu, energy=energy)
    reasons = [n2_reason,
               f'Nu = {nu}, delta = {rules.delta:g} (seed 000)',
               f'lambda = {lam:.6g} = kappa {rules.kappa:.4f} x delta x mean diag(H1ᵀH1) '
               f'{energy:.6g} (seed 000\'s ratio)']
    set_limits = limits if set_limits is None else set_limits
    tuning, design, check = _with_t_filter(model, n2, nu, lam, noise_std_lpm, rules, limits)
    set_failure = None
    if ellipsoid is not None:
        own_t1 = -tuning.t[1] if len(tuning.t) > 1 else 0.0
        search = _Retuning(model, n2, nu, own_t1, rules, limits, ellipsoid,
                           set_limits)
        (score, best, best_design, on_set), held = search.climb()
        on_text = (f'a gain margin of {set_limits.min_gain_margin:g}, a phase margin of '
                   f'{set_limits.min_phase_margin_deg:g}° and a modulus margin of '
                   f'{set_limits.min_modulus_margin:g} on all the plants the record allows '
                   f'(the {100 * ellipsoid.level:g} % ellipsoid, bounded, cut where the '
                   f'record rules its plants out: the nearest plant that reaches them lies '
                   f'at {score:.2f} times its radius)' if held else '')
        if held and best != tuning:
            tuning, design = best, best_design
            check = check_design(design, noise_std_lpm=noise_std_lpm, limits=limits)
            reasons.append(f'retuned: N2 {tuning.n2}, Nu {tuning.nu}, lambda '
                           f'{tuning.lam:.6g}, T {list(tuning.t)}: {on_text}')
        elif held:
            reasons.append(on_text)
        elif check.passed:
            set_failure = (best, on_set, len(search.seen))
    t1 = -tuning.t[1] if len(tuning.t) > 1 else 0.0
    reasons.append(f'T = {list(tuning.t)}: flowmeter noise std {noise_std_lpm:.4g} l/min '
                   f'moves the duty by std {check.duty_noise_std_pct:.3g} % (budget '
                   f'{rules.duty_noise_budget_pct:g} %)')
    warnings = list(check.warnings)
    if check.duty_noise_std_pct > rules.duty_noise_budget_pct:
        warnings.append(f'the flowmeter noise (std {noise_std_lpm:.4g} l/min) moves the duty '
                        f'by std {check.duty_noise_std_pct:.3g} % even with T = 1 - '
                        f'{t1:g} z^-1: over the budget of {rules.duty_noise_budget_pct:g} %; '
                        f'filter the meter or raise lambda')
    warnings += near_cancellations(model)
    failures = list(check.failures)
    if set_failure is not None:
        best, on_set, tried = set_failure
        reached = (f'; the best of them (N2 {best.n2}, Nu {best.nu}, lambda {best.lam:.6g}, '
                   f'T {list(best.t)}): {on_set.failure()}' if on_set is not None else '')
        failures.append(f'none of the {tried} tunings the retuning reached (lambda x '
                        f'{min(rules.lambda_factors):g} to x {max(rules.lambda_factors):g}, '
                        f'N2 up to x {max(rules.n2_factors):g}, Nu '
                        f'{min(rules.nu_values)}-{max(rules.nu_values)}, T up to 1 - '
                        f'{max(rules.retune_t_grid + (rules.fine_t_max,)):g} z^-1) meets the '
                        f'set\'s limits (gain '
                        f'margin {set_limits.min_gain_margin:g}, phase margin '
                        f'{set_limits.min_phase_margin_deg:g}°, modulus margin '
                        f'{set_limits.min_modulus_margin:g}) on every plant of the '
                        f'{100 * ellipsoid.level:g} % ellipsoid the record allows'
                        f'{reached}; record a longer or richer test')
    for label, other in alternatives:
        rho = max(abs(p) for p in design.closed_loop_poles(other))
        if not rho < 1.0:
            failures.append(f'the loop is unstable (largest pole |{rho:.4f}|) with the model '
                            f'{label}, which fits the record as well: the test cannot tell '
                            f'them apart; record a longer or richer test')
    reasons.append(f'checked stable with the {len(alternatives)} other structure(s) that fit '
                   'as well' if alternatives else 'no other structure fits as well')
    check = DesignCheck(**{**check.__dict__, 'warnings': tuple(warnings),
                           'failures': tuple(failures)})
    return Commissioning(model=model, noise_std_lpm=float(noise_std_lpm), tuning=tuning,
                         design=design, check=check, reasons=tuple(reasons))


#: Largest closed-loop pole modulus a design may have at any operating point it runs at:
#: half a percent inside the unit circle (at Ts = 0.3 s a 60 s time constant: slower is no
#: regulation, and a model error of a few percent would take it across).
WINDOW_MAX_POLE = 0.995


def check_window(cases, max_pole=WINDOW_MAX_POLE):
    """The closed loop of each design with the plant at each operating point it runs at.

    cases: iterable of (label, design (:class:`GpcDesign`), plant (:class:`PolyModel`)).
    Returns (worst: (label, largest pole modulus) of the case nearest instability,
    failures: one sentence per case whose largest pole is not below ``max_pole``)."""
    worst, failures = (None, 0.0), []
    for label, design, plant in cases:
        rho = float(max(abs(p) for p in design.closed_loop_poles(plant)))
        if rho > worst[1]:
            worst = (label, rho)
        if not rho < max_pole:
            state = 'unstable' if rho >= 1.0 else 'too close to instability'
            failures.append(f'at {label} the closed loop is {state} (largest pole '
                            f'|{rho:.4f}|, at most {max_pole:g})')
    return worst, failures
