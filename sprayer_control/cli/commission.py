"""``sprayer-commission``: from a recorded excitation test to a checked flow-controller design.

One command: identify the ARMAX model from FILE (as ``sprayer-identify``), design the GPC by
the documented rules (horizons from the model's dead time and slowest mode, λ scaled to the
plant's gain as seed 000's, the T-filter from the measured noise), check it (closed-loop
poles, gain / phase / modulus margins, delay margin, the duty noise of seed 002's
noise-to-control gain) with the identified model and with the plants the record allows
(the estimate's LEVEL confidence ellipsoid, ``--check-set LEVEL``, 0.95 unless
``--no-check-set``; N2, λ and T retuned until the design meets its limits on all of them),
and write the flow_controller parameter file for
``ros2 run sprayer_control flow_controller --ros-args --params-file FILE.yaml``. Nothing is
written when the record is unusable (exit 2) or the design fails its check (exit 1).
"""

import argparse
import json
import sys

import numpy as np
import yaml

from sprayer_control.commissioning.design_rules import CheckLimits, design_for, DesignRules
from sprayer_control.cli.identify import add_record_options, check_node_parameters, \
    identify_record
from sprayer_control.cli.output import write_atomically
from sprayer_control.commissioning.identification import (
    alternatives, plant_ellipsoid, PLANT_SET_LEVEL)


def _level(text):
    level = float(text)
    if not 0.0 < level < 1.0:
        raise argparse.ArgumentTypeError(f'a confidence level in (0, 1), got {text}')
    return level


def parser():
    rules, limits = DesignRules(), CheckLimits()
    p = add_record_options(argparse.ArgumentParser(prog='sprayer-commission',
                                                   description=__doc__))
    p.add_argument('--noise-budget-pct', type=float, default=rules.duty_noise_budget_pct,
                   help='duty std [%%] the measured flowmeter noise may cause (default '
                        f'{rules.duty_noise_budget_pct:g}); sets the T-filter')
    p.add_argument('--min-phase-margin', type=float, default=limits.min_phase_margin_deg,
                   metavar='DEG', help=f'default {limits.min_phase_margin_deg:g}')
    p.add_argument('--min-gain-margin', type=float, default=limits.min_gain_margin,
                   metavar='K', help=f'factor, default {limits.min_gain_margin:g}')
    p.add_argument('--check-set', type=_level, metavar='LEVEL', default=PLANT_SET_LEVEL,
                   help='also check (and retune) the design on the plants the record '
                        'allows: the estimate\'s LEVEL confidence ellipsoid (default '
                        f'{PLANT_SET_LEVEL:g})')
    p.add_argument('--no-check-set', dest='check_set', action='store_const', const=None,
                   help='check the design on the identified model only')
    p.add_argument('--min-modulus-margin', type=float, default=limits.min_modulus_margin,
                   metavar='M', help=f'default {limits.min_modulus_margin:g}')
    return p


def _fmt(v, spec='.3g'):
    return 'none' if v is None or not np.isfinite(v) else format(v, spec)


