"""Figure 3: boom PSO tuning with seed 001's protocol, against a per-particle evaluation.

``tune(criterion)`` with the seed's settings (300 particles x 50 iterations, unit step on
``linspace(0, 10, 10000)``) evaluates the whole swarm per iteration as one batch
(:class:`~sprayer_control.boom.analysis.CascadeEvaluator`). The peer evaluates particles
one at a time the textbook way, through python-control: ``Hmf = feedback(Cb H, 1)`` with
``H = feedback(Kph Gh, 1) Gb``, ``step_response(Hmf, t)`` and the same figures
(:func:`~sprayer_control.boom.analysis.figures_from_step`) on that response. It is timed on
a sample of particles drawn like the seed's initial swarm and extrapolated to the
15 000 evaluations of one tuning; the costs of both paths are compared on the sample.
"""

import time

import numpy as np

from bench.report import Goal, ratio, table
from sprayer_control.boom.analysis import CascadeEvaluator, CRITERIA, figures_from_step
from sprayer_control.boom.model import FLEX_BOOM, SEED_KPH, SEED_REDUCED_HYDRAULICS
from sprayer_control.boom.tuning import PsoSettings, tune

SAMPLE = 20
GOAL_S = 3.0
GOAL_RATIO = 50.0


def per_particle(kp, ki, kd, tf, t):
    """One particle through python-control: the unit-step response of the closed loop on
    the grid ``t`` and its :class:`StepFigures`."""
    import control
    s = control.tf('s')
    h = control.feedback(SEED_KPH * control.tf(*SEED_REDUCED_HYDRAULICS), 1) * \
        control.tf(*FLEX_BOOM)
    cb = kp + ki / s + kd * s / (tf * s + 1)
    hmf = control.feedback(cb * h, 1)
    y = control.step_response(hmf, T=t).outputs
    stable = bool(np.all(np.real(control.poles(hmf)) < 0.0))
    return figures_from_step(t, np.atleast_2d(np.asarray(y, float)).copy(), np.array([stable]))


def _timed_tune(criterion, settings, seed):
    t0 = time.perf_counter()
    tune(criterion, settings, seed=seed)
    return time.perf_counter() - t0


def single_thread_walls(criteria, seed=0):
    """{criterion: wall [s]} of warm tunings in a child process with one BLAS thread
    (``OPENBLAS_NUM_THREADS=1``): numpy uses both cores by default."""
    import json
    import os
    import subprocess
    import sys
    code = ('import json, sys, time\n'
            'from sprayer_control.boom.tuning import tune\n'
            f'criteria = {list(criteria)!r}\n'
            f'tune(criteria[0], seed={seed})\n'
            'out = {}\n'
            'for c in criteria:\n'
            '    t0 = time.perf_counter()\n'
            f'    tune(c, seed={seed})\n'
            '    out[c] = time.perf_counter() - t0\n'
            'print(json.dumps(out))\n')
    env = dict(os.environ, OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1')
    proc = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                          text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run(sample=SAMPLE, criteria=CRITERIA, log=print, seed=0):
    """Measure figure 3; return ``(text, goals, data)``."""
    settings = PsoSettings()
    evals = settings.particles * settings.iterations
    walls = {}
    for c in criteria:
        t0 = time.perf_counter()
        result = tune(c, settings, seed=seed)
        walls[c] = (time.perf_counter() - t0, result)
    # The first tuning of a process also pays for first use (BLAS threads, page faults of
    # the work buffers): time the first criterion again, warm, and report the cold run apart.
    first = criteria[0]
    cold = (first, walls[first][0])
    walls[first] = (_timed_tune(first, settings, seed), walls[first][1])
    single = single_thread_walls(criteria, seed)
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(settings.lower), np.asarray(settings.upper)
    x = lo + (hi - lo) * rng.random((sample, 3))
    ev = CascadeEvaluator()
    t = ev.t
    per_particle(*x[0], settings.tf, t)                   # imports and caches, not timed
    t0 = time.perf_counter()
    peer_figs = [per_particle(*p, settings.tf, t) for p in x]
    peer_each = (time.perf_counter() - t0) / sample
    batch = ev.figures(x[:, 0], x[:, 1], x[:, 2], settings.tf)
    diff = 0.0
    for i, f in enumerate(peer_figs):
        for c in CRITERIA:
            a, b = float(getattr(f, c.upper())[0]), float(getattr(batch, c.upper())[i])
            if np.isfinite(a) and np.isfinite(b):
                diff = max(diff, abs(a - b) / max(abs(b), 1e-12))
    peer_total = peer_each * evals
    rows = []
    data = {'per_particle_s': peer_each, 'cost_rel_diff': diff, 'criteria': {},
            'cold_first_run': {'criterion': cold[0], 'wall_s': cold[1]}}
    for c, (wall, result) in walls.items():
        data['criteria'][c] = {'wall_s': wall, 'cost': result.cost, 'gains': result.gains,
                               'wall_one_blas_thread_s': single[c]}
        rows.append((c.upper(), wall, single[c], result.cost, peer_total,
                     ratio(peer_total, wall)))
    text = '\n'.join([
        f'3. Boom PSO tuning, seed 001 protocol ({settings.particles} particles x '
        f'{settings.iterations} iterations = {evals} closed loops, t in [0, 10] s at '
        f'{t.size} points), wall time of tune() per criterion; peer: python-control '
        f'feedback + step_response one particle at a time, {peer_each * 1e3:.1f} ms per '
        f'particle over {sample} particles, extrapolated to {evals}. Costs of the two '
        f'paths on the sample agree to {diff:.1e} (relative). The first tuning in the '
        f'process ({cold[0].upper()}, cold) took {cold[1]:.2f} s; the table has it run again, '
        'warm; "1 BLAS thread": the same in a child process with OPENBLAS_NUM_THREADS=1.',
        table([['criterion', 'PSO wall', '1 BLAS thread', 'best cost', 'per-particle path',
                'speed-up'],
               ['', 's', 's', '', 's (extrapolated)', 'x']], rows, digits=[0, 2, 2, 5, 0, 0]),
    ])
    worst = max(w for w, _ in walls.values())
    goals = [Goal('3 PSO wall time per criterion (slowest)', worst, GOAL_S, 's'),
             Goal('3 PSO speed-up vs per-particle path (least)',
                  min(ratio(peer_total, w) for w, _ in walls.values()), GOAL_RATIO, 'x',
                  kind='at_least')]
    log(text)
    return text, goals, data


if __name__ == '__main__':
    run()
