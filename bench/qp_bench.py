"""Figure 1: the constrained GPC step's QP, the package's solvers against maintained peers.

The problems are the QPs of seed 000's design (N2 = 20, Nu = 3, |Dv| <= 100 %), recorded
as ``(a, u(k-1))`` pairs: every QP of the seed scenario, a random closed-loop run (random
setpoint steps, flowmeter noise) and uniformly random states. Every solver gets the same
problem in the same form: the box QP in ``v = M_E Δu`` the package's exact solver poses
(``min ½ vᵀ Hv v + fᵀ v``, ``u_min - u(k-1) <= v_i <= u_max - u(k-1)``).

What each timing includes (one call, ``time.perf_counter_ns`` around it):

* package solvers: ``solver.solve(a, u_prev)`` as the controller calls it: forming the QP
  from ``a`` and ``u(k-1)``, the feasibility test of the unconstrained optimum (which
  skips DAQP when it holds), the solve, the violation report and the result record;
* peers: the same inputs ``(a, u(k-1))``: forming ``f`` and the bounds (two or three small
  numpy operations), then the solver's Python call, with the ``update`` of a solver object
  set up once where the solver has one (OSQP, ProxQP); converting their ``v`` back to Δu
  is outside the timer. OSQP runs at 1e-9 tolerances with polishing, ProxQP at 1e-11
  (at 1e-9 it misses one problem by 5e-6).

The peers are in ``requirements-bench.txt`` only, never runtime dependencies (quadprog is
GPL).
"""

from contextlib import contextmanager
import gc
import os
import time
import timeit

import numpy as np

from bench.report import fmt, Goal, ratio, stats_us, table
from sprayer_control.flow.controller import FlowController
from sprayer_control.flow.solvers import make_solver
from sprayer_sim.loops.flow_loop import simulate_flow_loop
from sprayer_sim.plants.flow import flow_rig_from_config
from sprayer_sim.scenarios.schedule import SEED_FLOW_DURATION_S, SEED_FLOW_SETPOINT_LPM, Schedule

#: Problems recorded: the seed scenario's, then a random run's, then random states.
N_PROBLEMS = 2000
#: Timing rounds; each problem's time is its median over the rounds.
ROUNDS = 5
#: The accuracy goal on Δu [% duty].
TOLERANCE = 1e-6


class _Recorder:
    """Stands in for a QP solver and records every ``(a, u_prev)`` it is asked."""

    def __init__(self, inner, sink):
        self.inner, self.sink = inner, sink
        self.S, self.bounds, self.explicit, self.name = inner.S, inner.bounds, False, inner.name

    def solve(self, a, u_prev):
        self.sink.append((np.array(a, dtype=float), float(u_prev)))
        return self.inner.solve(a, u_prev)


def _record_run(setpoints, duration_s, plant=None):
    ctrl = FlowController()
    sink = []
    ctrl.gpc.solver = _Recorder(ctrl.gpc.solver, sink)
    simulate_flow_loop(ctrl, *flow_rig_from_config(plant), setpoints, duration_s)
    return ctrl, sink


def record_problems(n=N_PROBLEMS, seed=0):
    """``(design, bounds, a (n, Nu), u_prev (n,), source (n,) str)``.

    About 10 % of the problems come from the seed scenario (all of its QPs), 45 % from a
    closed-loop run with a random setpoint every 3-9 s in 5-60 l/min and 0.5 l/min of
    flowmeter noise, the rest are random states: u(k-1) uniform in the bounds, the past
    flows around a random level in 0-60 l/min, random past moves, a random setpoint.
    """
    rng = np.random.default_rng(seed)
    ctrl, seed_qps = _record_run(SEED_FLOW_SETPOINT_LPM, SEED_FLOW_DURATION_S)
    design, bounds = ctrl.parts.design, ctrl.parts.bounds
    n_run = (n - len(seed_qps)) // 2
    t, events = 0.0, []
    while len(events) < n_run:               # enough steps for the run (Ts = 0.3 s)
        events.append((t, float(rng.uniform(5.0, 60.0))))
        t += float(rng.uniform(3.0, 9.0))
    ts = design.model.sample_time_s
    _, run_qps = _record_run(Schedule(tuple(events)), (n_run + 1) * ts,
                             {'flowmeter_noise_std_lpm': 0.5, 'flowmeter_seed': seed + 1})
    problems = seed_qps + run_qps[:n_run]
    source = ['seed scenario'] * len(seed_qps) + ['random run'] * n_run
    while len(problems) < n:
        u = float(rng.uniform(bounds.u_min, bounds.u_max))
        level = rng.uniform(0.0, 60.0)
        a = design.a_vector(rng.normal(0.0, 10.0, design.n_du),
                            level + rng.normal(0.0, 2.0, design.n_y), rng.uniform(5.0, 60.0))
        problems.append((a, u))
        source.append('random state')
    a = np.array([p[0] for p in problems[:n]])
    u = np.array([p[1] for p in problems[:n]])
    return design, bounds, a, u, np.array(source[:n])


