"""``sprayer-boom-field``: one field crossing of the full boom, scored by what the nozzles see
across the whole width.

The sprayer on four wheels drives straight over the terrain at a constant speed carrying the
24 m full boom (three sensors: both tips and the centre), target 1 m (seed 001's), under
one controller (sprayer_sim.loops.boom_field, docs/boom-field-runs.md). ``--path turn``
drives it instead into a circle of ``--turn-radius-m`` (rear axle centre, default 30 m,
> 0 right, < 0 left), entered at t = 0, on the random field (docs/boom-field-turns.md):

* terrains: 'random', ISO 8608 class D roughness of ``--seed``; 'ridge', seed 001's contour
  ridge (1 m high, 6 m across) crossed at 30 degrees, left side first, on a flat field;
  'undulating' (waves 20-200 m long, 3 % RMS slope, of ``--seed``), 'terraces' (three
  0.5 m bench terraces met at 30 degrees), 'side_slope' (level ground into a 7 % cross
  slope), docs/boom-field-courses.md;
* controllers: 'full' (the full-boom controller: lift, roll and both wings from the three
  sensors), 'per_wing' (today's single-wing loop on each wing from its tip sensor, lift and
  roll not controlled), 'passive_roll' (every valve shut, the pendulum suspension only).

``--json`` prints the setting (with ``path`` and ``turn_radius_m``, null on a straight) and
the scores: rmsd_m, near_target_score, f10 and f25
(fractions 0-1), min_height_m (the lowest nozzle), ground_contacts and ground_contact_s
(nozzles and wing tips), the worst nozzle, the deviation's parts heave_rms_m, tilt_rms_m (at
the outer nozzle) and bend_rms_m (a line fitted across the width at each instant, and what it
leaves), dose_cv_pct and dose_mean_lha (the dose across the width with the nozzles at the
200 l/ha flow, 110 degree flat fans), nozzle_flow_lpm, min_tyre_load_kn (negative: a
wheel would lift, beyond the vehicle's linear model), tip_rmsd_m and tip_f10 (the two wing
tips), and per loop cylinder_speed_limit_m_s and max_cylinder_speed_m_s. There is
no ``hockley`` key: the Hockley index's definition was not found (docs/boom-field-scores.md);
``near_target_score`` (0-100, credit 1 on target falling to 0 at 25 cm) is a score in its
spirit under its own name. ``--table`` runs the three controllers on the ``--terrains``
(default random and ridge) at 8, 15 and 26 km/h (random 20 s; ridge until 5 s after the
boom has left it; the courses over their length), ``--runs N`` times each (seeds ``--seed``
onwards; N > 1 prints each condition's mean and spread) and prints the comparison (with
``--path turn``, on the random field only, in the turn); ``--plot DIR`` writes the heat map
of the height across the width over time, the worst nozzle's trace and the dose across the
width of the run.
"""

import argparse
import json
import math
import os
import sys

import yaml

from sprayer_control.boom.full_controller import ROLL_SENSING
from sprayer_control.cli.output import check_output_dir, check_output_file, write_atomically
from sprayer_control.common.files import read_yaml
from sprayer_control.common.params import merged
from sprayer_control.boom.full_controller import FULL_BOOM_PARAMS
from sprayer_control.boom.tuning import PsoSettings
from sprayer_sim.loops.boom_field import (CONTROLLERS, default_duration_s, field_table,
                                          PATHS, run_field, SENSOR_LAYOUTS, SPEEDS_KMH,
                                          summarise_runs,
                                          TABLE_TERRAINS, TARGET_M, TERRAINS, TURN_RADIUS_M,
                                          SENSOR_NOISE_M)
from sprayer_sim.loops.boom_field_tuning import FIELD_PSO, FieldCost, tune_field, TUNED
from sprayer_sim.loops.boom_scores import plot_dose, plot_height_map, plot_worst_nozzle

#: Speeds the vehicle model is run at [km/h]: more than walking, no more than road speed.
SPEED_RANGE_KMH = (1.0, 40.0)
#: Longest run [s].
MAX_DURATION_S = 600.0
#: Magnitudes of the turn radius accepted [m]: the inner end of the dose pattern (the 24 m
#: boom's inner nozzle, 11.75 m in, plus the pattern's half width at the highest target,
#: 2.5 tan 55 deg = 3.6 m) keeps moving forward; a 1 km circle is nearly straight.
TURN_RADIUS_RANGE_M = (20.0, 1000.0)

