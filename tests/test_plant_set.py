"""The check against every plant the record allows: over random plants identified from
short noisy records, the designs written that miss their limits on the plant itself, and
the plants refused whose own design meets them."""

import ast
import itertools
import math

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.stats import chi2

from sprayer_control.commissioning.design_rules import check_design, CheckLimits, design_for
from sprayer_control.commissioning.identification import (
    _invertible, _residuals, alternatives, ESTIMATION_SHARE, fit_structure, identify,
    plant_ellipsoid, plant_set, Structure)
from sprayer_control.commissioning.parameter_ellipsoid import (
    check_allowed, check_ellipsoid, ParameterEllipsoid)
from sprayer_control.flow.gpc import GpcDesign
from sprayer_sim.demos import plant_set_demo
from sprayer_sim.demos.plant_set_demo import (
    draw, draws, integrating, own_and_lower_orders, random_plant, record, sweep, truth_inside)


def test_the_set_covers_the_truth_and_keeps_bad_designs_from_being_written():
    """The first 23 random plants of seed 3 of issue 23's mix (docs/commissioning.md has
    100), each identified in its own structure, an integrating plant's with its root at
    z = 1 known: no design written misses its limits on the plant, from the identified
    model alone or with the set; the truth lies inside the set's 95 % ellipsoid for 20 of
    the 23, all 6 integrating ones. The model alone writes 20 (the rules' design misses
    its limits on the model for 3); the set's retuning, which also starts from a design
    that misses on its model, writes all 23 and refuses none."""
    out = sweep(23, seed=3)
    assert out['identified'] == 23
    assert (out['written_model'], out['missed_model']) == (20, 0)
    assert (out['written_set'], out['missed_set']) == (23, 0)
    assert out['truth_inside_set'] == 20
    assert (out['identified_integrating'], out['truth_inside_set_integrating']) == (6, 6)
    assert out['refused_set'] == out['refused_good_set'] == 0


def test_a_record_that_rules_its_truth_out_does_so_itself_not_the_search():
    """Plant 17 of seed 3 (an integrator and a pole, white meter noise) identified with a
    free pole: the truth is 24.0 from the estimate in squared Mahalanobis distance (the
    95 % radius 7.8). The estimate is the record's lowest minimum: a search started at
    the truth ends at a higher cost. With the integrator known the truth is inside the
    set and the design written meets its limits on the plant."""
    plant, structure, _, data, noise = draw(3, 16)
    free = identify(data, structures=[structure])
    inside, dist = truth_inside(free, plant)
    assert not inside and dist == pytest.approx(24.0, abs=0.05)
    n = int(round(ESTIMATION_SHARE * data.flow_lpm.size))
    y, u = np.asarray(data.flow_lpm[:n], float), np.asarray(data.duty_pct[:n], float)
    fit = fit_structure(y, u, structure)
    x = np.concatenate([fit.a[1:], fit.beta, fit.c[1:], fit.zi])
    e = _residuals(x, y, u - fit.duty0, structure)
    truth = plant.with_delay(1)
    c0 = np.asarray(truth.a) * 0.999 ** np.arange(len(truth.a))
    x0 = np.concatenate([truth.a[1:], truth.b[1:], c0[1:], np.zeros(structure.nc)])
    from_truth = least_squares(lambda z: _residuals(_invertible(z, structure), y,
                                                    u - fit.duty0, structure), x0, method='lm')
    assert float(e @ e) < 2.0 * from_truth.cost
    known = identify(data, structures=[Structure(structure.na, structure.nb, structure.nk,
                                                 structure.nc, integrator=True)])
    assert truth_inside(known, plant)[0]
    made = design_for(known.model, known.noise_std_lpm, ellipsoid=plant_ellipsoid(known))
    assert made.check.passed
    assert check_design(made.design, truth, noise).passed


def test_the_set_is_the_stable_part_of_the_scaled_ellipsoid_of_the_estimate():
    """Every point is on the 95 % boundary of the covariance times cov_scale:
    (theta - theta_hat)^T (k Cov)^-1 (...) = chi2_p, its A stable or integrating; the points
    left out have a root outside the unit circle."""
    rng = np.random.default_rng(5)
    plant, structure, _ = random_plant(rng)
    data, _ = record(plant, rng)
    ident = identify(data, structures=[structure])
    assert ident.cov_scale >= 1.0
    theta = np.concatenate([ident.model.a[1:], ident.model.b[1:]])
    inv = np.linalg.pinv(ident.cov_scale * ident.cov)
    points = plant_set(ident)
    p = np.linalg.matrix_rank(ident.cov)
    assert 0 < len(points) <= 2 * p + 8
    for _, m in points:
        d = np.concatenate([m.a[1:], m.b[1:]]) - theta
        assert d @ inv @ d == pytest.approx(chi2.ppf(0.95, p), rel=1e-6)
        assert m.delay == ident.model.delay
        assert np.all(np.abs(m.poles()) <= 1.0 + 1e-9)