class BoxQp:
    """The box QP in v of the package's exact solver, for the peers: ``H`` (Hv) and ``D``
    (Δu = D v); per problem ``f = Dᵀ a`` and ``u_min - u(k-1) <= v_i <= u_max - u(k-1)``."""

    def __init__(self, S, bounds):
        nu = S.shape[0]
        self.nu = nu
        self.D = np.eye(nu) - np.eye(nu, k=-1)
        self.H = np.ascontiguousarray(self.D.T @ S @ self.D)
        self.bounds = bounds


def peers(box):
    """{name: (call, to_v)}: ``call(a, u_prev)`` forms the peer's arrays from the problem
    and solves it (what is timed), ``to_v(result)`` gives v. Solvers not installed are
    left out."""
    out = {}
    nu, H, D = box.nu, box.H, box.D
    u_min, u_max = box.bounds.u_min, box.bounds.u_max
    try:
        import daqp
        no_rows = np.zeros((0, nu))

        def daqp_call(a, u_prev):
            return daqp.solve(H, D.T @ a, no_rows, np.full(nu, u_max - u_prev),
                              np.full(nu, u_min - u_prev), np.zeros(nu, dtype=np.intc))

        out['daqp.solve'] = (daqp_call, lambda r: np.asarray(r[0]))
    except ImportError:
        pass
    try:
        import quadprog
        c = np.hstack([np.eye(nu), -np.eye(nu)])

        def quadprog_call(a, u_prev):
            b = np.concatenate([np.full(nu, u_min - u_prev), np.full(nu, u_prev - u_max)])
            return quadprog.solve_qp(H, -(D.T @ a), c, b, 0)

        out['quadprog'] = (quadprog_call, lambda r: np.asarray(r[0]))
    except ImportError:
        pass
    try:
        import osqp
        from scipy import sparse
        solver = osqp.OSQP()
        solver.setup(sparse.csc_matrix(np.triu(H)), np.zeros(nu),
                     sparse.identity(nu, format='csc'), np.full(nu, -1.0), np.full(nu, 1.0),
                     verbose=False, eps_abs=1e-9, eps_rel=1e-9, polishing=True,
                     max_iter=100000)

        def osqp_call(a, u_prev):
            solver.update(q=D.T @ a, l=np.full(nu, u_min - u_prev), u=np.full(nu, u_max - u_prev))
            return solver.solve(raise_error=False)

        out['osqp'] = (osqp_call, lambda r: np.asarray(r.x))
    except ImportError:
        pass
    try:
        import proxsuite
        qp = proxsuite.proxqp.dense.QP(nu, 0, 0, True)
        qp.settings.eps_abs = 1e-11
        qp.settings.eps_rel = 0.0
        qp.settings.verbose = False
        qp.init(H, np.zeros(nu), None, None, None, None, None, np.full(nu, -1.0),
                np.full(nu, 1.0))

        def prox_call(a, u_prev):
            qp.update(g=D.T @ a, l_box=np.full(nu, u_min - u_prev),
                      u_box=np.full(nu, u_max - u_prev))
            qp.solve()
            return qp.results.x.copy()        # the results object is reused by every solve

        out['proxsuite'] = (prox_call, np.asarray)
    except ImportError:
        pass
    return out


@contextmanager
def _quiet_stdout():
    """Silence C-level prints on fd 1 (OSQP's polishing messages) while timing."""
    import sys
    sys.stdout.flush()
    saved = os.dup(1)
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(null)
        os.close(saved)