def report(ident, c):
    """Identification, rules, design and check as text."""
    m, t, k = c.model, c.tuning, c.check
    lines = [
        f'identified {ident.structure.label()}: fit {ident.fit_pct:.2f} % (validation), '
        f'residual std {ident.noise_std_lpm:.4g} l/min, residuals '
        f'{"pass" if ident.whiteness.ok else "FAIL"} the whiteness tests',
        f'  A = {[round(v, 6) for v in m.a]}',
        f'  B = {[float(f"{v:.6g}") for v in m.b]}  delay = {m.delay}  Ts = '
        f'{m.sample_time_s:g} s',
        'design (docs/commissioning.md):',
        *[f'  {r}' for r in c.reasons],
        f'  -> N1 {t.n1}  N2 {t.n2}  Nu {t.nu}  lambda {t.lam:.6g}  delta {t.delta:g}  '
        f'T {list(t.t)}',
        'check with the identified model:',
        f'  closed-loop poles: largest |p| {k.max_pole:.4f} '
        f'({"stable" if k.stable else "UNSTABLE"})',
        f'  gain margin {_fmt(k.gain_margin)} ({_fmt(20 * np.log10(k.gain_margin), ".1f")} '
        f'dB), phase margin {_fmt(k.phase_margin_deg, ".1f")} deg at '
        f'{_fmt(k.crossover_rad_s)} rad/s, modulus margin {_fmt(k.modulus_margin)}, delay '
        f'margin {_fmt(k.delay_margin_samples, ".2f")} samples',
        f'  robust stability (seed 002): guaranteed for a gain error of '
        f'{k.robust_gain_error_pct:.1f} % and a dead-time error of '
        f'{k.robust_dead_time_samples} samples either way',
        f'  noise to control ||U/N||_2 {_fmt(k.noise_gain)} %/(l/min): the measured noise '
        f'moves the duty by std {_fmt(k.duty_noise_std_pct)} %',
    ]
    lines += [f'  WARNING: {w}' for w in k.warnings]
    if not ident.whiteness.ok:
        lines.append('  WARNING: the residuals are not white or depend on the input: the '
                     'model misses dynamics; record a longer or richer test')
    lines += [f'  FAILED: {f}' for f in k.failures]
    lines.append('check passed' if k.passed else 'check FAILED: nothing written')
    return '\n'.join(lines)


def parameter_file(ident, c, node):
    """The flow_controller parameter file (YAML text) of the design ``c``."""
    p = c.params()
    params = {'sample_time_s': float(p['sample_time_s']),
              'model_a': [float(v) for v in p['model_a']],
              'model_b': [float(v) for v in p['model_b']],
              'model_delay': int(p['model_delay']), 'n1': int(p['n1']), 'n2': int(p['n2']),
              'nu': int(p['nu']), 'lambda': float(p['lambda']), 'delta': float(p['delta']),
              't_filter': [float(v) for v in p['t_filter']]}
    k = c.check
    header = (f'# {node} commissioned by sprayer-commission: identified '
              f'{ident.structure.label()}, fit {ident.fit_pct:.2f} %, noise '
              f'{ident.noise_std_lpm:.4g} l/min;\n# check: largest closed-loop pole '
              f'{k.max_pole:.4f}, gain margin {_fmt(k.gain_margin)}, phase margin '
              f'{_fmt(k.phase_margin_deg, ".1f")} deg, modulus margin '
              f'{_fmt(k.modulus_margin)}, duty noise std {_fmt(k.duty_noise_std_pct)} %\n')
    return header + yaml.safe_dump({'/**/' + node: {'ros__parameters': params}},
                                   default_flow_style=None, sort_keys=False)


def main(argv=None):
    """Entry point; returns 0 (written), 1 (the design failed its check) or 2 (bad input)."""
    args = parser().parse_args(argv)
    try:
        rules = DesignRules(duty_noise_budget_pct=args.noise_budget_pct)
        limits = CheckLimits(args.min_phase_margin, args.min_gain_margin,
                             args.min_modulus_margin)
        data, ident = identify_record(args)
        ellipsoid = plant_ellipsoid(ident, args.check_set) if args.check_set else None
        c = design_for(ident.model, ident.noise_std_lpm, rules, limits, alternatives(ident),
                       ellipsoid)
        if args.out and c.check.passed:
            text = parameter_file(ident, c, args.node)
            check_node_parameters(text, args.node)
            write_atomically(args.out, text)
    except (ValueError, OSError) as exc:
        print(f'sprayer-commission: error: {exc}', file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({'identification': ident.as_dict(), 'params': c.params(),
                          'reasons': list(c.reasons), 'check': c.check.as_dict()}, indent=1))
    else:
        print('\n'.join([f'record {args.file}: {n}' for n in data.notes] + [report(ident, c)]))
        if args.out and c.check.passed:
            print(f'parameters written to {args.out}')
    return 0 if c.check.passed else 1


if __name__ == '__main__':
    raise SystemExit(main())
