"""``sprayer-flow-demo`` (``make demo``): seed 000's flow scenario through the node graph.

1. Reference 15 l/min, 20 l/min at t = 20 s, 15 l/min at t = 42 s, |Dv| <= 100 %, N2 = 20,
   Nu = 3, λ = 1, δ = 15, e0 = 0.1, int_max = 300, with the exact QP, PGS, GPAD α = 1 and
   GPAD α = 0.2 (seed Fig. 5), and the explicit laws of seed 002 (the unconstrained GPC as
   a filtered Smith predictor with anti-windup: Alg 3, 4 and 5).
2. A 15 l/min step with white flowmeter noise, with and without T = 1 - 0.8 z^-1
   (seed §6.1).
3. The compute time of one control step of each, ROS-free, over repeated runs of 1., and
   its ratio to the exact QP's.

Every run of 1. and 2. is the flow_controller, flow_plant and sim_clock nodes talking over
DDS on simulated time. Prints the tables and writes the plots; with ``--bag DIR``, records
the exact QP run of 1. to a rosbag2 bag (MCAP storage, see docs/recording.md).
"""

import argparse

import numpy as np
from tqdm import tqdm

from sprayer_control.common.figures import save_figure, subplots
from sprayer_control.flow.controller import FlowController
from sprayer_sim.faults import FaultSchedule
from sprayer_sim.harness.bag import remove_bag
from sprayer_sim.harness.flow_graph import run_flow_graph
from sprayer_sim.loops.flow_loop import noise_figures, scenario_figures, simulate_flow_loop
from sprayer_sim.plants.flow import flow_rig_from_config
from sprayer_sim.scenarios.schedule import SEED_FLOW_DURATION_S, SEED_FLOW_SETPOINT_LPM, Schedule

#: (label, flow_controller parameter overrides) of the seed scenario's runs.
SEED_RUNS = (
    ('exact QP', {'solver': 'exact'}),
    ('PGS', {'solver': 'pgs'}),
    ('GPAD a=1', {'solver': 'gpad', 'gpad_alpha': 1.0}),
    ('GPAD a=0.2', {'solver': 'gpad', 'gpad_alpha': 0.2}),
    ('PSF sat', {'solver': 'psf_sat'}),
    ('PSF incr', {'solver': 'psf_incremental'}),
    ('PSF outmod', {'solver': 'psf_output_mod'}),
)
#: The run of SEED_RUNS that ``--bag`` records.
BAG_RUN = 'exact QP'
#: Repetitions of the ROS-free seed scenario per run of SEED_RUNS for the timing table.
TIMING_REPEATS = 10
#: The noise experiment: flowmeter noise std [l/min], duration [s], statistics from [s].
NOISE_STD_LPM = 0.5
NOISE_DURATION_S = 60.0
NOISE_FROM_S = 15.0
NOISE_RUNS = (('T = 1', {'t_filter': (1.0,)}), ('T = 1 - 0.8 z^-1', {'t_filter': (1.0, -0.8)}))


def run_seed_scenario(progress=None, bag=None):
    """{label: FlowGraphRun} for :data:`SEED_RUNS`; bag: a directory to record the
    :data:`BAG_RUN` run to."""
    out = {}
    for label, params in SEED_RUNS:
        out[label] = run_flow_graph(controller=params, bag=bag if label == BAG_RUN else None)
        if progress:
            progress.update()
    return out


def run_noise_experiment(progress=None, noise_std_lpm=NOISE_STD_LPM, seed=1):
    """{label: FlowGraphRun} for :data:`NOISE_RUNS` (same noise sequence in each run)."""
    out = {}
    plant = {'flowmeter_noise_std_lpm': noise_std_lpm, 'flowmeter_seed': seed}
    for label, params in NOISE_RUNS:
        out[label] = run_flow_graph(controller=params, plant=plant,
                                    setpoint_lpm=Schedule(((0.0, 15.0),)),
                                    duration_s=NOISE_DURATION_S)
        if progress:
            progress.update()
    return out


