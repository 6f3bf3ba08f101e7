"""``sprayer-boom-demo`` (part of ``make demo``): seed 001's boom-height loop.

1. PSO tuning of the outer PID for ITSE with seed 001's settings (seeded, timed).
2. The continuous-time figures of the eq 4.2 PID and of the PSO-ITSE PID.
3. The contour-ridge crossing at 15 km/h and 30 deg through the node graph on simulated
   time (boom_controller, boom_plant, ultrasonic_sensor, sim_clock) with both PIDs, with a
   pendulum-suspended boom (roll isolated, the default) and a rigidly mounted one (seed
   Fig. 29's geometry).

Prints the tables and writes the plot; with ``--bag DIR``, records the eq 4.2 PID's crossing
with the pendulum mount to a rosbag2 bag (MCAP storage, see docs/recording.md).
"""

import argparse

import numpy as np

from sprayer_control.boom.analysis import analyze
from sprayer_control.boom.model import LIFT_GAIN, SEED_PID
from sprayer_control.boom.tuning import tune
from sprayer_control.common.figures import save_figure, subplots
from sprayer_sim.faults import FaultSchedule
from sprayer_sim.harness.bag import remove_bag
from sprayer_sim.harness.boom_graph import run_boom_graph
from sprayer_sim.loops.boom_loop import boom_figures

CROSSING_S = 10.0
PSO_SEED = 0
#: The crossing run that ``--bag`` records.
BAG_RUN = 'eq 4.2, pendulum'


def runs(itse_gains, bag=None):
    """[(label, BoomGraphRun)] of the crossing with each PID and mount; bag: a directory to
    record the :data:`BAG_RUN` run to."""
    pids = (('eq 4.2', dict(zip(('kp', 'ki', 'kd', 'tf_s'), SEED_PID))),
            ('PSO-ITSE', itse_gains))
    out = []
    for mount, roll in (('pendulum', 0.0), ('rigid', 1.0)):
        for name, gains in pids:
            label = f'{name}, {mount}'
            out.append((label, run_boom_graph(controller=gains,
                                              plant={'roll_transmission': roll},
                                              duration_s=CROSSING_S,
                                              bag=bag if label == BAG_RUN else None)))
    return out


def crossing_table(results):
    head = (f'{"PID, boom mount":<20} {"RMS":>6} {"max dev":>8} {"+-10cm":>7} {"+-25cm":>7} '
            f'{"min h":>7} {"valve sat":>9} {"RTF":>5}')
    units = f'{"":<20} {"m":>6} {"m":>8} {"%":>7} {"%":>7} {"m":>7} {"%":>9} {"x":>5}'
    lines = [head, units]
    for label, run in results:
        f = boom_figures(run.trace)
        contact = ' ground contact' if f['min_height_m'] <= 0.0 else ''
        lines.append(f'{label:<20} {f["rms_error_m"]:6.3f} {f["max_deviation_m"]:8.3f} '
                     f'{100 * f["within_10cm"]:7.1f} {100 * f["within_25cm"]:7.1f} '
                     f'{f["min_height_m"]:7.3f} {f["valve_saturated_pct"]:9.1f} '
                     f'{run.sim_s / run.wall_s:5.1f}{contact}')
    return '\n'.join(lines)


#: A failure is seen after ``height_hold_s`` (height lost) or the plant's
#: ``command_timeout_s`` (control failure); the lowering column starts this long after it.
BRAKED_AFTER_S = 0.1


def fault_row(label, failure_at=None, **kw):
    """``(label, figures)`` of the crossing run with ``run_boom_graph(**kw)``: the figures of
    :func:`~sprayer_sim.loops.boom_loop.boom_figures` and the control modes, the lift at the
    sensor, the failure instant ``failure_at`` [s] (None: no failure) and the lock-step
    messages missed, as :func:`fault_table` reads them."""
    r = run_boom_graph(duration_s=CROSSING_S, **kw)
    f = boom_figures(r.trace)
    p = r.trace.plant
    f['missed'] = r.missed
    f['modes'] = {m: r.trace.control['mode'].count(m) for m in set(r.trace.control['mode'])}
    f['lift'] = (p['t_s'], np.gradient(p['cylinder_m'], p['t_s']) * LIFT_GAIN)
    f['tip'] = (p['t_s'], np.gradient(p['tip_m'], p['t_s']))
    f['failure_at'] = failure_at
    return label, f