def test_the_covariance_scale_is_about_one_where_the_covariance_is_right():
    """On stable plants in their own structure (the covariance honest: the truth's squared
    Mahalanobis distances in chi2_p's range) the validation part asks for no scaling in
    most records; on integrating plants, whose free estimates' covariance is optimistic,
    it scales more."""
    scales = {False: [], True: []}
    for plant, structure, _, data, _ in itertools.islice(draws(3, 'narrow'), 30):
        try:
            ident = identify(data, structures=[structure])
        except ValueError:
            continue
        scales[integrating(plant)].append(ident.cov_scale)
    assert np.median(scales[False]) < 1.2
    assert max(scales[True]) > 3.0


def test_the_estimate_of_an_integrating_plant_is_the_minimum_the_truth_leads_to():
    """Plant 23 of seed 3 (integrating, white meter noise: C = A, its root on the circle).
    A search started from the truth (C = A, scored with C kept invertible) and the
    estimate end at the same cost; before, the search crossed the circle with C (1.046)
    and the reflection at the end left the estimate at 5498 against 4814, a1 0.96 off."""
    plant, structure, _, data, _ = draw(3, 22)
    assert integrating(plant)
    n = int(round(ESTIMATION_SHARE * data.flow_lpm.size))
    y, u = np.asarray(data.flow_lpm[:n], float), np.asarray(data.duty_pct[:n], float)
    truth = plant.with_delay(1)
    x0 = np.concatenate([truth.a[1:], truth.b[1:], truth.a[1:], np.zeros(structure.nc)])
    from_truth = least_squares(lambda x: _residuals(_invertible(x, structure), y, u,
                                                    structure), x0, method='lm')
    fit = fit_structure(y, u, structure)
    assert np.all(np.abs(np.roots(fit.c)) < 1.0)
    x = np.concatenate([fit.a[1:], fit.beta, fit.c[1:], fit.zi])
    e = _residuals(x, y, u - fit.duty0, structure)
    assert e.size * np.log(float(e @ e) / (2.0 * from_truth.cost)) < 2.0


def test_a_known_integrator_s_estimate_is_the_minimum_the_truth_leads_to():
    """Plant 66 of seed 3 (the integrator and two poles, white meter noise) identified with
    its root at z = 1 known: on the differenced record C = A' (1 - z^-1) has its root on
    the circle. From the ARX, instrumental and Hannan-Rissanen starts alone the search
    stopped 368 from the truth in squared Mahalanobis distance (the 95 % radius 9.5), at a
    likelihood ratio of 76.6 over the minimum a search from the truth reaches; started
    also from the output-error fit of the integrated record (C tied to A' (1 - z^-1)) it
    ends within 2 of that minimum, the truth inside the set's 95 % ellipsoid."""
    plant, structure, _, data, _ = draw(3, 65)
    assert integrating(plant)
    s = Structure(structure.na, structure.nb, structure.nk, structure.nc, integrator=True)
    ident = identify(data, structures=[s])
    inside, dist = truth_inside(ident, plant)
    assert inside and dist < 5.0
    n = int(round(ESTIMATION_SHARE * data.flow_lpm.size))
    dy = np.diff(np.asarray(data.flow_lpm[:n], float))
    u = np.asarray(data.duty_pct[1:n], float)
    inner = Structure(s.na - 1, s.nb, s.nk, s.nc)
    fit = fit_structure(dy, u, inner, differenced=True)
    x = np.concatenate([fit.a[1:], fit.beta, fit.c[1:], fit.zi])
    e = _residuals(x, dy, u - fit.duty0, inner)
    a_inner = np.polydiv(np.asarray(plant.a), [1.0, -1.0])[0]
    c0 = np.convolve(a_inner, [1.0, -0.999])
    x0 = np.concatenate([a_inner[1:], np.asarray(plant.b)[1:], c0[1:], np.zeros(inner.nc)])
    from_truth = least_squares(lambda z: _residuals(_invertible(z, inner), dy, u - fit.duty0,
                                                    inner), x0, method='lm')
    assert e.size * np.log(float(e @ e) / (2.0 * from_truth.cost)) < 2.0


