"""``sprayer-gpc-design``: design a GPC and print its predictor and control-law matrices.

The model and tuning come from the flow controller's defaults, then a parameter YAML of the
flow node (``--params``), then the command-line options, each overriding the one before.
"""

import argparse
import json
import sys

import numpy as np
import yaml

from sprayer_control.flow_controller import design_from_config, FLOW_CONTROLLER_PARAMS
from sprayer_control.params import defaults

#: Command-line option -> flow_controller parameter.
_OPTIONS = {'a': 'model_a', 'b': 'model_b', 'delay': 'model_delay', 'n1': 'n1', 'n2': 'n2',
            'nu': 'nu', 'lam': 'lambda', 'delta': 'delta', 't': 't_filter',
            'ts': 'sample_time_s'}
_DESIGN_KEYS = set(_OPTIONS.values())


def _coefficients(text):
    try:
        values = [float(v) for v in text.split(',') if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected comma-separated numbers, got {text!r}')
    if not values:
        raise argparse.ArgumentTypeError('expected at least one coefficient')
    return tuple(values)


def parser():
    p = argparse.ArgumentParser(
        prog='sprayer-gpc-design', description=__doc__,
        epilog='Coefficient lists are comma-separated powers of z^-1 from z^0; write a list '
               'that starts with a minus sign as --b=-0.5,1.')
    p.add_argument('--params', metavar='YAML', help='parameter file of the flow node')
    p.add_argument('--node', default='flow_controller',
                   help='node section to read in --params (default: flow_controller)')
    p.add_argument('--a', type=_coefficients, help='A(z^-1), monic, e.g. 1,-1.467,0.2452,0.2222')
    p.add_argument('--b', type=_coefficients,
                   help='B(z^-1) from z^0, e.g. 0,0,0,0.00277,0.0001954')
    p.add_argument('--delay', type=int, help='extra delay d [samples]')
    p.add_argument('--n1', type=int, help='first predicted sample N1 (from k+1)')
    p.add_argument('--n2', type=int, help='last predicted sample N2')
    p.add_argument('--nu', type=int, help='control horizon Nu')
    p.add_argument('--lam', type=float, help='weight λ on Δu²')
    p.add_argument('--delta', type=float, help='weight δ on e²')
    p.add_argument('--t', type=_coefficients, help='T-filter from z^0, e.g. 1,-0.8')
    p.add_argument('--ts', type=float, help='sample time [s]')
    p.add_argument('--json', action='store_true', help='print a JSON object instead of text')
    return p


def _from_yaml(path, node):
    with open(path) as f:
        doc = yaml.safe_load(f) or {}
    for key in (node, '/' + node, '/**'):
        section = doc.get(key)
        if isinstance(section, dict) and 'ros__parameters' in section:
            params = section['ros__parameters'] or {}
            return {k: (tuple(v) if isinstance(v, list) else v) for k, v in params.items()
                    if k in _DESIGN_KEYS}
    raise ValueError(f'{path}: no "{node}: ros__parameters:" section')


def config_from_args(args):
    """The design parameters: defaults, then --params, then the options."""
    config = {k: v for k, v in defaults(FLOW_CONTROLLER_PARAMS).items() if k in _DESIGN_KEYS}
    if args.params:
        config.update(_from_yaml(args.params, args.node))
    for opt, key in _OPTIONS.items():
        value = getattr(args, opt)
        if value is not None:
            config[key] = value
    return config


def _labels(design):
    du = [f'du(k-{i})' for i in range(1, design.n_du + 1)]
    y = ['y(k)'] + [f'y(k-{i})' for i in range(1, design.n_y)]
    if design.filtered:
        du = [s.replace('du', 'du/T') for s in du]
        y = [s.replace('y', 'y/T', 1) for s in y]
    return du + y + ['r']


def _matrix(m, row_labels=None):
    lines = []
    for i, row in enumerate(np.atleast_2d(m)):
        label = f'{row_labels[i]:>10}  ' if row_labels else '    '
        lines.append(label + '  '.join(f'{v:12.6g}' for v in row))
    return '\n'.join(lines)


def report(design):
    """The design as readable text."""
    m, t = design.model, design.tuning
    poles = design.closed_loop_poles()
    rho = float(np.max(np.abs(poles)))
    c, f, g = design.polynomial_law()
    lines = [
        'GPC design',
        f'  model   A = {list(m.a)}',
        f'          B = {list(m.b)}  delay d = {m.delay}  Ts = {m.sample_time_s:g} s',
        f'          poles {np.round(m.poles(), 4).tolist()}',
        f'  tuning  N1 = {t.n1}  N2 = {t.n2}  Nu = {t.nu}  lambda = {t.lam:g}  '
        f'delta = {t.delta:g}  T = {list(t.t)}',
        f'  S = delta H1ᵀH1 + lambda I  ({t.nu}x{t.nu}):',
        _matrix(design.S),
        f'  Xᵀ  ({design.X.shape[1]}x{t.nu}; a = X [du_past; y_past; r]):',
        _matrix(design.X.T, _labels(design)),
        '  unconstrained law: du(k) = K [du_past; y_past; r], K =',
        _matrix(design.unconstrained_gain()[None, :]),
        f'  closed-loop poles with the design model: max |p| = {rho:.4f} '
        f'({"stable" if rho < 1 else "UNSTABLE"})',
        f'  integral action: g T(1) = {g * float(np.sum(t.t)):.6g}, '
        f'-F(1) = {-float(np.sum(f)):.6g} (equal: no steady-state offset)',
    ]
    return '\n'.join(lines)


def as_json(design):
    """The design as a JSON-able dict: S (Nu x Nu), X (Nu rows; columns du_past, y_past, r)."""
    out = design.as_dict()
    m, t = design.model, design.tuning
    out['model'] = {'a': list(m.a), 'b': list(m.b), 'delay': m.delay,
                    'sample_time_s': m.sample_time_s}
    out['tuning'] = {'n1': t.n1, 'n2': t.n2, 'nu': t.nu, 'lambda': t.lam, 'delta': t.delta,
                     't': list(t.t)}
    out['K'] = design.unconstrained_gain().tolist()
    out['closed_loop_poles'] = [[float(p.real), float(p.imag)]
                                for p in design.closed_loop_poles()]
    return out


def main(argv=None):
    """Entry point; returns the exit code (2 for invalid input)."""
    args = parser().parse_args(argv)
    try:
        design = design_from_config(config_from_args(args))
    except (ValueError, OSError) as exc:
        print(f'sprayer-gpc-design: error: {exc}', file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(as_json(design), indent=1))
    else:
        print(report(design))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
