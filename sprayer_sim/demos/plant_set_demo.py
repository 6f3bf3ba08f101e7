"""The check against the plants the record allows, over random plants.

``python -m sprayer_sim.demos.plant_set_demo --plants 100`` draws plants of issue 23's mix
(:data:`MIXES`: 1-3 poles in (0.3, 0.95), 1-3 B coefficients, 0-4 samples of delay, the
plunger's integrator 40 % of the time, white meter noise or the equation noise C/A e with
C of degree 0-2, 500-2400 samples at 10-40 dB SNR; ``--mix narrow`` the narrower one of the
first sweeps), identifies each in its own structure (an integrating plant with its root at
z = 1 known, as ``sprayer-identify --integrator``) and designs from the estimate with the
identified model alone and with the plant set's bound
(:func:`~sprayer_control.commissioning.identification.plant_ellipsoid`). It counts the
written designs that miss their limits on the true plant, and the plants refused whose own
design (the rules on the true plant) meets its limits. A plant the set refuses in its own
structure is identified again as ``sprayer-identify`` would at its delay, over its own
structure and the lower orders (:func:`own_and_lower_orders`: the fewest parameters that fit
as well, the identification's rule), and, where that is a lower order, designed from it
with its own set and the stability check with the others that fit as well; those written
are checked on the true plant as well. ``--level`` sets the plant set's confidence;
``--free-integrator`` identifies the integrating plants with a free pole;
``--lower-orders`` identifies every plant over its own structure and the lower orders;
``--tuning-grid K`` tries a grid of tunings on plant K's set (:func:`tuning_grid`).
"""

import argparse
import itertools
import json
import math

import numpy as np
from scipy.signal import lfilter
from scipy.stats import chi2

from sprayer_control.commissioning.design_rules import (
    check_design, CheckLimits, design_for, DesignRules)
from sprayer_control.commissioning.parameter_ellipsoid import check_allowed
from sprayer_control.commissioning.experiment import ExperimentData
from sprayer_control.commissioning.identification import (
    alternatives, candidate_structures, identify, plant_ellipsoid, PLANT_SET_LEVEL, Structure)
from sprayer_control.flow.gpc import GpcDesign, GpcTuning
from sprayer_control.flow.model import PolyModel
from sprayer_sim.demos.identify_demo import closed_loop_test

TS = 0.1


#: The plant mixes: issue 23's (na 1-3, nb 1-3, delay 0-4, C of degree 0-2, 10-40 dB,
#: 500-2400 samples) and the narrower one of the first sweeps (1-2 poles, 1-2 B
#: coefficients, 0-3 samples of delay, white meter noise, 10-20 dB, 400-900 samples, an
#: integrating plant's P gain 0.3 / B(1) even where that loop is unstable and the duty's
#: ±100 % bound holds it in a limit cycle).
MIXES = {'issue': {'na': (1, 3), 'nb': (1, 3), 'delay': (0, 4), 'snr_db': (10.0, 40.0),
                   'samples': (500, 2400), 'coloured': True, 'stable_gain': True},
         'narrow': {'na': (1, 2), 'nb': (1, 2), 'delay': (0, 3), 'snr_db': (10.0, 20.0),
                    'samples': (400, 900), 'coloured': False, 'stable_gain': False}}


def integrating(plant):
    """Whether ``plant`` (a PolyModel) has A(1) = 0: the plunger's integrator."""
    return bool(abs(sum(plant.a)) < 1e-9)


