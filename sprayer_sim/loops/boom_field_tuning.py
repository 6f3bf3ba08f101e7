"""PSO tuning of the full-boom controller on field crossings, ROS-free: the cost is the
field's score, not a linear model's step responses.

The coupled PSO (:mod:`sprayer_control.boom.coupled_tuning`) tunes on the linear model's
steps; its five-sensor tuning scored worse on the undulating course than gains set by
hand (docs/boom-field-courses.md). Here a gain set's cost (:class:`FieldCost`) is what
``sprayer-boom-field`` scores: the mean RMSD of the nozzles' heights
(:func:`~sprayer_sim.loops.boom_scores.boom_scores`) over a few crossings of a course
(:func:`~sprayer_sim.loops.boom_field.run_crossing`, the hydraulics' limits on, the
sensors' noise), plus :data:`CONTACT_PENALTY_M` for each crossing where a nozzle or a
wing tip reaches the ground. A gain set is only run when the coupled linear model
(:class:`~sprayer_control.boom.coupled_tuning.CoupledBoomModel` of the controller's
measurement: the layout's sensors, its ground fit and the fit's end share, the lift's ground
filter; the slow bands at their full gain, as beyond them) is stable with every
outer gain as set and times :data:`GAIN_MARGIN`; else its cost is inf. Without it the swarm
finds gains whose roll loop is unstable beyond its slow band: a crossing short enough
keeps the roll within the band and scores well, and a longer one (the terraces at
8 km/h) diverges. The crossings (the vehicle's motion and the ground under the
boom) are computed once and shared by every particle; the flow loop and the dose are left
out (the RMSD does not depend on them).

The swarm is seed 001's (:func:`~sprayer_control.boom.tuning.swarm`, as the coupled PSO
runs it) over :data:`~sprayer_control.boom.coupled_tuning.TUNED` (the shared outer kp, ki,
kd, ``roll_gain_scale``, ``wing_gain_scale``), within :data:`FIELD_LOWER` /
:data:`FIELD_UPPER`; particle 0 of the first swarm is the start, so the result is never
worse than the start on the tuning's own crossings. Tune on crossings (seeds, course) the
comparison does not use, and score the result on others.
"""

from dataclasses import dataclass, field
import math
import time

import numpy as np

from sprayer_control.boom.coupled_tuning import (CoupledBoomModel, CoupledEvaluator,
                                                 default_start, TUNED)
from sprayer_control.boom.full_controller import FULL_BOOM_PARAMS
from sprayer_control.boom.layouts import LAYOUT_ROLL_SETTINGS, layout_settings
from sprayer_control.common.params import merged
from sprayer_control.boom.model import BoomHydraulics
from sprayer_control.boom.tuning import PsoSettings, swarm
from sprayer_sim.loops.boom_field import (Crossing, default_duration_s, field_surface,
                                          make_boom, run_crossing, SENSOR_NOISE_M,
                                          TUNING_STARTS)

#: The field tuning's bounds of :data:`~sprayer_control.boom.coupled_tuning.TUNED`: seed
#: 001's for ki and kd, kp to 1 (with the seed's 2, 128 of the 160 gain sets of the
#: documented run are unstable on the linear model and the swarm of 16 barely moves:
#: docs/boom-field-tuning.md), the roll's scale as the coupled PSO's but up to twice its
#: default (0.05), the wings' to 4 (five sensors: their hand-set 2.5 lies outside the
#: coupled PSO's 0.3-1.5).
FIELD_LOWER = (0.0, 0.0, 0.0, 0.001, 0.3)
FIELD_UPPER = (1.0, 3.0, 0.3, 0.1, 4.0)
#: The linear closed loop must stay stable with every outer gain times this (6 dB).
GAIN_MARGIN = 2.0
#: The controller's parameters the linear model's measurement depends on
#: (CoupledBoomModel.from_config).
MODEL_PARAMS = ('ground_fit', 'width_fit_end_share', 'lift_ground_filter_s')
#: Added to the cost for each crossing with a ground contact [m of RMSD].
CONTACT_PENALTY_M = 1.0
#: The swarm's default size: 12 particles, 8 iterations (96 gain sets; at two crossings
#: of about 0.8 s each, a few minutes).
FIELD_PSO = PsoSettings(particles=12, iterations=8)