TABLE_HEADER = ('terrain  km/h  controller     run s  RMSD m  near  f10    f25    '
                'min m   contacts (s)  heave  tilt   bend   dose CV %  min tyre kN')


def describe(row):
    """One readable line of a run's figures (:meth:`FieldRun.as_dict`)."""
    terrain = {'random': f'random field (class D, seed {row["seed"]})',
               'ridge': 'seed 001 ridge at 30 deg',
               'undulating': f'undulating course (20-200 m waves, seed {row["seed"]})',
               'terraces': 'bench terraces at 30 deg',
               'side_slope': 'side slope (7 %)'}[row['terrain']]
    if row['path'] == 'turn':
        side = 'right' if row['turn_radius_m'] > 0 else 'left'
        terrain += f' turning {side} on R {abs(row["turn_radius_m"]):g} m'
    wheel = ' (a wheel would lift: beyond the linear vehicle model)' \
        if row['min_tyre_load_kn'] < 0 else ''
    return (f'{terrain}, {row["speed_kmh"]:g} km/h, {row["controller"]}, '
            f'{row["duration_s"]:.1f} s, target {row["target_m"]:g} m: '
            f'RMSD {row["rmsd_m"]:.3f} m, near-target score {row["near_target_score"]:.1f} '
            f'(not the Hockley index), f10 {row["f10"]:.3f}, f25 {row["f25"]:.3f}, lowest '
            f'nozzle {row["min_height_m"]:.3f} m, ground contacts {row["ground_contacts"]} '
            f'({row["ground_contact_s"]:.2f} s), RMS heave {row["heave_rms_m"]:.3f} m, tilt '
            f'{row["tilt_rms_m"]:.3f} m, bend {row["bend_rms_m"]:.3f} m, '
            f'dose CV {row["dose_cv_pct"]:.2f} % (mean '
            f'{row["dose_mean_lha"]:.1f} l/ha), lowest tyre load '
            f'{row["min_tyre_load_kn"]:.1f} kN{wheel}')


def table_line(row):
    """One line of the comparison table."""
    return (f'{row["terrain"]:7s} {row["speed_kmh"]:5.0f}  {row["controller"]:13s} '
            f'{row["duration_s"]:5.1f}  {row["rmsd_m"]:6.3f} {row["near_target_score"]:5.1f} '
            f'{row["f10"]:.3f}  {row["f25"]:.3f}  {row["min_height_m"]:6.3f}  '
            f'{row["ground_contacts"]:3d} ({row["ground_contact_s"]:4.2f})  '
            f'{row["heave_rms_m"]:.3f}  {row["tilt_rms_m"]:.3f}  {row["bend_rms_m"]:.3f}  '
            f'{row["dose_cv_pct"]:9.2f}  {row["min_tyre_load_kn"]:11.1f}')


RUNS_HEADER = ('terrain     km/h  controller    runs  RMSD m           tip RMSD m       '
               'f10            lowest m  contact runs  min tyre kN')


def runs_line(row):
    """One line of the comparison over several runs (:func:`summarise_runs`): mean ±
    spread (half the range)."""
    def ms(key, digits=3):
        return f'{row[key + "_mean"]:.{digits}f} ± {row[key + "_spread"]:.{digits}f}'
    return (f'{row["terrain"]:10s} {row["speed_kmh"]:5.0f}  {row["controller"]:13s} '
            f'{row["runs"]:3d}  {ms("rmsd_m", 4)}  {ms("tip_rmsd_m", 4)}  {ms("f10")}  '
            f'{row["min_height_m_min"]:7.3f}  {row["runs_with_contact"]:6d}        '
            f'{row["min_tyre_load_kn_mean"]:8.1f}')


#: The speeds the field tuning crosses at unless --speeds says otherwise [km/h].
TUNE_SPEEDS_KMH = (15.0, 26.0)
#: The node whose section --tune writes and --controller-params reads first.
TUNE_NODE = 'full_boom_controller'


def read_controller_params(path):
    """The full controller's settings from a parameter YAML (its first ``ros__parameters``
    section, e.g. one --tune wrote), checked against FULL_BOOM_PARAMS' ranges; the sensor
    layout is --sensors', so ``sensor_y_m`` is left out."""
    doc = read_yaml(path)
    sections = [v for v in (doc or {}).values()
                if isinstance(v, dict) and isinstance(v.get('ros__parameters'), dict)]
    if not sections:
        raise ValueError(f'{path}: no "<node>: ros__parameters:" section')
    names = {spec.name for spec in FULL_BOOM_PARAMS}
    params = {k: v for k, v in sections[0]['ros__parameters'].items()
              if k in names and k != 'sensor_y_m'}
    merged(FULL_BOOM_PARAMS, params)
    return params