def random_plant(rng, mix='narrow'):
    """(plant, structure): a plant of ``na`` poles in (0.3, 0.95), ``nb`` B coefficients,
    ``delay`` samples of delay (ranges of :data:`MIXES`), with the plunger's integrator
    40 % of the time, and its structure on the record (nk: the sampling and the loop's
    sample added; C of A's order for white meter noise), and C: None for white meter noise;
    in the issue's mix half of the plants have the equation noise ``C/A e`` instead, C of
    degree 0-2 (roots in (-0.5, 0.8)), the structure's nc its degree."""
    m = MIXES[mix]
    ranges = np.array([m['na'], m['nb'], m['delay']])
    na, nb, d = (int(v) for v in rng.integers(ranges[:, 0], ranges[:, 1] + 1))
    plunger = bool(rng.random() < 0.4)
    poles = rng.uniform(0.3, 0.95, na)
    a = np.poly(np.append(poles, 1.0) if plunger else poles)
    b = rng.uniform(0.2, 1.0, nb) * (0.05 if plunger else 0.5)
    plant = PolyModel(tuple(a), (0.0,) + tuple(b), d, TS)
    c = None
    if m['coloured'] and rng.random() < 0.5:
        c = tuple(np.atleast_1d(np.poly(rng.uniform(-0.5, 0.8, int(rng.integers(0, 3))))))
    nc = na + plunger if c is None else len(c) - 1
    return plant, Structure(na + plunger, nb, d + 2, nc), c


def _closed_loop(plant, kp, dither, e, c):
    """The reading (the plant's output one sample late, as the node's) of ``plant`` under
    ``u = -kp reading + dither`` with the equation noise ``C e`` (``c`` None: no noise on
    the equation), and u."""
    n = dither.size
    a, num = np.asarray(plant.a), np.asarray(plant.numerator)
    c = np.ones(1) if c is None else np.asarray(c)
    y, u = np.zeros(n + 1), np.zeros(n)
    for k in range(n):
        u[k] = -kp * (y[k - 1] if k else 0.0) + dither[k]
        acc = 0.0
        for i in range(1, min(a.size, k + 2)):
            acc -= a[i] * y[k + 1 - i]
        for i in range(min(num.size, k + 2)):
            acc += num[i] * (u[k + 1 - i] if k + 1 - i < n else 0.0)
        for i in range(min(c.size, k + 2)):
            acc += c[i] * e[k + 1 - i]
        y[k + 1] = acc
    return np.concatenate([[0.0], y[:n - 1]]), u


def stable_gain(plant):
    """The P gain [% per l/min] of an integrating plant's record: 0.3 / B(1) when its loop
    (the reading one sample late) is stable, else of its halvings (ten) the one whose loop
    has the smallest largest pole: a long delay and slow poles take the loop across."""
    a, num = np.asarray(plant.a), np.concatenate([[0.0], plant.numerator])

    def radius(kp):
        char = np.zeros(max(a.size, num.size))
        char[:a.size] += a
        char[:num.size] += kp * num
        return float(np.max(np.abs(np.roots(np.trim_zeros(char, 'b')))))

    kp = 0.3 / float(np.sum(plant.b))
    return kp if radius(kp) < 1.0 else min((kp / 2.0 ** k for k in range(11)), key=radius)