def _time_calls(call, args):
    """Wall time [s] of ``call(*arg)`` for each arg, and the results."""
    out = np.empty(len(args))
    results = [None] * len(args)
    clock = time.perf_counter_ns
    for i, arg in enumerate(args):
        t0 = clock()
        results[i] = call(*arg)
        out[i] = clock() - t0
    return out * 1e-9, results


def exact_breakdown(design, bounds, a, u_prev, number=20000, repeat=5):
    """Where an ``ExactQp.solve`` on an active problem goes: each part timed alone [s]."""
    from sprayer_control.flow.solvers import QpResult
    exact = make_solver('exact', design.S, bounds)
    du_free = exact._neg_s_inv @ a
    exact.solve(a, u_prev)                   # leaves the workspace set for this problem
    v = np.asarray(exact._model.solve()[0])
    env = {'q': exact, 'a': a, 'u': u_prev, 'np': np, 'du': du_free.tolist(), 'v': v,
           'QpResult': QpResult, 'nu': exact.nu, 'lim': exact._limits}
    parts = (
        ('whole call, after an unconstrained step', 'q._was_active = False; q.solve(a, u)'),
        ('whole call, after a constrained step', 'q._was_active = True; q.solve(a, u)'),
        ('  unconstrained optimum -S^-1 a', 'q._neg_s_inv @ a'),
        ('  its bound violation', 'q._violation(du, u)'),
        ('  forming f and the bounds on v',
         'q._hi[:nu] = lim[1] - u; q._lo[:nu] = lim[0] - u; np.dot(q._dt, a, out=q._f)'),
        ('  DAQP workspace update', 'q._model.update(f=q._f, bupper=q._hi, blower=q._lo)'),
        ('  DAQP solve', 'q._model.solve()'),
        ('  du = D v, its violation, QpResult',
         'QpResult(*q._moves(v, u), 2, "optimal")'),
    )
    return [(label, min(timeit.repeat(stmt, globals=env, number=number, repeat=repeat)) /
             number) for label, stmt in parts]