def seed_table(runs):
    """The seed scenario's table as text, with each solver's difference from the exact QP."""
    ref = runs['exact QP'].trace
    head = (f'{"solver":<11} {"IAE":>8} {"dIAE":>7} {"max|dy|":>8} {"overshoot":>9} '
            f'{"settle":>7} {"sat":>6} {"viol":>5} {"iter":>10} {"step p50/p99/max":>17} '
            f'{"RTF":>5}')
    units = (f'{"":<11} {"l/min.s":>8} {"%":>7} {"l/min":>8} {"%":>9} {"s":>7} {"%":>6} '
             f'{"%":>5} {"mean/max":>10} {"us":>17} {"x":>5}')
    lines = [head, units]
    ref_iae = scenario_figures(ref)['iae_lpm_s']
    for label, run in runs.items():
        f = scenario_figures(run.trace)
        dy = float(np.max(np.abs(run.trace.flow_lpm - ref.flow_lpm)))
        d_iae = 100.0 * (f['iae_lpm_s'] - ref_iae) / ref_iae
        step = f'{f["step_p50_us"]:.0f}/{f["step_p99_us"]:.0f}/{f["step_max_us"]:.0f}'
        lines.append(
            f'{label:<11} {f["iae_lpm_s"]:8.3f} {d_iae:+7.2f} {dy:8.4f} '
            f'{f["overshoot_pct"]:9.2f} {f["settling_s"]:7.1f} {f["saturated_pct"]:6.1f} '
            f'{f["max_violation_pct"]:5.1g} {f["iterations_mean"]:5.2f}/{f["iterations_max"]:<4d} '
            f'{step:>17} {run.sim_s / run.wall_s:5.0f}')
    return '\n'.join(lines)


def time_steps(repeats=TIMING_REPEATS, progress=None):
    """Wall time of the control steps [µs] of each of :data:`SEED_RUNS` on the seed scenario,
    ROS-free (:func:`~sprayer_sim.loops.flow_loop.simulate_flow_loop`), the runs interleaved so
    every law sees the same machine: {label: (times, solved)} where solved flags the steps
    on which a QP solver iterated (its unconstrained optimum was infeasible)."""
    out = {label: ([], []) for label, _ in SEED_RUNS}
    for _ in range(repeats):
        for label, params in SEED_RUNS:
            tr = simulate_flow_loop(FlowController(params), *flow_rig_from_config(),
                                    SEED_FLOW_SETPOINT_LPM, SEED_FLOW_DURATION_S)
            ctl = np.array([m.startswith('control') for m in tr.mode])
            out[label][0].append(tr.compute_s[ctl] * 1e6)
            out[label][1].append(tr.iterations[ctl] > 0)
        if progress:
            progress.update()
    return {label: (np.concatenate(t), np.concatenate(s)) for label, (t, s) in out.items()}


def timing_table(times):
    """Step-time percentiles per law and their ratio to the exact QP's, as text."""
    qs = (50, 99, 100)
    ref = np.percentile(times['exact QP'][0], qs)
    lines = [f'{"solver":<11} {"steps":>6} {"p50":>7} {"p99":>7} {"max":>7}   '
             f'{"exact QP / this":>19}   QP solved: steps, p50',
             f'{"":<11} {"":>6} {"us":>7} {"us":>7} {"us":>7}   {"p50":>5} {"p99":>6} {"max":>6}']
    for label, (t, solved) in times.items():
        got = np.percentile(t, qs)
        ratio = ref / got
        qp = (f'{100.0 * np.mean(solved):5.1f} %, {np.percentile(t[solved], 50):5.0f} us'
              if solved.any() else '      -')
        lines.append(f'{label:<11} {t.size:6d} {got[0]:7.1f} {got[1]:7.1f} {got[2]:7.0f}   '
                     f'{ratio[0]:5.2f} {ratio[1]:6.2f} {ratio[2]:6.2f}   {qp}')
    return '\n'.join(lines)


def noise_table(runs):
    """The T-filter experiment as text."""
    lines = [f'{"T-filter":<18} {"var(duty) %^2":>14} {"var(flow error) (l/min)^2":>26}']
    for label, run in runs.items():
        f = noise_figures(run.trace, NOISE_FROM_S)
        lines.append(f'{label:<18} {f["duty_var_pct2"]:14.3f} {f["flow_error_var_lpm2"]:26.4f}')
    return '\n'.join(lines)


def plot(seed_runs, noise_runs, path):
    """Seed Fig. 5-like plot (flow and duty per solver) and the noise runs, in one PNG."""
    fig, axes = subplots(2, 2, figsize=(13, 7.5), sharex='col')
    for label, run in seed_runs.items():
        tr = run.trace
        axes[0, 0].plot(tr.t_s, tr.flow_lpm, label=label)
        axes[1, 0].step(tr.t_s, tr.duty_pct, where='post', label=label)
    tr = next(iter(seed_runs.values())).trace
    axes[0, 0].plot(tr.t_s, tr.setpoint_lpm, 'k--', lw=0.8, label='setpoint')
    axes[0, 0].set(title='Seed 000 scenario (Fig. 5)', ylabel='flow [l/min]')
    axes[1, 0].set(xlabel='t [s]', ylabel='valve duty Dv [%]')
    for label, run in noise_runs.items():
        tr = run.trace
        axes[0, 1].plot(tr.t_s, tr.measured_lpm, lw=0.6, alpha=0.6, label=f'measured, {label}')
        axes[0, 1].plot(tr.t_s, tr.flow_lpm, label=f'true, {label}')
        axes[1, 1].step(tr.t_s, tr.duty_pct, where='post', label=label)
    axes[0, 1].set(title=f'Flowmeter noise {NOISE_STD_LPM} l/min (seed §6.1)',
                   ylabel='flow [l/min]')
    axes[1, 1].set(xlabel='t [s]', ylabel='valve duty Dv [%]')
    save_figure(fig, path)