@dataclass
class FieldCost:
    """The field cost of a gain set: the mean RMSD [m] over the crossings of each of
    ``terrains`` at ``speeds_kmh`` for each of ``seeds`` (the course's seed and the
    sensors'), plus
    :data:`CONTACT_PENALTY_M` per crossing with a ground contact; the full controller on
    ``layout`` (its :data:`~sprayer_sim.loops.boom_field.SENSOR_LAYOUTS` settings, the gain
    set over them), ``roll_sensing``, the target ``target_m``, the hydraulics' flows times
    ``flow_scale``, ``duration_s`` per crossing (None: the course's length at the speed);
    ``gain_margin`` the factor on every outer gain the linear model must be stable at as
    well (1: stability only); ``relative``: each crossing's RMSD divided by ``per_wing``'s
    on the same crossing (:meth:`baseline`), so every course weighs alike (on the
    terraces' RMSD, twice the random field's, the absolute mean trades the random field
    away) and the cost reads as the fraction of today's loop's RMSD. ``evaluations``
    counts the gain sets scored, ``unstable`` those refused by the model. ``settings``:
    the full controller's settings over the layout's, under the gain set (e.g. those of a
    ``--controller-params`` YAML)."""

    terrains: tuple = ('undulating',)
    speeds_kmh: tuple = (15.0, 26.0)
    seeds: tuple = (10,)
    target_m: float = 0.7
    layout: str = 'five'
    roll_sensing: str = 'heights'
    flow_scale: float = 1.0
    duration_s: float = None
    sensor_noise_m: float = SENSOR_NOISE_M
    gain_margin: float = GAIN_MARGIN
    relative: bool = False
    settings: dict = None
    evaluations: int = 0
    unstable: int = 0
    _crossings: list = field(default=None, repr=False)
    _model: object = field(default=None, repr=False)
    _baseline: list = field(default=None, repr=False)

    def linear_stable(self, params):
        """Whether the coupled linear model's closed loop is stable under ``params`` (over
        the layout's settings) with its outer gains as set and times ``gain_margin``."""
        # The settings the crossings' controller runs (run_crossing): the layout's with its
        # roll sensing's, these, the gain set, on the layout's sensors.
        layout = layout_settings(self.layout, self.roll_sensing)
        c = dict(layout, **(self.settings or {}))
        c.update(params, sensor_y_m=layout['sensor_y_m'])
        c = merged(FULL_BOOM_PARAMS, c)
        # The model of what the controller measures: its sensors, ground fit, the fit's
        # end share and the lift's ground filter, built once for each.
        key = tuple(c[n] for n in MODEL_PARAMS)
        if self._model is None or self._model[0] != key:
            self._model = (key, CoupledEvaluator(CoupledBoomModel.from_config(c),
                                                 n_points=2))
        for f in sorted({1.0, float(self.gain_margin)}):
            a, _, _ = self._model[1].closed_loop(
                c['kp'] * f, c['ki'] * f, c['kd'] * f, c['roll_gain_scale'],
                c['wing_gain_scale'], c['tf_s'])
            if not np.linalg.eigvals(a[0]).real.max() < 0.0:
                return False
        return True

    def crossings(self):
        """[(terrain, surface, speed, seed, duration, Crossing)], computed once."""
        if self._crossings is None:
            self._crossings = []
            for terrain in self.terrains:
                for v in self.speeds_kmh:
                    d = self.duration_s or default_duration_s(terrain, v)
                    for seed in self.seeds:
                        surface = field_surface(terrain, seed)
                        boom = make_boom(seed, self.target_m, layout=self.layout)
                        self._crossings.append((terrain, surface, float(v), int(seed), d,
                                                Crossing(surface, v, d, boom)))
        return self._crossings

    def _run_all(self, controller, **kwargs):
        """The crossings' FieldRuns (without the dose) under ``controller``; ``kwargs`` go to
        :func:`run_crossing`."""
        limits = BoomHydraulics().flows_scaled(self.flow_scale)
        return [run_crossing(surface, v, controller, d, seed, self.target_m, crossing=crossing,
                             terrain=terrain, limits=limits, layout=self.layout,
                             sensor_noise_m=self.sensor_noise_m, dose=False, **kwargs)
                for terrain, surface, v, seed, d, crossing in self.crossings()]

    def runs(self, params):
        """The crossings' FieldRuns (without the dose) under the gain set ``params``
        ({name: value} of TUNED, or any FULL_BOOM_PARAMS over the layout's)."""
        return self._run_all('full', roll_sensing=self.roll_sensing,
                             controller_config=dict(self.settings or {}, **params))

    def baseline(self):
        """Each crossing's RMSD under ``per_wing`` [m] (the cost's divisors with
        ``relative``), computed once."""
        if self._baseline is None:
            self._baseline = [r.scores.rmsd_m for r in self._run_all('per_wing')]
        return self._baseline

    def __call__(self, params):
        """The cost [m] of ``params`` (inf where the controller refuses them or a height
        is not finite)."""
        self.evaluations += 1
        if not self.linear_stable(params):
            self.unstable += 1
            return math.inf
        try:
            runs = self.runs(params)
        except (ValueError, FloatingPointError):
            return math.inf
        cost = 0.0
        scales = self.baseline() if self.relative else [1.0] * len(runs)
        for r, scale in zip(runs, scales):
            s = r.scores
            if not math.isfinite(s.rmsd_m):
                return math.inf
            cost += s.rmsd_m / scale + CONTACT_PENALTY_M * (s.ground_contacts > 0)
        return cost / len(runs)