def _speeds(text):
    values = [float(v) for v in text.split(',') if v]
    if not values or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError('expected comma-separated speeds [km/h]')
    return tuple(values)


def tune(args, controller_params, terrains):
    """--tune: the field PSO (sprayer_sim.loops.boom_field_tuning) for the full controller
    on each of ``terrains`` at --speeds, seeds --seed to --seed + --runs - 1; writes the
    YAML."""
    speeds = args.speeds or TUNE_SPEEDS_KMH
    cost = FieldCost(terrains, speeds, tuple(range(args.seed, args.seed + args.runs)),
                     args.target_m, args.sensors, args.roll_sensing, args.flow_scale,
                     args.duration_s, args.sensor_noise_m, relative=args.relative,
                     settings={k: v for k, v in (controller_params or {}).items()
                               if k not in TUNED})
    pso = PsoSettings(particles=args.particles, iterations=args.iterations)
    start = {k: v for k, v in (controller_params or {}).items() if k in TUNED}
    result = tune_field(cost, pso, args.pso_seed, start=start)
    params = ' '.join(f'{k} {v:.5g}' for k, v in result.params.items())
    what = 'mean RMSD / per_wing\'s' if args.relative else 'mean RMSD m'
    print(f'field cost ({what} + {1:g} per crossing with contact) on '
          f'{",".join(terrains)} '
          f'at {",".join(f"{v:g}" for v in speeds)} km/h, seeds {list(cost.seeds)}: '
          f'start {result.start_cost:.5f} -> {result.cost:.5f}   {params}')
    print(f'  {result.evaluations} gain sets ({result.unstable} refused: unstable on the '
          f'linear model at x 1 or x {cost.gain_margin:g} of the outer gains) in '
          f'{result.wall_s:.1f} s wall time '
          f'({args.particles} particles x {args.iterations} iterations, PSO seed '
          f'{args.pso_seed})')
    out = dict(SENSOR_LAYOUTS[args.sensors][1], **(controller_params or {}),
               **result.params)
    out['sensor_y_m'] = list(SENSOR_LAYOUTS[args.sensors][0])
    command = ' '.join(['sprayer-boom-field'] + list(args.argv))
    write_atomically(args.tune, (
        f'# {command}: field cost {result.start_cost:.5f} -> {result.cost:.5f}\n' +
        yaml.safe_dump({f'/**/{TUNE_NODE}': {'ros__parameters': out}},
                       default_flow_style=False)))
    print(f'  wrote {args.tune}')
    return 0


