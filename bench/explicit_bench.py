"""Figure 2: one step of the explicit PSF laws with anti-windup, against the exact QP step.

Each law runs seed 000's scenario in closed loop with the flow plant (ROS-free); what is
timed is ``GpcController.step(r, y)``, the whole control step of the law: the memories of
measured y, applied and computed Δu and output-modified y pushed (every memory is kept for
a bumpless switch), the law ``Δu = K x`` (two dot products), the clipping and the result
records. The peer is the same step with the exact QP (the package's default solver), in the
same run, the runs interleaved. The seed's own figure (MATLAB, seed 002 Table 4.2) is 21 µs
mean for PSF + anti-windup.

To show what limits the step, its parts (the law's two dot products, the memory pushes,
the clipping, the result records) are timed alone in tight loops next to the whole step.
"""

import gc
import time

import numpy as np

from bench.report import Goal, ratio, stats_us, table
from sprayer_control.flow.controller import FlowController
from sprayer_sim.plants.flow import flow_rig_from_config
from sprayer_sim.scenarios.schedule import SEED_FLOW_DURATION_S, SEED_FLOW_SETPOINT_LPM, to_ns

#: (label, solver) of the laws timed; the first is the peer.
LAWS = (('exact QP (peer)', 'exact'), ('PSF + Sat (Alg 3)', 'psf_sat'),
        ('PSF + Incremental (Alg 4)', 'psf_incremental'),
        ('PSF + Output mod (Alg 5)', 'psf_output_mod'))
ROUNDS = 10
GOAL_US = 5.0
SEED_MATLAB_US = 21.0


def time_scenario(solver):
    """Wall times [s] of ``GpcController.step`` over one run of the seed scenario."""
    ctrl = FlowController({'solver': solver})
    gpc = ctrl.gpc
    plant, meter = flow_rig_from_config()
    ts_ns = to_ns(plant.sample_time_s)
    n = int(to_ns(SEED_FLOW_DURATION_S) // ts_ns)
    times = np.empty(n - 1)
    duty, last = 0.0, None
    clock = time.perf_counter_ns
    for k in range(1, n + 1):
        meas = meter.measure(plant.step(duty)).flow_lpm
        if last is not None:
            r = SEED_FLOW_SETPOINT_LPM.value_at(k * ts_ns)
            t0 = clock()
            res = gpc.step(r, last)
            times[k - 2] = clock() - t0
            duty = res.u
        last = meas
    return times * 1e-9


def breakdown(number=20000, repeat=5):
    """[(part, µs per call)] of a psf_sat step, each part timed alone in a tight loop
    (``timeit``: best of ``repeat`` loops of ``number`` calls, on a controller that has
    run 200 steps), so that the parts can be compared with the whole step timed the same
    way."""
    import timeit
    from sprayer_control.flow.gpc import StepResult
    from sprayer_control.flow.solvers import QpResult
    ctrl = FlowController({'solver': 'psf_sat'})
    gpc = ctrl.gpc
    for _ in range(200):
        gpc.step(15.0, 14.0)
    t, b = gpc._t_seq, gpc.bounds
    env = {'gpc': gpc, 'k_du': gpc._k_du, 'k_y': gpc._k_y, 'k_r': gpc._k_r, 'du_h': gpc._du,
           'y_h': gpc._y, 't': t, 'b': b, 'np': np, 'QpResult': QpResult,
           'StepResult': StepResult}
    parts = (
        ('whole step: GpcController.step', 'gpc.step(15.0, 14.0)'),
        ('the law: 2 dot products on the memories',
         '(du_h.dot_filt(k_du) + y_h.dot_filt(k_y)) + k_r * 15.0'),
        ('4 memory pushes', 'y_h.push(1.0, t); y_h.push(1.0, t); du_h.push(0.0, t); '
         'du_h.push(0.0, t)'),
        ('clip, violation, on_bound', 'b.clip(1.0, 2.0); b.violation(1.0, 2.0); b.on_bound(2.0)'),
        ('result records (QpResult, StepResult)',
         'StepResult(1.0, 0.0, 1.0, 1.0, QpResult(np.array([0.0]), 0, "explicit", 0.0), '
         'False)'),
    )
    out = []
    for label, stmt in parts:
        best = min(timeit.repeat(stmt, globals=env, number=number, repeat=repeat))
        out.append((label, best / number))
    return out


def run(rounds=ROUNDS, log=print):
    """Measure figure 2; return ``(text, goals, data)``."""
    times = {label: [] for label, _ in LAWS}
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for _ in range(rounds):
            for label, solver in LAWS:
                times[label].append(time_scenario(solver))
        parts = breakdown()
    finally:
        if gc_was:
            gc.enable()
    peer = stats_us(np.concatenate(times[LAWS[0][0]]))
    rows, data = [], {}
    for label, _ in LAWS:
        s = stats_us(np.concatenate(times[label]))
        spread = [stats_us(t)['p50'] for t in times[label]]
        data[label] = dict(s, round_p50_min=min(spread), round_p50_max=max(spread))
        rows.append((label, s['n'], s['p50'], s['p99'], s['max'], min(spread), max(spread),
                     ratio(peer['p50'], s['p50']), ratio(SEED_MATLAB_US, s['p50'])))
    data['breakdown_us'] = {label: t * 1e6 for label, t in parts}
    head = [['law', 'steps', 'p50', 'p99', 'max', 'round p50', '', 'exact / this',
             f'seed {SEED_MATLAB_US:g} us / this'],
            ['', '', 'us', 'us', 'us', 'min', 'max', 'p50 x', 'p50 x']]
    text = '\n'.join([
        f'2. Explicit law per step: GpcController.step(r, y) on seed 000\'s scenario in closed '
        f'loop, {rounds} runs per law, interleaved, GC off; peer: the same step with the '
        'exact QP; seed 002 (MATLAB): 21 us mean.',
        table(head, rows, digits=[0, 0, 2, 1, 0, 2, 2, 2, 2]),
        'Where a PSF + Sat step goes (each part alone, timeit best of 5 x 20000 calls):',
        table(['part', 'us'], [(label, t * 1e6) for label, t in parts], digits=[0, 2]),
    ])
    slowest = max((data[label]['p50'], label) for label, s in LAWS[1:])
    goals = [Goal('2 explicit law step p50 (slowest law)', slowest[0], GOAL_US, 'us',
                  note=slowest[1])]
    log(text)
    return text, goals, data


if __name__ == '__main__':
    run()