def test_the_issue_mix_spans_issue_23_s_plants_and_its_records_stay_bounded():
    """Issue 23's mix: na 1-3, nb 1-3, delay 0-4, the integrator 40 % of the time, C of
    degree 0-2 on half of the plants (white meter noise on the others), 500-2400 samples.
    An integrating plant is recorded under a P gain its loop is stable with: at 0.3 / B(1)
    plant 3 of seed 3 (the integrator, three poles, delay 3) diverged to 1e102."""
    rng = np.random.default_rng(3)
    seen = {'na': set(), 'nb': set(), 'delay': set(), 'nc': set()}
    for i in range(60):
        plant, structure, c = random_plant(rng, 'issue')
        seen['na'].add(len(plant.a) - 1 - integrating(plant))
        seen['nb'].add(len(plant.b) - 1)
        seen['delay'].add(plant.delay)
        if c is not None:
            seen['nc'].add(len(c) - 1)
            assert structure.nc == len(c) - 1
        if i < 12:
            data, _ = record(plant, rng, 'issue', c)
            assert 500 <= data.flow_lpm.size < 2400
            assert np.max(np.abs(data.flow_lpm)) < 1e4
        else:
            record(plant, rng, 'issue', c)
    assert seen == {'na': {1, 2, 3}, 'nb': {1, 2, 3}, 'delay': {0, 1, 2, 3, 4},
                    'nc': {0, 1, 2}}


def test_the_documented_sweep_table_is_what_its_sentences_say(repo):
    """docs/commissioning.md's 100-plant table: no design written with the set misses on
    its plant in the plant's own structure; the plants refused whose own design meets the
    limits are none at 95 %, 1 at 99 %, 1 with a free pole and 1 on the narrow mix, each
    then written from a lower order that meets them on the plant, none refused either way;
    with every plant identified by the rule over the lower orders the narrow mix has one
    miss, the known limit the sentences after it say."""
    doc = (repo / 'docs' / 'commissioning.md').read_text()
    rows = [[c.strip() for c in line.strip('|').split('|')] for line in doc.splitlines()
            if line.startswith(('| issue', '| narrow'))]
    sets = {(r[0], r[1], r[2]): r for r in rows if 'set' in r[2]}
    assert len(sets) == 6 and all(len(r) == 10 for r in rows)
    own = {k: r for k, r in sets.items() if 'lower' not in k[0]}
    assert len(own) == 4 and all(r[6] == '0' and r[9] == '0' for r in own.values())
    refused = {k: int(r[7]) for k, r in own.items()}
    assert refused == {('issue', 'known', 'the 95 % set'): 0,
                       ('issue', 'known', 'the 99 % set'): 1,
                       ('issue', 'free pole', 'the 95 % set'): 1,
                       ('narrow', 'known', 'the 95 % set'): 1}
    assert all(r[8] == f'{r[7]} (0)' for r in own.values())
    lower = {k[0]: r for k, r in sets.items() if 'lower' in k[0]}
    assert {k: (r[6], r[7], r[9]) for k, r in lower.items()} == {
        'issue, lower orders': ('0', '0', '0'), 'narrow, lower orders': ('1', '0', '0')}
    text = ' '.join(doc.split())
    assert ('in their own structure the set refuses none at 95 % with the integrator known '
            '(one at 99 %, one with a free pole, one on the narrow mix)') in text
    assert 'so that none is refused either way' in text
    assert 'misses its gain margin on the plant, 1.98 below 2' in text