def main(argv=None):
    """Run one crossing (or the table) and print its scores."""
    p = argparse.ArgumentParser(
        prog='sprayer-boom-field', description=__doc__.splitlines()[0].split(': ', 1)[1],
        epilog='The JSON has near_target_score, NOT a hockley key: the Hockley index '
        '(ASABE paper 121337379) could not be found defined, so a documented score in its '
        'spirit is printed under its own name (docs/boom-field-scores.md).')
    p.add_argument('--terrain', default='random', choices=TERRAINS,
                   help='random (class D, seeded), ridge (seed 001\'s, 30 deg), undulating '
                   '(20-200 m waves, seeded), terraces or side_slope; default random')
    p.add_argument('--speed-kmh', type=float, default=15.0,
                   help=f'forward speed [km/h], {SPEED_RANGE_KMH[0]:g}-{SPEED_RANGE_KMH[1]:g}; '
                   'default 15')
    p.add_argument('--controller', default='full', choices=CONTROLLERS,
                   help='full, per_wing or passive_roll; default full')
    p.add_argument('--seed', type=int, default=0,
                   help='seed of the random field and of the sensors\' noise; default 0')
    p.add_argument('--duration-s', type=float,
                   help='run length [s]; default 20 s on the random field, on the ridge '
                   'until 5 s after the boom has left it')
    p.add_argument('--target-m', type=float, default=TARGET_M,
                   help=f'target height [m] (also the boom\'s rest height); default '
                   f'{TARGET_M:g}')
    p.add_argument('--path', default='straight', choices=PATHS,
                   help='straight, or turn: a circle entered at t = 0 (random field only); '
                   'default straight')
    p.add_argument('--turn-radius-m', type=float, default=TURN_RADIUS_M,
                   help=f'the turn\'s radius at the rear axle centre [m], > 0 right, < 0 '
                   f'left, magnitude {TURN_RADIUS_RANGE_M[0]:g}-{TURN_RADIUS_RANGE_M[1]:g}; '
                   f'default {TURN_RADIUS_M:g}')
    p.add_argument('--flow-scale', type=float, default=1.0,
                   help='every valve\'s and the pump\'s flow (so every cylinder\'s speed '
                   'limit) times this, 0.1-10; default 1 (docs/boom-field-boom.md)')
    p.add_argument('--roll-sensing', default='heights', choices=ROLL_SENSING,
                   help='the full controller\'s roll measurement: heights (the height '
                   'sensors\', today\'s) or imu (the centre frame\'s and the chassis\' IMUs, '
                   'docs/boom-field-controller.md); default heights')
    p.add_argument('--sensors', default='three', choices=tuple(SENSOR_LAYOUTS),
                   help='the height sensors: three (both tips and the centre) or five (one '
                   'more at each wing\'s middle, 6 m out; the full controller on the field '
                   'PSO\'s gains, its wings at 0.6 times them, layouts.py); default three')
    p.add_argument('--json', action='store_true', help='print the figures as JSON')
    p.add_argument('--table', action='store_true',
                   help='every controller on the --terrains at 8, 15 and 26 km/h (in a '
                   'turn: on the random field)')
    p.add_argument('--terrains', default=','.join(TABLE_TERRAINS),
                   help=f'the table\'s terrains, comma-separated, of {", ".join(TERRAINS)}; '
                   f'default {",".join(TABLE_TERRAINS)}')
    p.add_argument('--runs', type=int, default=1,
                   help='the table\'s runs per condition (seeds --seed onwards), 1-10; more '
                   'than 1 prints each condition\'s mean and spread; default 1')
    p.add_argument('--plot', metavar='DIR',
                   help='write height_map.png, worst_nozzle.png and dose.png of the run')
    p.add_argument('--speeds', type=_speeds, metavar='V,...',
                   help='--table\'s speeds [km/h] (default 8,15,26); --tune\'s (default '
                        '15,26)')
    p.add_argument('--sensor-noise-m', type=float, default=SENSOR_NOISE_M,
                   help=f'the height sensors\' white noise [m] (default {SENSOR_NOISE_M:g})')
    p.add_argument('--controller-params', metavar='YAML',
                   help='the full controller\'s settings from a parameter YAML (e.g. '
                        '--tune\'s) over the --sensors layout\'s (with --tune: its gains '
                        'the start, the rest the settings tuned under)')
    p.add_argument('--tune', metavar='YAML',
                   help='tune the full controller (kp, ki, kd, roll_gain_scale, '
                        'wing_gain_scale) by PSO on the field cost: the mean RMSD of the '
                        'crossings of --terrain (or each of --terrains) at --speeds, seeds '
                        '--seed onwards (--runs), '
                        '+1 per crossing with ground contact; write the YAML here '
                        '(docs/boom-field-tuning.md)')
    p.add_argument('--relative', action='store_true',
                   help='--tune\'s cost: each crossing\'s RMSD relative to per_wing\'s '
                        'on it (every course weighs alike)')
    p.add_argument('--particles', type=int, default=FIELD_PSO.particles,
                   help=f'--tune\'s swarm (default {FIELD_PSO.particles})')
    p.add_argument('--iterations', type=int, default=FIELD_PSO.iterations,
                   help=f'--tune\'s iterations (default {FIELD_PSO.iterations})')
    p.add_argument('--pso-seed', type=int, default=0, help='--tune\'s random seed')
    args = p.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    lo, hi = SPEED_RANGE_KMH
    if not lo <= args.speed_kmh <= hi:
        p.error(f'--speed-kmh must be within [{lo:g}, {hi:g}], got {args.speed_kmh:g}')
    if args.duration_s is not None and not 0.1 <= args.duration_s <= MAX_DURATION_S:
        p.error(f'--duration-s must be within [0.1, {MAX_DURATION_S:g}], got '
                f'{args.duration_s:g}')
    if args.seed < 0:
        p.error(f'--seed must be >= 0, got {args.seed}')
    if not 0.3 <= args.target_m <= 2.5:
        p.error(f'--target-m must be within [0.3, 2.5] (the controllers\' setpoint limits), '
                f'got {args.target_m:g}')
    if not 0.1 <= args.flow_scale <= 10.0:
        p.error(f'--flow-scale must be within [0.1, 10], got {args.flow_scale:g}')
    r_lo, r_hi = TURN_RADIUS_RANGE_M
    if not r_lo <= abs(args.turn_radius_m) <= r_hi:
        p.error(f'--turn-radius-m must be within [{r_lo:g}, {r_hi:g}] in magnitude, got '
                f'{args.turn_radius_m:g}')
    if args.path == 'turn' and args.terrain != 'random' and not args.table:
        p.error('--path turn runs on the random field only (the ridge is placed and timed '
                'for a straight crossing)')
    terrains = tuple(t for t in args.terrains.split(',') if t)
    if not terrains or any(t not in TERRAINS for t in terrains):
        p.error(f'--terrains must name some of {", ".join(TERRAINS)}, got {args.terrains!r}')
    if not 1 <= args.runs <= 10:
        p.error(f'--runs must be within [1, 10], got {args.runs}')
    if args.table and args.plot:
        p.error('--plot writes the figures of one run, not of --table')
    if not 0.0 <= args.sensor_noise_m <= 0.1:
        p.error(f'--sensor-noise-m must be within [0, 0.1], got {args.sensor_noise_m:g}')
    if args.speeds and any(not lo <= v <= hi for v in args.speeds):
        p.error(f'--speeds must be within [{lo:g}, {hi:g}]')
    if args.tune and (args.table or args.plot):
        p.error('--tune runs the tuning, not --table or --plot')
    if not (args.particles >= 1 and args.iterations >= 1):
        p.error('--particles and --iterations must be >= 1')
    controller_params = None
    try:
        if args.controller_params:
            controller_params = read_controller_params(args.controller_params)
        check_output_file(args.tune, '--tune')
    except (OSError, ValueError) as exc:
        p.error(str(exc))
    if args.tune:
        try:
            return tune(args, controller_params,
                        terrains if any(a.startswith('--terrains') for a in args.argv)
                        else (args.terrain,))
        except ValueError as exc:
            p.error(str(exc))
    try:
        check_output_dir(args.plot, '--plot')
    except ValueError as exc:
        p.error(str(exc))                   # before the run, not a traceback after it
    if args.table:
        if args.path != 'straight':
            terrains = ('random',)
        rows = field_table(args.speeds or SPEEDS_KMH, terrains, CONTROLLERS, args.seed,
                           args.duration_s, args.target_m, args.path, args.turn_radius_m,
                           args.flow_scale, args.runs, args.roll_sensing, args.sensors,
                           controller_params, args.sensor_noise_m)
        if args.runs > 1:
            rows = summarise_runs(rows)
        if args.json:
            print(json.dumps(rows, indent=1))
        else:
            print(RUNS_HEADER if args.runs > 1 else TABLE_HEADER)
            for row in rows:
                print(runs_line(row) if args.runs > 1 else table_line(row))
        return 0
    duration = args.duration_s if args.duration_s is not None else \
        default_duration_s(args.terrain, args.speed_kmh)
    run = run_field(args.terrain, args.speed_kmh, args.controller, args.seed, duration,
                    args.target_m, path=args.path, turn_radius_m=args.turn_radius_m,
                    flow_scale=args.flow_scale, roll_sensing=args.roll_sensing,
                    layout=args.sensors, controller_config=controller_params,
                    sensor_noise_m=args.sensor_noise_m)
    row = run.as_dict()
    print(json.dumps(row, indent=1) if args.json else describe(row))
    if args.plot:
        os.makedirs(args.plot, exist_ok=True)
        title = f'{args.terrain}, {args.speed_kmh:g} km/h, {args.controller}'
        if args.path == 'turn':
            title += f', turn R {args.turn_radius_m:g} m'
        plot_height_map(os.path.join(args.plot, 'height_map.png'), run.t_s, run.heights_m,
                        run.y_m, run.target_m, title=f'{title}: nozzle height')
        plot_worst_nozzle(os.path.join(args.plot, 'worst_nozzle.png'), run.t_s,
                          run.heights_m, run.y_m, run.target_m, title=f'{title}: worst nozzle')
        plot_dose(os.path.join(args.plot, 'dose.png'), run.dose,
                  title=f'{title}: applied dose')
        print(f'wrote {args.plot}/height_map.png, worst_nozzle.png, dose.png')
    return 0


if __name__ == '__main__':
    sys.exit(main())
