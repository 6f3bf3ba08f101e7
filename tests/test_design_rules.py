"""The commissioning design rules and the design check, against second methods."""

import math

import numpy as np
import pytest

from sprayer_control.commissioning.design_rules import (check_design, DesignRules, design_for,
                                                        horizons, SEED_KAPPA, SEED_TUNING)
from sprayer_control.flow.bounds import InputBounds
from sprayer_control.flow.gpc import GpcController, GpcDesign
from sprayer_control.flow.model import LOOP_DELAY, PolyModel, PolySimulator, SEED_FLOW_MODEL
from sprayer_control.flow.psf import PsfStructure
from sprayer_control.flow.solvers import make_solver

SEED = SEED_FLOW_MODEL.with_delay(LOOP_DELAY)


def scaled(model, gain=1.0, extra_delay=0):
    return PolyModel(model.a, tuple(gain * b for b in model.b), model.delay + extra_delay,
                     model.sample_time_s)


def test_the_lambda_rule_gives_the_seed_its_own_lambda_back():
    rules = DesignRules(min_span=SEED_TUNING.n2 - 4, max_n2=SEED_TUNING.n2)
    c = design_for(SEED, 0.0, rules)
    assert c.tuning.n2 == SEED_TUNING.n2
    assert c.tuning.lam == pytest.approx(SEED_TUNING.lam, rel=1e-12)
    assert SEED_KAPPA == pytest.approx(0.8537, abs=1e-4)


@pytest.mark.parametrize('gain, factor', [(1.0, 1.0), (3.0, 0.25)])
def test_the_lambda_rule_s_helper_scales_with_the_gain_squared_and_its_factor(gain, factor):
    """The one λ rule the design, the retuning and plant_set_demo's grid use: the seed's own
    horizons on the seed's model give its λ 1 back; a plant of gain g, g²; the retuning's
    factor multiplies it."""
    t = SEED_TUNING
    lam = DesignRules().lam(scaled(SEED, gain), t.n2, t.nu, factor)
    assert lam == pytest.approx(factor * gain ** 2 * t.lam, rel=1e-12)


def test_the_seed_model_gets_nearly_the_seed_horizon():
    n2, reason = horizons(SEED)
    # answers from sample 4 (3 zeros of B, 1 of loop delay), then the 0.7608 mode decays
    # to 2 % in about ln(0.02) / ln(0.7608) = 14.3 samples
    assert 4 + 14 <= n2 <= 4 + 16
    assert 'sample 4' in reason


def test_a_near_cancelling_pole_zero_pair_leaves_the_horizon():
    # a pole at 0.9 cancelled to 1e-3 by a zero: the response, and N2, barely change
    a = np.convolve(SEED.a, [1.0, -0.9])
    b = np.convolve(SEED.b, [1.0, -0.899])
    other = PolyModel(a, b, SEED.delay, SEED.sample_time_s)
    assert abs(horizons(other)[0] - horizons(SEED)[0]) <= 1


@pytest.mark.parametrize('gain', [0.1, 7.0])
def test_the_design_does_not_depend_on_the_plant_gain(gain):
    """A plant of gain g gets λ g²: the same poles, margins and the same law in units."""
    base, other = design_for(SEED, 0.1), design_for(scaled(SEED, gain), 0.1 * gain)
    assert other.tuning.lam == pytest.approx(base.tuning.lam * gain ** 2, rel=1e-9)
    assert other.tuning.t == base.tuning.t
    assert np.sort(np.abs(other.check.poles)) == pytest.approx(
        np.sort(np.abs(base.check.poles)), abs=1e-5)   # a triple root at 0 spreads
    assert other.check.phase_margin_deg == pytest.approx(base.check.phase_margin_deg)
    assert other.check.duty_noise_std_pct == pytest.approx(base.check.duty_noise_std_pct)


def test_the_gain_margin_is_where_the_poles_leave_the_unit_circle():
    design = design_for(SEED, 0.0).design
    gm = check_design(design).gain_margin
    inside = max(abs(p) for p in design.closed_loop_poles(scaled(SEED, 0.99 * gm)))
    outside = max(abs(p) for p in design.closed_loop_poles(scaled(SEED, 1.01 * gm)))
    assert inside < 1.0 < outside


def test_the_delay_margin_agrees_with_the_poles_for_whole_samples():
    design = design_for(SEED, 0.0).design
    margin = check_design(design).delay_margin_samples
    for extra in range(0, 8):
        stable = max(abs(p) for p in design.closed_loop_poles(scaled(SEED, 1.0, extra))) < 1
        if extra < math.floor(margin):
            assert stable, extra
    # the margin is a first-crossover figure: one sample past it the loop is unstable
    assert max(abs(p) for p in design.closed_loop_poles(
        scaled(SEED, 1.0, math.ceil(margin) + 1))) > 1.0


def test_the_duty_noise_is_what_a_noisy_loop_shows():
    """σ_u = ||U/N||_2 σ_y against a simulated unconstrained loop with white noise."""
    c = design_for(SEED, 0.3)
    design = c.design
    bounds = InputBounds(-1e9, 1e9)
    gpc = GpcController(design, bounds, make_solver('psf_sat', design.S, bounds))
    plant = PolySimulator(SEED)
    rng = np.random.default_rng(3)
    u, us = 0.0, []
    for k in range(12000):
        y = plant.step(u) + 0.3 * rng.standard_normal()
        u = gpc.step(0.0, y).u
        us.append(u)
    measured = float(np.std(us[2000:]))
    assert measured == pytest.approx(c.check.duty_noise_std_pct, rel=0.08)


