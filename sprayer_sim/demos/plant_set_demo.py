"""The check against the plants the record allows, over random plants.

``python -m sprayer_sim.demos.plant_set_demo --plants 100`` draws plants like issue 23's
(1-2 poles in (0.3, 0.95), 1-2 B coefficients, 0-3 samples of delay, the plunger's
integrator 40 % of the time), records each for 400-900 samples at 10-20 dB SNR, identifies
it in its own structure (an integrating plant with its root at z = 1 known, as
``sprayer-identify --integrator``) and designs from the estimate with and without the plant set. It
counts the written designs that miss their limits on the true plant, and the plants refused
whose own design (the rules on the true plant) meets its limits. ``--level`` and
``--draws`` set the plant set's confidence and its number of random points;
``--free-integrator`` identifies the integrating plants with a free pole instead.
"""

import argparse
import json

import numpy as np
from scipy.signal import lfilter
from scipy.stats import chi2

from sprayer_control.commissioning.design_rules import check_design, CheckLimits, design_for
from sprayer_control.commissioning.experiment import ExperimentData
from sprayer_control.commissioning.identification import (
    identify, plant_set, PLANT_SET_DRAWS, PLANT_SET_LEVEL, Structure)
from sprayer_control.flow.model import PolyModel
from sprayer_sim.demos.identify_demo import closed_loop_test

TS = 0.1


def random_plant(rng):
    """(plant, structure): a plant of 1-2 poles in (0.3, 0.95), 1-2 B coefficients, 0-3
    samples of delay, with the plunger's integrator 40 % of the time, and its structure on
    the record (nk: the sampling and the loop's sample added; C of A's order for white meter
    noise)."""
    na, nb, d = (int(v) for v in rng.integers([1, 1, 0], [3, 3, 4]))
    integrating = bool(rng.random() < 0.4)
    poles = rng.uniform(0.3, 0.95, na)
    a = np.poly(np.append(poles, 1.0) if integrating else poles)
    b = rng.uniform(0.2, 1.0, nb) * (0.05 if integrating else 0.5)
    plant = PolyModel(tuple(a), (0.0,) + tuple(b), d, TS)
    return plant, Structure(na + integrating, nb, d + 2, na + integrating)


def record(plant, rng):
    """(ExperimentData, noise std): 400-900 samples at 10-20 dB SNR, a PRBS (held 2) in
    open loop, or under a P controller for an integrating plant; the reading one sample
    late, as the node's."""
    n = int(rng.integers(400, 900))
    if abs(sum(plant.a)) < 1e-9:
        data, clean = closed_loop_test(model=plant, noise_std_lpm=0.0, setpoint_lpm=0.0,
                                       kp=0.3 / sum(plant.b), duration_s=n * TS,
                                       seed=int(rng.integers(1 << 30)), dither_pct=10.0,
                                       hold=2)
        u = data.duty_pct
    else:
        u = 10.0 * np.repeat(rng.integers(0, 2, n // 2 + 1) * 2.0 - 1.0, 2)[:n]
        clean = np.concatenate([[0.0], lfilter(plant.numerator, plant.a, u)[:-1]])
    noise = np.std(clean) / 10 ** (rng.uniform(10.0, 20.0) / 20.0)
    y = clean + noise * rng.standard_normal(n)
    return ExperimentData(np.arange(n) * TS, u, y, TS, 'random plant'), noise


def truth_inside(ident, plant, level=PLANT_SET_LEVEL):
    """Whether ``plant`` (its coefficients in the identified structure) lies inside the
    ``level`` ellipsoid :func:`plant_set` draws its points from (the covariance times
    ``cov_scale``), and its squared Mahalanobis distance from the estimate."""
    truth = plant.with_delay(1)
    d = (np.concatenate([ident.model.a[1:], ident.model.b[1:]])
         - np.concatenate([truth.a[1:], truth.b[1:]]))
    cov = ident.cov_scale * ident.cov
    p = np.linalg.matrix_rank(cov)
    dist = float(d @ np.linalg.pinv(cov) @ d)
    return bool(dist <= chi2.ppf(level, p)), dist


def sweep(plants, seed=3, limits=CheckLimits(), level=PLANT_SET_LEVEL, draws=PLANT_SET_DRAWS,
          known_integrator=True):
    """Counts over ``plants`` random plants (seeded): identified, written and missed (the
    written design out of its limits on the true plant) with the identified model alone
    and with the plant set (:func:`plant_set` at ``level`` with ``draws`` random points);
    refused by the set, and of those the plants whose own design meets its limits; the
    integrating plants among the missed and wrongly refused, and the limits each design
    written with the set misses on its plant; the coverage: of the identified (stable,
    integrating) plants, those inside the set's ``level`` ellipsoid.
    ``known_integrator``: an integrating plant is identified with its root at z = 1 in the
    structure (:attr:`Structure.integrator`), else with a free pole."""
    rng = np.random.default_rng(seed)
    out = {'plants': plants, 'identified': 0, 'identified_integrating': 0,
           'truth_inside_set': 0, 'truth_inside_set_integrating': 0,
           'written_model': 0, 'missed_model': 0,
           'written_set': 0, 'missed_set': 0, 'refused_set': 0, 'refused_good_set': 0,
           'missed_set_integrating': 0, 'refused_good_set_integrating': 0,
           'missed_set_how': []}
    for _ in range(plants):
        plant, structure = random_plant(rng)
        data, noise = record(plant, rng)
        integrating = bool(abs(sum(plant.a)) < 1e-9)
        if known_integrator and integrating:
            structure = Structure(structure.na, structure.nb, structure.nk, structure.nc,
                                  integrator=True)
        try:
            ident = identify(data, structures=[structure])
        except ValueError:
            continue                     # nothing to design from: nothing written
        out['identified'] += 1
        inside = truth_inside(ident, plant, level)[0]
        out['identified_integrating'] += integrating
        out['truth_inside_set'] += inside
        out['truth_inside_set_integrating'] += int(inside and integrating)
        truth = plant.with_delay(1)
        for key, points in (('model', ()), ('set', plant_set(ident, level, draws))):
            made = design_for(ident.model, ident.noise_std_lpm, limits=limits,
                              plant_set=points)
            if made.check.passed:
                out[f'written_{key}'] += 1
                check = check_design(made.design, truth, noise, limits)
                if not check.passed:
                    out[f'missed_{key}'] += 1
                    if key == 'set':
                        out['missed_set_integrating'] += integrating
                        out['missed_set_how'].append('; '.join(check.failures))
            elif key == 'set':
                out['refused_set'] += 1
                if design_for(truth, noise, limits=limits).check.passed:
                    out['refused_good_set'] += 1
                    out['refused_good_set_integrating'] += integrating
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--plants', type=int, default=100)
    p.add_argument('--seed', type=int, default=3)
    p.add_argument('--level', type=float, default=PLANT_SET_LEVEL,
                   help=f'the plant set\'s confidence level (default {PLANT_SET_LEVEL:g})')
    p.add_argument('--draws', type=int, default=PLANT_SET_DRAWS,
                   help=f'random points of the set (default {PLANT_SET_DRAWS})')
    p.add_argument('--free-integrator', action='store_true',
                   help='identify the integrating plants with a free pole, not the root at '
                        'z = 1 known')
    args = p.parse_args(argv)
    print(json.dumps(sweep(args.plants, args.seed, level=args.level, draws=args.draws,
                           known_integrator=not args.free_integrator),
                     indent=1, ensure_ascii=False))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