def test_the_plant_the_ellipsoid_refused_is_written_where_the_record_rules_its_plants_out():
    """Plant 92 of seed 3 of issue 23's mix (the integrator, poles 0.944 and 0.361, delay 3,
    white meter noise), identified in its own structure with the integrator known (the slow
    pole at 0.942, the fast pole 0.361 at -0.58, a zero at 2.07; covariance scaled x3.18):
    its own design meets the limits. Over the 95 % ellipsoid alone nothing was written: it
    reaches plants whose two poles beside the integrator are a pair near 1 that a zero of
    B nearly cancels (A' roots 0.988 +- 0.025j, B's zero at 0.98), and the best tuning
    meets the phase margin only to 0.37 of the radius (the truth at 0.25). The record
    rules that plant out:
    its prediction-error cost on the record puts it at 1.74 times the radius (the truth at
    0.46). With the set cut where the record rules its plants out the retuning writes N2
    60, Nu 3, T 1 - 0.95 z^-1, which meets the limits on the true plant (phase margin
    48.02°, gain margin 3.86, modulus margin 0.667); the nearest plant of the ellipsoid on
    which it misses (0.34 of the radius) is one the record rules out (1.44), and of 600
    random plants of the ellipsoid (within its cuts) every one the record allows meets the
    limits with it."""
    plant, structure, _, data, noise = draw(3, 92, 'issue')
    assert integrating(plant) and plant.delay == 3
    s = Structure(structure.na, structure.nb, structure.nk, structure.nc, integrator=True)
    ident = identify(data, structures=[s])
    assert ident.cov_scale == pytest.approx(3.18, abs=0.01)
    # The poles beside the integrator: the slow one placed, the fast one not.
    assert sorted(np.roots(np.polydiv(plant.a, [1.0, -1.0])[0])) == pytest.approx(
        [0.361, 0.944], abs=5e-4)
    assert sorted(np.roots(np.polydiv(ident.model.a, [1.0, -1.0])[0])) == pytest.approx(
        [-0.58, 0.942], abs=5e-3)
    assert np.roots(np.trim_zeros(np.asarray(ident.model.b), 'f')) == pytest.approx(
        [2.07], abs=0.005)
    truth = plant.with_delay(1)
    assert design_for(truth, noise).check.passed
    ell = plant_ellipsoid(ident)
    alone = ParameterEllipsoid.of(ident.model, ident.cov_scale * ident.cov, 0.95)
    refused = design_for(ident.model, ident.noise_std_lpm, ellipsoid=alone)
    assert not refused.check.passed
    failure = refused.check.failures[-1]
    assert 'the phase margin is reached' in failure and 'at 0.37 times' in failure
    a = failure[failure.index('(A = ') + 5:failure.index('], B')] + ']'
    b = failure[failure.index('B = ') + 4:failure.index(']);') + 1]
    a, b = np.array(ast.literal_eval(a)), np.array(ast.literal_eval(b))
    inner = np.roots(np.polydiv(a, [1.0, -1.0])[0])
    assert np.allclose(sorted(inner, key=np.imag), [0.988 - 0.025j, 0.988 + 0.025j],
                       atol=2e-3)
    assert np.roots(np.trim_zeros(b, 'f')) == pytest.approx([0.98], abs=5e-3)

    def rho(theta):
        return np.sqrt(ell.record.radius2(theta)) / ell.radius
    assert rho(np.concatenate([a[1:], b[1:]])) == pytest.approx(1.74, abs=0.01)
    assert rho(np.concatenate([truth.a[1:], truth.b[1:]])) == pytest.approx(0.46, abs=0.01)
    assert alone.mahalanobis(truth) / alone.radius == pytest.approx(0.25, abs=0.01)
    made = design_for(ident.model, ident.noise_std_lpm, ellipsoid=ell)
    assert made.check.passed
    assert (made.tuning.n2, made.tuning.nu, made.tuning.t) == (60, 3, pytest.approx(
        (1.0, -0.95)))
    on_truth = check_design(made.design, truth, noise)
    assert on_truth.passed
    assert (on_truth.phase_margin_deg, on_truth.gain_margin, on_truth.modulus_margin) == \
        pytest.approx((48.02, 3.86, 0.667), abs=0.005)
    nearest = check_ellipsoid(made.design, alone, CheckLimits())
    assert nearest.radius / nearest.set_radius == pytest.approx(0.34, abs=0.005)
    assert rho(np.concatenate([nearest.plant.a[1:], nearest.plant.b[1:]])) == \
        pytest.approx(1.44, abs=0.01)
    rng = np.random.default_rng(0)
    normals, offsets = alone.cut_in_x()
    allowed = 0
    for _ in range(600):
        z = rng.standard_normal(alone.rank)
        x = z / np.linalg.norm(z) * alone.radius * rng.uniform() ** (1.0 / alone.rank)
        m = alone.model(x)
        if np.all(normals @ x >= offsets) and rho(np.concatenate([m.a[1:], m.b[1:]])) <= 1:
            allowed += 1
            assert check_design(made.design, m).passed
    assert allowed > 50


