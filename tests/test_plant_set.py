"""The check against every plant the record allows: over random plants identified from
short noisy records, the designs written that miss their limits on the plant itself, and
the plants refused whose own design meets them."""

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.stats import chi2

from sprayer_control.commissioning.identification import (
    _invertible, _residuals, ESTIMATION_SHARE, fit_structure, identify, plant_set, Structure)
from sprayer_sim.demos.plant_set_demo import random_plant, record, sweep, truth_inside


def test_the_set_covers_the_truth_and_keeps_bad_designs_from_being_written():
    """The first 23 random plants of seed 3 (docs/commissioning.md has 100). With the
    identified model alone 2 written designs miss their limits on the plant, with the set
    1 (phase margin 28.1°): an integrating plant whose record rules its truth out (24.0
    from the estimate in squared Mahalanobis distance, the 95 % radius 7.8; the truth's
    best cost over the estimate's a likelihood ratio of 23.0). The truth lies inside the
    set's 95 % ellipsoid for 19 of the 22 identified, 8 of the 9 integrating (before the
    search scored the predictor that runs and started from Hannan-Rissanen estimates: 17
    of 23, 6 of 10). The set refuses 3 plants whose own design meets its limits (1
    before), all integrating; one record is not identified (its integrator's estimate
    outside the circle)."""
    out = sweep(23, seed=3)
    assert out['identified'] == 22
    assert (out['missed_model'], out['missed_set']) == (2, 1)
    assert out['missed_set_how'] == ['phase margin 28.1° below 30°']
    assert out['truth_inside_set'] == 19
    assert (out['identified_integrating'], out['truth_inside_set_integrating']) == (9, 8)
    assert out['refused_good_set'] == out['refused_good_set_integrating'] == 3


def test_the_set_is_the_stable_part_of_the_scaled_ellipsoid_of_the_estimate():
    """Every point is on the 95 % boundary of the covariance times cov_scale:
    (theta - theta_hat)^T (k Cov)^-1 (...) = chi2_p, its A stable or integrating; the points
    left out have a root outside the unit circle."""
    rng = np.random.default_rng(5)
    plant, structure = random_plant(rng)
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
    rng = np.random.default_rng(3)
    scales = {False: [], True: []}
    for _ in range(30):
        plant, structure = random_plant(rng)
        data, _ = record(plant, rng)
        try:
            ident = identify(data, structures=[structure])
        except ValueError:
            continue
        scales[abs(sum(plant.a)) < 1e-9].append(ident.cov_scale)
    assert np.median(scales[False]) < 1.2
    assert max(scales[True]) > 3.0


def test_the_estimate_of_an_integrating_plant_is_the_minimum_the_truth_leads_to():
    """Plant 23 of seed 3 (integrating, white meter noise: C = A, its root on the circle).
    A search started from the truth (C = A, scored with C kept invertible) and the
    estimate end at the same cost; before, the search crossed the circle with C (1.046)
    and the reflection at the end left the estimate at 5498 against 4814, a1 0.96 off."""
    rng = np.random.default_rng(3)
    for _ in range(23):
        plant, structure = random_plant(rng)
        data, _ = record(plant, rng)
    assert abs(sum(plant.a)) < 1e-9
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
    rng = np.random.default_rng(3)
    for _ in range(66):
        plant, structure = random_plant(rng)
        data, _ = record(plant, rng)
    assert abs(sum(plant.a)) < 1e-9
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