def record(plant, rng, mix='narrow', c=None):
    """(ExperimentData, noise std): a record of the mix's length at its SNR, a PRBS (held 2)
    in open loop, or under a P controller for an integrating plant; the reading one sample
    late, as the node's. White meter noise, or with ``c`` the equation noise ``C/A e``
    scaled to the SNR (its std in the record against that of the noise-free response);
    the noise std returned is that of the meter noise, or of e."""
    m = MIXES[mix]
    n = int(rng.integers(*m['samples']))
    if integrating(plant) and c is None:
        kp = stable_gain(plant) if m['stable_gain'] else 0.3 / float(np.sum(plant.b))
        data, clean = closed_loop_test(model=plant, noise_std_lpm=0.0, setpoint_lpm=0.0,
                                       kp=kp, duration_s=n * TS,
                                       seed=int(rng.integers(1 << 30)), dither_pct=10.0,
                                       hold=2)
        u = data.duty_pct
    elif integrating(plant):
        dither = 10.0 * np.repeat(rng.integers(0, 2, n // 2 + 1) * 2.0 - 1.0, 2)[:n]
        kp = stable_gain(plant)
        clean, u_clean = _closed_loop(plant, kp, dither, np.zeros(n + 1), None)
        e = rng.standard_normal(n + 1)
        v, u_noise = _closed_loop(plant, kp, np.zeros(n), e, c)
        scale = np.std(clean) / 10 ** (rng.uniform(*m['snr_db']) / 20.0) / np.std(v)
        y, u = clean + scale * v, u_clean + scale * u_noise
        return ExperimentData(np.arange(n) * TS, u, y, TS, 'random plant'), scale
    else:
        u = 10.0 * np.repeat(rng.integers(0, 2, n // 2 + 1) * 2.0 - 1.0, 2)[:n]
        clean = np.concatenate([[0.0], lfilter(plant.numerator, plant.a, u)[:-1]])
    snr = 10 ** (rng.uniform(*m['snr_db']) / 20.0)
    if c is None:
        noise = np.std(clean) / snr
        y = clean + noise * rng.standard_normal(n)
        return ExperimentData(np.arange(n) * TS, u, y, TS, 'random plant'), noise
    v = np.concatenate([[0.0], lfilter(c, plant.a, rng.standard_normal(n))[:-1]])
    scale = np.std(clean) / snr / np.std(v)
    return ExperimentData(np.arange(n) * TS, u, clean + scale * v, TS, 'random plant'), scale


def draws(seed, mix='issue'):
    """The random plants of ``seed`` in order, each with its record: (plant, structure, C,
    ExperimentData, noise std), from one generator (:func:`random_plant`, :func:`record`)."""
    rng = np.random.default_rng(seed)
    while True:
        plant, structure, c = random_plant(rng, mix)
        yield (plant, structure, c) + record(plant, rng, mix, c)


def draw(seed, k, mix='narrow'):
    """The ``k``-th (from 0) of :func:`draws`."""
    return next(itertools.islice(draws(seed, mix), k, None))


def truth_inside(ident, plant, level=PLANT_SET_LEVEL):
    """Whether ``plant`` (its coefficients in the identified structure) lies inside the
    ``level`` ellipsoid the check bounds (:func:`plant_ellipsoid`: the covariance times
    ``cov_scale``), and its squared Mahalanobis distance from the estimate. The truths of
    both mixes meet the set's cuts (poles in (0.3, 0.95) and at 1)."""
    truth = plant.with_delay(1)
    d = (np.concatenate([ident.model.a[1:], ident.model.b[1:]])
         - np.concatenate([truth.a[1:], truth.b[1:]]))
    cov = ident.cov_scale * ident.cov
    p = np.linalg.matrix_rank(cov)
    dist = float(d @ np.linalg.pinv(cov) @ d)
    return bool(dist <= chi2.ppf(level, p)), dist


def own_and_lower_orders(structure):
    """The structures of the identification's grid (:func:`candidate_structures`) at
    ``structure``'s delay with at most its na and nb: its noise order nc as the grid's (nc =
    na) when it is na, else kept; its integrator kept."""
    s = structure
    grid = candidate_structures(s.na, s.nb, s.nk - 1, nc=None if s.nc == s.na else s.nc,
                                integrator=s.integrator)
    return [c for c in grid if c.nk == s.nk]


def sweep(plants, seed=3, limits=CheckLimits(), level=PLANT_SET_LEVEL, known_integrator=True,
          mix='issue', lower_orders=False):
    """Counts over ``plants`` random plants (seeded): identified, written and missed (the
    written design out of its limits on the true plant) with the identified model alone
    and with the plant set (the bound over :func:`plant_ellipsoid` at ``level``);
    refused by the set, and of those the plants whose own design meets its limits (their
    index from 0 in ``refused_good_set_plants``); the integrating plants among the missed
    and wrongly refused, and the limits each design written with the set misses on its
    plant; of the plants the set refuses, those whose record the identification's rule
    over :func:`own_and_lower_orders` gives a lower order (``lower_order``), of them those
    written from it with its set (``lower_written``) and those missing their limits on the
    true plant (``lower_missed``), and the plants refused either way whose own design
    meets its limits (``refused_good_after_lower``, their index in
    ``refused_good_after_lower_plants``); the coverage: of the identified (stable,
    integrating) plants, those inside the set's ``level`` ellipsoid.
    ``known_integrator``: an integrating plant is identified with its root at z = 1 in the
    structure (:attr:`Structure.integrator`), else with a free pole; ``mix``: a key of
    :data:`MIXES`; ``lower_orders``: every plant identified over :func:`own_and_lower_orders`
    by the identification's rule, designed with the others that fit as well
    (``identified_lower_order`` counts those given a lower order; the coverage counts the
    others), as ``sprayer-commission`` at the plant's delay; nothing is then identified
    again."""
    out = {'plants': plants, 'identified': 0, 'identified_integrating': 0,
           'truth_inside_set': 0, 'truth_inside_set_integrating': 0,
           'written_model': 0, 'missed_model': 0,
           'written_set': 0, 'missed_set': 0, 'refused_set': 0, 'refused_good_set': 0,
           'missed_set_integrating': 0, 'refused_good_set_integrating': 0,
           'missed_set_how': [], 'refused_good_set_plants': [], 'lower_order': 0,
           'lower_written': 0, 'lower_missed': 0, 'refused_good_after_lower': 0,
           'refused_good_after_lower_plants': [], 'identified_lower_order': 0}
    for k, (plant, structure, _, data, noise) in enumerate(
            itertools.islice(draws(seed, mix), plants)):
        plant_integrates = integrating(plant)
        if known_integrator and plant_integrates:
            structure = Structure(structure.na, structure.nb, structure.nk, structure.nc,
                                  integrator=True)
        try:
            ident = identify(data, structures=own_and_lower_orders(structure)
                             if lower_orders else [structure])
        except ValueError:
            continue                     # nothing to design from: nothing written
        out['identified'] += 1
        others = alternatives(ident) if lower_orders else ()
        own = ident.structure == structure
        out['identified_lower_order'] += not own
        inside = own and truth_inside(ident, plant, level)[0]
        out['identified_integrating'] += plant_integrates
        out['truth_inside_set'] += inside
        out['truth_inside_set_integrating'] += int(inside and plant_integrates)
        truth = plant.with_delay(1)
        for key, ellipsoid in (('model', None), ('set', plant_ellipsoid(ident, level))):
            made = design_for(ident.model, ident.noise_std_lpm, limits=limits,
                              alternatives=others, ellipsoid=ellipsoid)
            if made.check.passed:
                out[f'written_{key}'] += 1
                check = check_design(made.design, truth, noise, limits)
                if not check.passed:
                    out[f'missed_{key}'] += 1
                    if key == 'set':
                        out['missed_set_integrating'] += plant_integrates
                        out['missed_set_how'].append('; '.join(check.failures))
            elif key == 'set':
                out['refused_set'] += 1
                good = design_for(truth, noise, limits=limits).check.passed
                if good:
                    out['refused_good_set'] += 1
                    out['refused_good_set_integrating'] += plant_integrates
                    out['refused_good_set_plants'].append(k)
                rescued = not lower_orders and _written_from_a_lower_order(
                    out, data, structure, truth, noise, limits, level)
                if good and not rescued:
                    out['refused_good_after_lower'] += 1
                    out['refused_good_after_lower_plants'].append(k)
    return out


def _written_from_a_lower_order(out, data, structure, truth, noise, limits, level):
    """Whether the identification's rule over :func:`own_and_lower_orders` of ``data``
    picks a lower order than ``structure`` whose design, with its own set and the others
    that fit as well, is written; counts it in ``out`` (and whether it misses its limits
    on ``truth``)."""
    ident = identify(data, structures=own_and_lower_orders(structure))
    if ident.structure == structure:
        return False
    out['lower_order'] += 1
    made = design_for(ident.model, ident.noise_std_lpm, limits=limits,
                      alternatives=alternatives(ident),
                      ellipsoid=plant_ellipsoid(ident, level))
    if not made.check.passed:
        return False
    out['lower_written'] += 1
    out['lower_missed'] += not check_design(made.design, truth, noise, limits).passed
    return True


#: The grid of :func:`tuning_grid`: N1, Nu, N2, λ over the rules' (powers of 2), T roots
#: (a pair: T = (1 - t1 z^-1)^2).
GRID = {'n1': (1, 5), 'nu': (1, 2, 3), 'n2': (20, 30, 40, 60),
        'lambda_log2': tuple(range(-8, 12)),
        't': ((), (0.5,), (0.8,), (0.9,), (0.95,), (0.98,), (0.99,), (0.9, 0.9),
              (0.95, 0.95), (0.98, 0.98))}


def tuning_grid(k, seed=3, mix='issue', level=PLANT_SET_LEVEL, limits=CheckLimits()):
    """(tunings tried, the largest r* over the set's radius, its tuning) over :data:`GRID`
    for plant ``k`` (from 0) of ``seed``, identified in its own structure with an
    integrator known, each scored on the set with the record's cuts as the retuning scores
    it (:func:`check_allowed`): whether any tuning, not only those the retuning climbs to,
    meets the limits on its set (> 1). With no tuning of the grid stable on the identified model,
    (tried, -inf, None)."""
    plant, structure, _, data, _ = draw(seed, k, mix)
    structure = Structure(structure.na, structure.nb, structure.nk, structure.nc,
                          integrator=integrating(plant))
    ident = identify(data, structures=[structure])
    ellipsoid, rules, model = plant_ellipsoid(ident, level), DesignRules(), ident.model
    best, tried = (-math.inf, None), 0
    for n1, nu, n2, k2, roots in itertools.product(*GRID.values()):
        tuning = GpcTuning(n2=n2, nu=nu, lam=rules.lam(model, n2, nu, 2.0 ** k2),
                           delta=rules.delta, n1=n1, t=tuple(np.poly(roots)) if roots else (1.0,))
        design = GpcDesign(model, tuning)
        tried += 1
        if not np.max(np.abs(design.closed_loop_poles())) < 1.0:
            continue
        on_set, ellipsoid = check_allowed(design, ellipsoid, limits)
        ratio = on_set.radius / on_set.set_radius
        if ratio > best[0]:
            best = (ratio, tuning)
    return tried, best[0], best[1]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--plants', type=int, default=100)
    p.add_argument('--seed', type=int, default=3)
    p.add_argument('--level', type=float, default=PLANT_SET_LEVEL,
                   help=f'the plant set\'s confidence level (default {PLANT_SET_LEVEL:g})')
    p.add_argument('--mix', choices=sorted(MIXES), default='issue',
                   help='the plant mix (default issue 23\'s)')
    p.add_argument('--free-integrator', action='store_true',
                   help='identify the integrating plants with a free pole, not the root at '
                        'z = 1 known')
    p.add_argument('--lower-orders', action='store_true',
                   help='identify every plant over its own structure and the lower orders at '
                        'its delay (the identification\'s rule choosing), not in its own')
    p.add_argument('--tuning-grid', type=int, metavar='K',
                   help='plant K (from 0) in its own structure: the largest r* over the set\'s '
                        'radius over a grid of tunings (sprayer_sim.demos.plant_set_demo.GRID)')
    args = p.parse_args(argv)
    if args.tuning_grid is not None:
        tried, ratio, tuning = tuning_grid(args.tuning_grid, args.seed, args.mix, args.level)
        if tuning is None:
            p.exit(1, f'none of the {tried} tunings on the grid gives plant {args.tuning_grid} '
                      f'a stable loop (on its identified model): no r* to report\n')
        print(json.dumps({'plant': args.tuning_grid, 'tunings': tried, 'largest_ratio': ratio,
                          'tuning': {'n1': tuning.n1, 'n2': tuning.n2, 'nu': tuning.nu,
                                     'lambda': tuning.lam, 't': list(tuning.t)}}, indent=1))
        return 0
    print(json.dumps(sweep(args.plants, args.seed, level=args.level,
                           known_integrator=not args.free_integrator, mix=args.mix,
                           lower_orders=args.lower_orders),
                     indent=1, ensure_ascii=False))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