#: Faults played on the seed scenario by default (``--faults`` replaces them).
DEFAULT_FAULTS = ('garbage@10-11', 'stale@25-30', 'stuck_valve@44-52')


def fault_table(run, clean):
    """What the flow loop did under the faults of ``run`` (a FlowGraphRun) vs the clean run."""
    tr, modes = run.trace, np.array(run.trace.mode)
    f, f0 = scenario_figures(tr), scenario_figures(clean.trace)
    rows = [f'IAE {f["iae_lpm_s"]:.1f} l/min.s (clean {f0["iae_lpm_s"]:.1f}); duty within '
            f'bounds: {f["max_violation_pct"] == 0.0}; lock-step messages missed: {run.missed}']
    for mode in ('control_predicted', 'fault_stale_measurement'):
        t = tr.t_s[modes == mode]
        if t.size:
            rows.append(f'{mode:<24} {t.size:3d} steps, {t[0]:5.1f} s .. {t[-1]:5.1f} s')
    on = np.array([rec.alarm for rec in run.records])
    t = np.array([rec.t_ns / 1e9 for rec in run.records])
    edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(int), [0]])))
    spans = ', '.join(f'{t[a]:.1f} .. {t[b - 1]:.1f} s' for a, b in zip(edges[::2], edges[1::2]))
    if spans:
        rows.append(f'off-rate alarm (flow > 10 % off for 5 s, or its measurement stale) '
                    f'on {spans}')
    jumps = np.abs(np.diff(tr.duty_pct))
    rows.append(f'largest duty change between two steps: {jumps.max():.1f} % (clean '
                f'{np.abs(np.diff(clean.trace.duty_pct)).max():.1f} %)')
    return '\n'.join(rows)


def main(argv=None):
    """Entry point; returns 0."""
    p = argparse.ArgumentParser(prog='sprayer-flow-demo', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--out', default='out/flow_demo.png', help='PNG to write')
    p.add_argument('--faults', nargs='*', default=list(DEFAULT_FAULTS),
                   help='flow_plant faults kind@start-end[:value] for the fault run '
                        '(see sprayer_sim.faults)')
    p.add_argument('--bag', metavar='DIR',
                   help=f'record the seed scenario\'s {BAG_RUN} run to this rosbag2 bag (MCAP '
                        'storage; a bag already there is replaced)')
    args = p.parse_args(argv)
    try:                                # before minutes of runs, not after them
        FaultSchedule(args.faults, 'flow_plant')
        if args.bag:
            remove_bag(args.bag)
    except ValueError as exc:          # BagError included
        p.error(str(exc))
    with tqdm(total=len(SEED_RUNS) + len(NOISE_RUNS) + TIMING_REPEATS, desc='runs',
              unit='run') as bar:
        seed_runs = run_seed_scenario(bar, args.bag)
        noise_runs = run_noise_experiment(bar)
        times = time_steps(progress=bar)
    print('\nSeed 000 scenario: 15 -> 20 l/min at 20 s -> 15 l/min at 42 s, |Dv| <= 100 %, '
          'N2=20 Nu=3 lambda=1 delta=15 e0=0.1 int_max=300')
    print('(dIAE, max|dy|: against the exact QP; overshoot and settling (2 %) of the first '
          'step; sat: control steps on a bound; viol: largest bound violation; step: wall time '
          'of a control step in the node; RTF: simulated / wall time)')
    print(seed_table(seed_runs))
    missed = sum(r.missed for r in list(seed_runs.values()) + list(noise_runs.values()))
    print(f'lock-step messages missed over all runs: {missed}')
    print(f'\n15 l/min step with flowmeter noise (std {NOISE_STD_LPM} l/min, exact QP), '
          f'statistics over t >= {NOISE_FROM_S:g} s:')
    print(noise_table(noise_runs))
    print(f'\nCompute time of one control step (FlowController.step, Python), seed scenario '
          f'without ROS, {TIMING_REPEATS} runs each, interleaved; "QP solved": steps on which '
          f'the solver iterated:')
    print(timing_table(times))
    if args.faults:
        faulty = run_flow_graph(controller={'solver': 'exact'}, plant={'faults': args.faults})
        print(f'\nSeed scenario with faults {" ".join(args.faults)} (exact QP):')
        print(fault_table(faulty, seed_runs['exact QP']))
    plot(seed_runs, noise_runs, args.out)
    print(f'\nplot: {args.out}')
    if args.bag:
        print(f'bag: {args.bag} (seed scenario, {BAG_RUN})')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