def run(n=N_PROBLEMS, rounds=ROUNDS, seed=0, log=print):
    """Measure figure 1; return ``(text, goals, data)``."""
    design, bounds, a, u, source = record_problems(n, seed)
    box = BoxQp(design.S, bounds)
    exact = make_solver('exact', design.S, bounds)
    package = {
        'exact (package default)': exact,
        'PGS (e0 0.1, 300 it)': make_solver('pgs', design.S, bounds),
        'GPAD a=1 (e0 0.1, 300 it)': make_solver('gpad', design.S, bounds),
    }
    ref = np.array([exact.solve(a[i], u[i]).du for i in range(n)])
    ref_u = np.array([bounds.clip(u[i], u[i] + ref[i, 0]) for i in range(n)])
    # Active: the unconstrained optimum is infeasible, so a bound holds at the optimum.
    active = np.array([exact.violation(-exact.S_inv @ a[i], u[i]) > 0.0 for i in range(n)])
    peer_defs = peers(box)
    args = [(a[i], u[i]) for i in range(n)]
    calls = {}
    for name, solver in package.items():
        calls[name] = (solver.solve, lambda r: r.du, True)
    for name, (call, to_v) in peer_defs.items():
        calls[name] = (call, lambda r, to_v=to_v: box.D @ to_v(r), False)
    times = {name: [] for name in calls}
    results = {}
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for k in range(rounds):
            order = list(calls) if k % 2 == 0 else list(reversed(list(calls)))
            for name in order:
                fn, _, is_pkg = calls[name]
                with _quiet_stdout():
                    t, res = _time_calls(fn, args)
                times[name].append(t)
                results[name] = res
    finally:
        if gc_was:
            gc.enable()
    rows, data = [], {'problems': n, 'active': int(active.sum()), 'solvers': {}}
    ref_p50 = None
    for name, (_, to_du, is_pkg) in calls.items():
        per_problem = np.median(np.array(times[name]), axis=0)
        s, s_act = stats_us(per_problem), stats_us(per_problem[active])
        du = np.array([to_du(r) for r in results[name]])
        err = float(np.max(np.abs(du - ref)))
        err_first = float(np.max(np.abs(du[:, 0] - ref[:, 0])))
        applied = np.array([bounds.clip(u[i], u[i] + du[i, 0]) for i in range(n)])
        err_u = float(np.max(np.abs(applied - ref_u)))
        if ref_p50 is None:
            ref_p50 = s['p50']
        data['solvers'][name] = {'all': s, 'active': s_act, 'max_du_diff': err,
                                 'max_du0_diff': err_first, 'max_u_diff': err_u,
                                 'package': is_pkg}
        rows.append((name, s['p50'], s['p99'], s['max'], s_act['p50'], s_act['p99'],
                     err, err_first, err_u, ratio(s['p50'], ref_p50)))
    by_source = []
    sources = list(dict.fromkeys(source))
    for name in calls:
        per_problem = np.median(np.array(times[name]), axis=0)
        by_source.append((name,) + tuple(float(np.median(per_problem[source == k])) * 1e6
                                         for k in sources))
    data['p50_by_source'] = {r[0]: dict(zip(sources, r[1:])) for r in by_source}
    i_active = int(np.argmax(active))
    parts = exact_breakdown(design, bounds, a[i_active], u[i_active])
    data['exact_breakdown_us'] = {label: t * 1e6 for label, t in parts}
    counts = ', '.join(f'{k} {int(np.sum(source == k))} ({int(np.sum(active[source == k]))} '
                       'active)' for k in dict.fromkeys(source))
    head = [['solver', 'p50', 'p99', 'max', 'active p50', 'active p99', 'max|du-exact|',
             'max|du0-exact|', 'max|u-exact|', 'p50 / exact'],
            ['', 'us', 'us', 'us', 'us', 'us', '% duty', '% duty', '% duty', 'x']]
    text = '\n'.join([
        f'1. Constrained GPC step: {n} QPs of seed 000\'s design (N2 20, Nu 3, |Dv| <= 100 %): '
        f'{counts}; "active": the {int(active.sum())} on which the unconstrained optimum '
        'is infeasible. Time of one call, median of '
        f'{rounds} interleaved rounds per problem, GC off. Package rows: '
        'solver.solve(a, u_prev) (forms the box QP, skips DAQP when the unconstrained optimum '
        'is feasible, reports the violation); peers: forming their arrays from (a, u_prev) '
        'and the call (with the update of a solver object set up once: OSQP, ProxQP).',
        'max|du-exact|: over the horizon, as the solver returned it; max|du0-exact|: the first '
        'move; max|u-exact|: the applied duty, after the controller\'s clipping.',
        table(head, rows, digits=[0, 1, 1, 0, 1, 1, 1, 1, 1, 2]),
        'p50 by source of the problems [us]:',
        table(['solver'] + sources, by_source, digits=[0] + [1] * len(sources)),
        'Where an ExactQp.solve on an active problem goes (each part alone, timeit best of '
        '5 x 20000 calls):',
        table(['part', 'us'], [(label, t * 1e6) for label, t in parts], digits=[0, 2]),
    ])
    fastest_name, fastest = None, None
    for name, d in data['solvers'].items():
        if not d['package'] and (fastest is None or d['all']['p50'] < fastest['all']['p50']):
            fastest_name, fastest = name, d
    ex = data['solvers']['exact (package default)']
    peer_err = max((d['max_du_diff'] for d in data['solvers'].values() if not d['package']),
                   default=float('nan'))
    goals = [
        Goal('1 exact QP p50 vs fastest peer', ex['all']['p50'],
             fastest['all']['p50'] if fastest else float('nan'), 'us',
             note=f'fastest peer: {fastest_name}' if fastest else 'no peer installed'),
        Goal('1 exact QP p99', ex['all']['p99'], 100.0, 'us'),
        Goal('1 exact QP = peers (max |du| diff)', peer_err, TOLERANCE, '% duty',
             note=f'over {len(peer_defs)} peers'),
    ]
    if len(peer_defs) < 2:
        goals.append(Goal('1 peers installed', len(peer_defs), 2, kind='at_least',
                          note='pip install -r requirements-bench.txt'))
    data['fastest_peer'] = fastest_name
    log(text)
    return text, goals, data


if __name__ == '__main__':
    _, g, _ = run()
    print('\n'.join(f'{x.name}: {fmt(x.value, 3)} {x.text()} {"met" if x.met else "MISSED"}'
                    for x in g))