def test_the_lower_orders_are_the_grid_s_at_the_structure_s_delay():
    """Plant 92's structure (na 3 with the integrator, nb 2, nk 5, nc 3 = na): na 1-3 by
    nb 1-2 at nk 5, nc following na; a coloured plant's fixed nc (2 beside na 1) is kept."""
    s = Structure(3, 2, 5, 3, integrator=True)
    assert own_and_lower_orders(s) == [Structure(na, nb, 5, na, integrator=True)
                                       for na in (1, 2, 3) for nb in (1, 2)]
    assert own_and_lower_orders(Structure(1, 2, 3, 2)) == [Structure(1, 1, 3, 2),
                                                           Structure(1, 2, 3, 2)]


def test_the_tuning_grid_scores_a_tuning_as_the_retuning_does(monkeypatch):
    """The grid of plant_set_demo --tuning-grid on plant 92 of seed 3 cut to the tuning the
    retuning over the ellipsoid alone ended at (N2 60, Nu 1, λ x 1/64 of the rule's, T
    1 - 0.99 z^-1): scored with the record's cuts, as the retuning scores it
    (check_allowed), 0.74 of the radius, where it misses on a plant the record allows."""
    monkeypatch.setattr(plant_set_demo, 'GRID', {'n1': (1,), 'nu': (1,), 'n2': (60,),
                                                 'lambda_log2': (-6,), 't': ((0.99,),)})
    tried, ratio, tuning = plant_set_demo.tuning_grid(92)
    assert tried == 1 and ratio == pytest.approx(0.740, abs=0.001)
    assert (tuning.n2, tuning.nu, tuning.t) == (60, 1, pytest.approx((1.0, -0.99)))
    assert tuning.lam == pytest.approx(26523.6, rel=1e-5)
    plant, structure, _, data, _ = draw(3, 92, 'issue')
    s = Structure(structure.na, structure.nb, structure.nk, structure.nc, integrator=True)
    ident = identify(data, structures=[s])
    check, _ = check_allowed(GpcDesign(ident.model, tuning), plant_ellipsoid(ident),
                             CheckLimits())
    assert check.radius / check.set_radius == pytest.approx(ratio, rel=1e-9)
    assert check.record_radius <= check.set_radius


def test_a_lower_order_design_can_miss_on_the_truth_its_set_leaves_out():
    """The known limit of docs/commissioning.md: plant 69 of the narrow mix, seed 3 (the
    integrator and a pole, B of two coefficients, delay 3), identified over its own
    structure and the lower orders: the rule picks B of one coefficient, its own structure
    fitting as well. The design written from the lower order's set (N2 16, T 1 - 0.9 z^-1)
    misses its gain margin on the true plant (1.98), which that set does not hold."""
    plant, structure, _, data, noise = draw(3, 69)
    assert integrating(plant)
    s = Structure(structure.na, structure.nb, structure.nk, structure.nc, integrator=True)
    ident = identify(data, structures=own_and_lower_orders(s))
    assert ident.structure == Structure(2, 1, 5, 2, integrator=True)
    assert [label for label, _ in alternatives(ident)] == [s.label()]
    made = design_for(ident.model, ident.noise_std_lpm, alternatives=alternatives(ident),
                      ellipsoid=plant_ellipsoid(ident))
    assert made.check.passed and made.tuning.t == pytest.approx((1.0, -0.9))
    missed = check_design(made.design, plant.with_delay(1), noise)
    assert missed.failures == ('gain margin 1.98 below 2',)


def test_a_tuning_grid_with_no_stable_tuning_says_so(monkeypatch, capsys):
    """Cut to one tuning of plant 92 whose own closed loop is unstable (N2 6, Nu 2, λ 2^-30
    of the rule's: nearly a deadbeat law, it cancels the identified model's zero at 2.07,
    which becomes a closed-loop pole): no tuning to report, said so and exit status 1, not
    a crash on the missing tuning."""
    monkeypatch.setattr(plant_set_demo, 'GRID', {'n1': (1,), 'nu': (2,), 'n2': (6,),
                                                 'lambda_log2': (-30,), 't': ((),)})
    assert plant_set_demo.tuning_grid(92)[1:] == (-math.inf, None)
    with pytest.raises(SystemExit) as stop:
        plant_set_demo.main(['--tuning-grid', '92'])
    assert stop.value.code == 1
    assert 'none of the 1 tunings on the grid gives plant 92 a stable loop' in \
        capsys.readouterr().err