@dataclass
class FieldTuningResult:
    """Outcome of :func:`tune_field`: ``params`` (the best, {name: value} of TUNED),
    ``cost`` and ``start_cost`` [m], ``start``, ``history`` (the best cost after each
    iteration), ``evaluations`` (gain sets scored), ``unstable`` (those the linear model
    refused), ``wall_s``."""

    params: dict
    cost: float
    start: dict
    start_cost: float
    history: list
    evaluations: int
    unstable: int
    wall_s: float


def layout_start(layout='five', roll_sensing='heights'):
    """The gains a layout's tuning starts from, {name: value} of TUNED: the controller's
    defaults under the layout's :data:`~sprayer_sim.loops.boom_field.TUNING_STARTS` (the
    hand-set ones, not a previous tuning's: the command reproduces) and its roll sensing's
    :data:`~sprayer_control.boom.layouts.LAYOUT_ROLL_SETTINGS` (three sensors on the
    heights: the roll off, 1e-4, as the crossings run it)."""
    start = default_start()
    roll = LAYOUT_ROLL_SETTINGS.get((layout, roll_sensing), {})
    for settings in (TUNING_STARTS[layout], roll):
        start.update({k: float(v) for k, v in settings.items() if k in TUNED})
    return start


def tune_field(cost, settings=FIELD_PSO, seed=0, start=None, lower=FIELD_LOWER,
               upper=FIELD_UPPER, progress=None):
    """Minimise ``cost`` (a :class:`FieldCost`) over TUNED by seed 001's swarm of
    ``settings`` (a PsoSettings: particles, iterations, c1, c2, inertia; its bounds are not
    used), within ``lower`` / ``upper`` (``lower`` widened to hold the layout's start,
    :func:`layout_start`: the three-sensor roll's 1e-4 lies below FIELD_LOWER's 0.001),
    from ``start`` (default the layout's start; particle 0 of the first swarm);
    velocities clamped to each coordinate's range. Reproducible for a ``seed``.
    ``progress``: optional ``(iteration, best cost)`` callback."""
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    if lo.shape != (len(TUNED),) or hi.shape != lo.shape or np.any(lo >= hi) or \
            np.any(lo < 0):
        raise ValueError(f'bounds must be {len(TUNED)} values ({", ".join(TUNED)}) with '
                         f'0 <= lower < upper, got {lower}, {upper}')
    own = layout_start(cost.layout, cost.roll_sensing)
    lo = np.minimum(lo, [own[n] for n in TUNED])
    start = dict(own, **(start or {}))
    x0 = np.array([start[n] for n in TUNED], float)
    if np.any(x0 < lo) or np.any(x0 > hi):
        raise ValueError(f'the start {start} lies outside the bounds {lower}, {upper}')
    if not cost.linear_stable(start):
        raise ValueError(f'the start {start} is not stable on the linear model with a gain '
                         f'margin of {cost.gain_margin:g}')
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    n = settings.particles
    x = lo + (hi - lo) * rng.random((n, len(TUNED)))
    x[0] = x0
    v_max = hi - lo
    v = (2.0 * rng.random((n, len(TUNED))) - 1.0) * v_max
    costs = {}

    def batch(xs):
        out = []
        for row in xs:
            key = tuple(float(a) for a in row)
            if key not in costs:
                costs[key] = cost(dict(zip(TUNED, key)))
            out.append(costs[key])
        return np.array(out)

    best, best_cost, history = swarm(batch, x, v, lo, hi, v_max, settings, rng, progress)
    start_cost = costs[tuple(float(a) for a in x0)]
    return FieldTuningResult({k: float(b) for k, b in zip(TUNED, best)}, float(best_cost),
                             {k: float(a) for k, a in zip(TUNED, x0)}, float(start_cost),
                             history, cost.evaluations, cost.unstable,
                             time.perf_counter() - t0)