def test_the_t_filter_follows_the_noise():
    quiet, noisy = design_for(SEED, 0.0), design_for(SEED, 0.1)
    assert quiet.tuning.t == (1.0,)
    assert noisy.tuning.t[1] < 0.0
    assert noisy.check.duty_noise_std_pct <= DesignRules().duty_noise_budget_pct
    loud = design_for(SEED, 5.0)
    assert loud.tuning.t == (1.0, -DesignRules().t_grid[-1])
    assert any('over the budget' in w for w in loud.check.warnings)


def test_a_design_on_the_wrong_plant_fails_its_check():
    design = design_for(SEED, 0.0).design
    assert check_design(design).passed
    bad = check_design(design, plant=scaled(SEED, 3.0))
    assert not bad.passed and bad.failures
    assert not check_design(design, plant=scaled(SEED, 1.0, 6)).stable


def test_bad_rules_and_noise_are_refused():
    with pytest.raises(ValueError, match='t_grid'):
        DesignRules(t_grid=(0.8, 0.5))
    with pytest.raises(ValueError, match='lambda_factors must be increasing'):
        DesignRules(lambda_factors=(1.0, 4.0, 2.0))
    with pytest.raises(ValueError, match='must hold 1'):
        DesignRules(n2_factors=(1.5, 2.0))
    with pytest.raises(ValueError, match='fine_t_max'):
        DesignRules(fine_t_max=1.0)
    with pytest.raises(ValueError, match='noise'):
        design_for(SEED, -1.0)
    with pytest.raises(ValueError, match='noise'):
        design_for(SEED, math.nan)


def test_the_check_matches_a_gpc_design_made_by_hand():
    tuning = design_for(SEED, 0.1).tuning
    by_hand = GpcDesign(SEED, tuning)
    assert check_design(by_hand).max_pole == pytest.approx(design_for(SEED, 0.1).check.max_pole)


def test_a_design_unstable_with_an_equally_good_model_fails():
    ok = design_for(SEED, 0.0, alternatives=[('gain x1.2', scaled(SEED, 1.2))])
    assert ok.check.passed
    bad = design_for(SEED, 0.0, alternatives=[('delay +6', scaled(SEED, 1.0, 6))])
    assert not bad.check.passed
    assert any('delay +6' in f and 'cannot tell' in f for f in bad.check.failures)


def _dense_loop(design, plant, points=200_000):
    """L = F_r C_eq P on ``points`` evenly spaced frequencies in (0, π/Ts], a second
    computation that shares nothing with the check's grid and refinement."""
    psf = PsfStructure.from_design(design)
    w = np.linspace(0.0, np.pi / plant.sample_time_s, points + 1)[1:]
    z = np.exp(-1j * w * plant.sample_time_s)

    def at(c):
        return np.polyval(np.asarray(c, float)[::-1], z)
    return w, at(psf.fr) * at(plant.numerator) / (at(psf.ceq_den) * at(plant.a))


#: 24 first-order plants with the plunger's integrator: A = (1 - z^-1)(1 - a1 z^-1),
#: B = 0.5 z^-1, delays 0..3.
INTEGRATING = [PolyModel(tuple(np.convolve([1.0, -1.0], [1.0, -a1])), (0.0, 0.5), d, 0.1)
               for a1 in (0.0, 0.3, 0.5, 0.8, 0.9, 0.95) for d in range(4)]


def test_margins_of_integrating_loops_are_where_the_poles_and_a_dense_grid_put_them():
    """No gain margin at 0 rad/s: python-control reports ~1e-15 there for these loops."""
    for plant in INTEGRATING:
        c = design_for(plant, 0.0)
        k, design = c.check, c.design
        assert not any('gain margin 0.00' in f for f in k.failures), plant
        # the gain margin is where a closed-loop pole leaves the unit circle
        assert stable_with_gain(design, plant, 0.995 * k.gain_margin), plant
        assert not stable_with_gain(design, plant, 1.005 * k.gain_margin), plant
        assert k.gain_margin_low == 0.0 and stable_with_gain(design, plant, 0.01)
        w, loop = _dense_loop(design, plant)
        assert k.modulus_margin == pytest.approx(np.min(np.abs(1.0 + loop)), rel=1e-4)
        # the dense grid's crossings of the negative real axis: 1/gm is the first left of -1
        im = np.imag(loop)
        cross = np.flatnonzero((np.sign(im[:-1]) != np.sign(im[1:])) & (np.real(loop[1:]) < 0))
        factors = -1.0 / np.real(loop[np.append(cross + 1, w.size - 1)])   # L real at π/Ts
        assert k.gain_margin == pytest.approx(np.min(factors[factors > 1.0]), rel=1e-3)
        mag = np.abs(loop) - 1.0
        near = np.flatnonzero(np.sign(mag[:-1]) != np.sign(mag[1:]))
        assert k.phase_margin_deg == pytest.approx(
            np.min(180.0 - np.abs(np.degrees(np.angle(loop[near])))), abs=0.05)


def stable_with_gain(design, plant, factor):
    return max(abs(p) for p in design.closed_loop_poles(scaled(plant, factor))) < 1.0


def test_a_near_cancelling_pole_zero_pair_is_warned_about():
    a = np.convolve(SEED.a, [1.0, -0.9])
    b = np.convolve(SEED.b, [1.0, -0.899])
    warned = design_for(PolyModel(a, b, SEED.delay, SEED.sample_time_s), 0.0).check.warnings
    assert any('0.9' in w and 'nearly cancel' in w for w in warned)
    assert not any('nearly cancel' in w for w in design_for(SEED, 0.0).check.warnings)