def tip_down_max(tip, start_s, window_s=2.0):
    """The boom's fastest downward speed at the sensor [m/s, >= 0] from ``start_s`` for
    ``window_s``: the cylinder's lowering plus the flexible boom swinging down; ``tip`` is
    ``(t_s, speed_m_s)``."""
    t, speed = tip
    window = (t >= start_s) & (t < start_s + window_s)
    return max(0.0, -float(speed[window].min()))


def fault_rows(plant_faults=(), sensor_faults=()):
    """[(label, figures dict)] of the crossing (eq 4.2 PID) under sensor faults: dropout
    bursts of 1-20 missed echoes as the ridge comes, 10 % random dropout, the sensor lost
    and a control failure while the boom rises (2.5 s, 3 s) and while it comes down fast
    (4 s), and optional extra faults."""
    rows = [fault_row('clean')]
    for n in (1, 5, 10, 20):
        rows.append(fault_row(f'{n} missed echoes', sensor={
            'faults': [f'dropout@2.5-{2.5 + 0.02 * n - 0.001:.3f}']}))
    rows.append(fault_row('10 % random dropout', sensor={'missed_echo_prob': 0.1, 'seed': 2}))
    rows.append(fault_row('sensor lost 2.5-6 s', 2.5, sensor={'faults': ['stale@2.5-6']}))
    rows.append(fault_row('sensor lost 4-6 s', 4.0, sensor={'faults': ['stale@4-6']}))
    rows.append(fault_row('control failure 3 s', 3.0, controller_fails_at_s=3.0))
    rows.append(fault_row('control failure 4 s', 4.0, controller_fails_at_s=4.0))
    if plant_faults or sensor_faults:
        rows.append(fault_row('custom faults', plant={'faults': list(plant_faults)},
                              sensor={'faults': list(sensor_faults)}))
    return rows


def fault_table(rows):
    head = (f'{"case":<22} {"RMS":>6} {"+-10cm":>7} {"min h":>7} {"hold":>5} {"raise":>6} '
            f'{"lift at failure":>15} {"lowering from 0.1 s":>19} {"tip down, 2 s":>13}')
    lines = [head, f'{"":<22} {"m":>6} {"%":>7} {"m":>7} {"steps":>5} {"steps":>6} '
                   f'{"mm/s":>15} {"max mm/s":>19} {"max mm/s":>13}']
    for label, f in rows:
        t, lift = f['lift']
        start = f['failure_at']
        at = after = tip = '-'
        if start is not None:
            at = f'{lift[np.searchsorted(t, start)] * 1e3:+.0f}'
            window = (t > start + BRAKED_AFTER_S) & (t < start + 2.0)
            after = f'{max(0.0, -lift[window].min()) * 1e3:.1f}'
            tip = f'{tip_down_max(f["tip"], start) * 1e3:.0f}'
        lines.append(f'{label:<22} {f["rms_error_m"]:6.3f} {100 * f["within_10cm"]:7.1f} '
                     f'{f["min_height_m"]:7.3f} {f["modes"].get("hold_no_height", 0):5d} '
                     f'{f["modes"].get("fault_raise", 0):6d} {at:>15} {after:>19} {tip:>13}')
    return '\n'.join(lines)


def plot(results, path):
    fig, axes = subplots(3, 2, figsize=(13, 8.5), sharex=True)
    for col, mount in enumerate(('pendulum', 'rigid')):
        for label, run in results:
            if not label.endswith(mount):
                continue
            p, c = run.trace.plant, run.trace.control
            name = label.split(',')[0]
            axes[0, col].plot(p['t_s'], p['height_m'], label=f'height, {name}')
            axes[1, col].plot(p['t_s'], p['cylinder_m'], label=name)
            axes[2, col].step(c['t_s'], c['voltage_v'], where='post', label=name)
        p = results[0][1].trace.plant
        axes[0, col].plot(p['t_s'], p['ground_m'], 'k:', lw=1, label='ground under sensor')
        axes[0, col].axhline(1.0, color='k', ls='--', lw=0.8)
        axes[0, col].axhline(0.0, color='r', lw=0.8)
        axes[0, col].set(title=f'Contour ridge at 15 km/h, 30 deg; {mount} boom mount',
                         ylabel='sensor height [m]')
        axes[1, col].set(ylabel='cylinder [m]')
        axes[2, col].set(ylabel='servo-valve [V]', xlabel='t [s]')
    save_figure(fig, path)


def main(argv=None):
    p = argparse.ArgumentParser(prog='sprayer-boom-demo', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--out', default='out/boom_demo.png', help='PNG to write')
    p.add_argument('--plant-faults', nargs='*', default=[],
                   help='boom_plant faults kind@start-end[:value] for an extra fault run')
    p.add_argument('--sensor-faults', nargs='*', default=[],
                   help='ultrasonic_sensor faults kind@start-end[:value] for it')
    p.add_argument('--bag', metavar='DIR',
                   help=f'record the crossing run "{BAG_RUN}" to this rosbag2 bag (MCAP '
                        'storage; a bag already there is replaced)')
    args = p.parse_args(argv)
    try:                                # before minutes of runs, not after them
        FaultSchedule(args.plant_faults, 'boom_plant')
        FaultSchedule(args.sensor_faults, 'ultrasonic_sensor')
        if args.bag:
            remove_bag(args.bag)
    except ValueError as exc:          # BagError included
        p.error(str(exc))
    result = tune('itse', seed=PSO_SEED)
    kp, ki, kd = result.gains
    print(f'PSO (seed {PSO_SEED}, 300 particles x 50 iterations): ITSE = {result.cost:.5f} '
          f'with Kp {kp:.4f} Ki {ki:.4f} Kd {kd:.4f}, in {result.wall_s:.1f} s')
    itse = {'kp': kp, 'ki': ki, 'kd': kd, 'tf_s': result.tf}
    print('\nUnit step of the seed\'s closed loop (reduced hydraulics), t in [0, 10] s:')
    print(f'{"PID":<9} {"IAE":>7} {"ISE":>7} {"ITAE":>7} {"ITSE":>7} {"rise s":>7} '
          f'{"settle s":>8} {"overshoot %":>11} {"GM dB":>6} {"PM deg":>6}')
    for name, (a, b, c, d) in (('eq 4.2', SEED_PID), ('PSO-ITSE', (kp, ki, kd, result.tf))):
        f = analyze(a, b, c, d)
        print(f'{name:<9} {f["IAE"]:7.4f} {f["ISE"]:7.4f} {f["ITAE"]:7.4f} {f["ITSE"]:7.4f} '
              f'{f["rise_time_s"]:7.3f} {f["settling_time_s"]:8.3f} {f["overshoot_pct"]:11.2f} '
              f'{f["gain_margin_db"]:6.1f} {f["phase_margin_deg"]:6.1f}')
    results = runs(itse, args.bag)
    print(f'\nContour ridge (1 m x 6 m) crossed at 15 km/h and 30 deg, {CROSSING_S:g} s, target '
          '1 m, through the node graph (true sensor height; pendulum: vehicle roll isolated, '
          'rigid: seed Fig. 29):')
    print(crossing_table(results))
    print(f'lock-step messages missed: {sum(r.missed for _, r in results)}')
    rows = fault_rows(args.plant_faults, args.sensor_faults)
    print('\nFaults during the crossing (eq 4.2 PID, pendulum mount): RMS and +-10 cm as above; '
          'hold / raise: control steps holding (never lowering) and raising the boom; '
          'lift at failure: the cylinder\'s lift at the sensor (negative: lowering) when it '
          f'comes; lowering: the fastest from {BRAKED_AFTER_S:g} s after it on (ISO 4254-6: '
          '<= 10 mm/s):')
    print(fault_table(rows))
    print(f'lock-step messages missed: {sum(f["missed"] for _, f in rows)}')
    plot(results, args.out)
    print(f'\nplot: {args.out}')
    if args.bag:
        print(f'bag: {args.bag} (crossing, {BAG_RUN})')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
