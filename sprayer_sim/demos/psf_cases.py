"""Seed 002's closed-loop case studies (§3.4) without ROS: PSF with anti-windup vs the GPC.

``python -m sprayer_sim.demos.psf_cases [--plot FILE.png]`` runs the stable, unstable and
integrating cases with the PSF without anti-windup, the three anti-windup laws and the
constrained GPC (exact QP), prints overshoot and settling times next to seed Tables 3.1-3.3,
and runs the special unstable case of §3.4.4, where only Alg 3 (saturation) keeps the plant
under control.

Conventions (those that reproduce the seed's tables): the controller is designed on the
ZOH-sampled model with N1 = d + 1, N2 = d + N, δ = 1 and an unknown future reference; at
t_k it reads y(k) (the plant output plus the output disturbance) and the plant then gets
the clipped u(k) over [t_k, t_k+1); the plant is the continuous transfer function driven
through a zero-order hold, sampled exactly; everything starts at rest at 0. Overshoot is
the largest excursion of the sampled y beyond the reference step, in % of it, before the
disturbance; settling is the first sample after the last one outside ±5 % of the final
value (the reference), counted from the event.
"""

import argparse
from dataclasses import dataclass, field
import math

import numpy as np
from scipy import signal

from sprayer_control.common.figures import save_figure, subplots
from sprayer_control.flow.bounds import InputBounds
from sprayer_control.flow.gpc import GpcController, GpcDesign, GpcTuning
from sprayer_control.flow.model import zoh_model
from sprayer_control.flow.solvers import make_solver

#: The controllers compared, in the seed's order, and their labels.
CONTROLLERS = ('psf_none', 'psf_sat', 'psf_incremental', 'psf_output_mod', 'exact')
LABELS = {'psf_none': 'PSF', 'psf_sat': 'PSF+AW/Sat', 'psf_incremental': 'PSF+AW/Incremental',
          'psf_output_mod': 'PSF+AW/Output-mod', 'exact': 'GPC (exact QP)'}
#: |y| beyond this means the loop diverged (the run stops there).
DIVERGED = 1e6


@dataclass(frozen=True)
class Continuous:
    """``num(s)/den(s) e^(-dead_time_s s)``, coefficients in descending powers of s."""

    num: tuple
    den: tuple
    dead_time_s: float = 0.0


@dataclass(frozen=True)
class PsfCase:
    """One case study.

    model: the design model; plant: what the loop runs (the model itself unless the seed
    says otherwise); n, nu, lam: seed tuning N, Nu, λ (δ = 1); u_min, u_max: input bounds;
    reference step ``ref_amp`` at ``ref_time_s`` and output-disturbance step ``dist_amp``
    at ``dist_time_s``; duration_s; seed: the seed's table {controller: (overshoot %,
    settling reference s, settling disturbance s)}, None for an entry it does not give.
    """

    name: str
    title: str
    sample_time_s: float
    model: Continuous
    plant: Continuous
    n: int
    nu: int
    lam: float
    u_min: float
    u_max: float
    ref_time_s: float
    ref_amp: float
    dist_time_s: float
    dist_amp: float
    duration_s: float
    seed: dict = field(default_factory=dict)

    def design_model(self):
        """The ZOH-sampled design model (a PolyModel)."""
        m = self.model
        return zoh_model(m.num, m.den, self.sample_time_s, m.dead_time_s)

    def design(self, lam=None):
        """The GpcDesign: N1 = d + 1, N2 = d + N, Nu, λ (or ``lam``), δ = 1."""
        model = self.design_model()
        d = model.delay
        return GpcDesign(model, GpcTuning(n2=d + self.n, nu=self.nu,
                                          lam=self.lam if lam is None else lam,
                                          delta=1.0, n1=d + 1))

    def bounds(self):
        """The input bounds."""
        return InputBounds(self.u_min, self.u_max)


def _poly(*factors):
    out = np.array([1.0])
    for f in factors:
        out = np.polymul(out, f)
    return tuple(out.tolist())


#: Seed 002 §3.4.1, Table 3.1: model 1.5 e^-0.15s / (1.05 s + 1), real plant
#: (30 s + 2) / ((20 s + 1)(s + 1)(0.1 s + 1)²), Ts = 0.15 s, u in [0, 1].
STABLE = PsfCase(
    'stable', 'stable case: model 1.5 e^-0.15s/(1.05s+1), plant (30s+2)/((20s+1)(s+1)'
    '(0.1s+1)^2), Ts 0.15 s, N=Nu=10, lambda=0.5, u in [0, 1]; r 1.0 at 2.4 s, '
    'disturbance 0.2 at 12 s', 0.15,
    Continuous((1.5,), (1.05, 1.0), 0.15),
    Continuous((30.0, 2.0), _poly([20.0, 1.0], [1.0, 1.0], [0.1, 1.0], [0.1, 1.0])),
    10, 10, 0.5, 0.0, 1.0, 2.4, 1.0, 12.0, 0.2, 24.0,
    {'psf_none': (21.7, 2.7, 1.3), 'psf_sat': (2.5, 1.3, 0.4),
     'psf_incremental': (1.9, 1.3, 0.9), 'psf_output_mod': (8.0, 1.7, 1.0),
     'exact': (2.5, 1.3, 0.4)})

#: §3.4.2, Table 3.2: Cholette reactor 3.433 e^-20s / (103.1 s - 1), Ts = 5 s, |u| <= 1.
UNSTABLE = PsfCase(
    'unstable', 'unstable case: 3.433 e^-20s/(103.1s-1), Ts 5 s, N=30, Nu=20, lambda=4, '
    '|u| <= 1; r 2.0 at 110 s, disturbance 0.2 at 350 s', 5.0,
    Continuous((3.433,), (103.1, -1.0), 20.0), Continuous((3.433,), (103.1, -1.0), 20.0),
    30, 20, 4.0, -1.0, 1.0, 110.0, 2.0, 350.0, 0.2, 600.0,
    # The seed prints 3.1 % for Sat and GPC; the verified recomputation is 3.3 % (docs/seeds.md).
    {'psf_none': (11.3, 120.0, 90.0), 'psf_sat': (3.1, 80.0, 30.0),
     'psf_incremental': (2.3, 90.0, 90.0), 'psf_output_mod': (7.4, 115.0, 80.0),
     'exact': (3.1, 80.0, 30.0)})

_INTEGRATING = Continuous((0.1,), _poly([1.0, 0.0], [0.5, 1.0], [1.0, 1.0], [0.1, 1.0]), 8.0)
#: §3.4.3, Table 3.3: 0.1 e^-8s / (s (0.5 s + 1)(s + 1)(0.1 s + 1)), Ts = 2 s, u <= 1.
INTEGRATING = PsfCase(
    'integrating', 'integrating case: 0.1 e^-8s/(s(0.5s+1)(s+1)(0.1s+1)), Ts 2 s, N=Nu=10, '
    'lambda=3, u <= 1; r 2.0 at 50 s, disturbance -0.3 at 250 s', 2.0,
    _INTEGRATING, _INTEGRATING, 10, 10, 3.0, -math.inf, 1.0, 50.0, 2.0, 250.0, -0.3, 500.0,
    {'psf_none': (16.9, 52.0, 36.0), 'psf_sat': (2.9, 32.0, 12.0),
     'psf_incremental': (2.0, 38.0, 38.0), 'psf_output_mod': (10.9, 46.0, 30.0),
     'exact': (2.9, 32.0, 12.0)})

_SPECIAL = Continuous((1.0,), (1.0, 0.0, -1.0), 1.0)
#: §3.4.4: e^-s / (s² - 1), Ts = 0.2 s, u in [-1.5, 0.5], N = Nu = 20, λ = 0.1. The seed
#: quotes only the GPC (4.6 %, settling 8.2 s) and Alg 3 (16.6 %, 10.2 s), settling
#: counted from t = 0; the other laws "could not control the plant".
SPECIAL = PsfCase(
    'special', 'special unstable case: e^-s/(s^2-1), Ts 0.2 s, N=Nu=20, lambda=0.1, u in '
    '[-1.5, 0.5]; r 1.0 at 5 s, disturbance 0.2 at 15 s', 0.2,
    _SPECIAL, _SPECIAL, 20, 20, 0.1, -1.5, 0.5, 5.0, 1.0, 15.0, 0.2, 40.0,
    {'psf_sat': (16.6, 10.2 - 5.0, None), 'exact': (4.6, 8.2 - 5.0, None)})

CASES = {c.name: c for c in (STABLE, UNSTABLE, INTEGRATING, SPECIAL)}


class ZohPlant:
    """A continuous plant driven through a zero-order hold, sampled exactly.

    ``step(u)`` holds ``u`` over one period and returns the output at the next sample.
    The dead time must be a whole number of periods (it is in every seed case).
    """

    def __init__(self, plant, sample_time_s):
        a, b, c, d = signal.tf2ss(plant.num, plant.den)
        if np.any(d != 0.0):
            raise ValueError('the plant must be strictly proper')
        self._ad, self._bd, self._c, _, _ = signal.cont2discrete((a, b, c, d), sample_time_s,
                                                                 method='zoh')
        delay = plant.dead_time_s / sample_time_s
        if abs(delay - round(delay)) > 1e-9:
            raise ValueError('the plant dead time must be a whole number of samples')
        self._queue = [0.0] * int(round(delay))
        self._x = np.zeros((a.shape[0], 1))

    @property
    def output(self):
        """The plant output now."""
        return float((self._c @ self._x)[0, 0])

    def step(self, u):
        self._queue.append(float(u))
        self._x = self._ad @ self._x + self._bd * self._queue.pop(0)
        return self.output


@dataclass
class CaseRun:
    """One closed loop: samples at t_s [s] of r, y (measured: plant + disturbance), u
    (applied), u_law (the controller's own input: the unclipped one of the PSF without
    anti-windup, else u); diverged: the loop left |y| < DIVERGED (the run stops there,
    later samples are NaN)."""

    case: PsfCase
    controller: str
    t_s: np.ndarray
    r: np.ndarray
    y: np.ndarray
    u: np.ndarray
    u_law: np.ndarray
    diverged: bool


def run_case(case, controller, lam=None):
    """Run ``case`` with ``controller`` (one of :data:`CONTROLLERS`); return a CaseRun.

    lam: another λ for the design (seed §3.4.4 also tries λ = 0.5).
    """
    design, bounds = case.design(lam), case.bounds()
    ctrl = GpcController(design, bounds, make_solver(controller, design.S, bounds))
    ctrl.reset(0.0, 0.0)
    plant = ZohPlant(case.plant, case.sample_time_s)
    steps = int(round(case.duration_s / case.sample_time_s)) + 1
    t = np.arange(steps) * case.sample_time_s
    eps = 1e-9 * case.sample_time_s
    r = np.where(t >= case.ref_time_s - eps, case.ref_amp, 0.0)
    dist = np.where(t >= case.dist_time_s - eps, case.dist_amp, 0.0)
    y, u, u_law = (np.full(steps, np.nan) for _ in range(3))
    y_plant, diverged = plant.output, False
    for k in range(steps):
        y[k] = y_plant + dist[k]
        res = ctrl.step(r[k], y[k])
        u[k] = res.u
        u_law[k] = u[k] - res.du + res.qp.du[0]
        if not abs(y[k]) < DIVERGED:
            diverged = True
            break
        y_plant = plant.step(u[k])
    return CaseRun(case, controller, t, r, y, u, u_law, diverged)


def settling_time(t_s, y, t0_s, t1_s, final, band=0.05):
    """Settling after an event at t0_s, within [t0_s, t1_s): the first sample after the last
    one outside ±band·|final| of ``final``, minus t0_s [s]; 0 if none is outside, inf if the
    last one is."""
    eps = 1e-9 * max(1.0, abs(t0_s))
    keep = (t_s >= t0_s - eps) & (t_s < t1_s - eps)
    tt, yy = t_s[keep], y[keep]
    outside = np.nonzero(np.abs(yy - final) > band * abs(final))[0]
    if outside.size == 0:
        return 0.0
    if outside[-1] + 1 >= tt.size:
        return math.inf
    return float(tt[outside[-1] + 1] - t0_s)


def figures(run):
    """(overshoot %, settling after the reference step s, settling after the disturbance s)
    of a run; NaN for a diverged one."""
    c = run.case
    if run.diverged:
        return (math.nan, math.nan, math.nan)
    t, y = run.t_s, run.y
    eps = 1e-9 * c.sample_time_s
    before = (t >= c.ref_time_s - eps) & (t < c.dist_time_s - eps)
    peak = np.max(y[before] * np.sign(c.ref_amp))
    overshoot = 100.0 * (peak - abs(c.ref_amp)) / abs(c.ref_amp)
    return (overshoot, settling_time(t, y, c.ref_time_s, c.dist_time_s, c.ref_amp),
            settling_time(t, y, c.dist_time_s, math.inf, c.ref_amp))


def run_all(case, lam=None):
    """{controller: CaseRun} for every controller of :data:`CONTROLLERS`."""
    return {name: run_case(case, name, lam) for name in CONTROLLERS}


def _fmt(v, width, decimals):
    if v is None:
        text = '-'
    elif math.isnan(v):
        text = 'diverged'
    else:
        text = f'{v:.{decimals}f}'
    return text.rjust(width)


def table(case, runs):
    """The case's table, measured next to the seed's values, as text."""
    lines = [case.title,
             f'{"technique":<20} {"overshoot %":>16} {"settling ref s":>18} '
             f'{"settling dist s":>18}',
             f'{"":<20} {"measured":>9} {"seed":>6} {"measured":>10} {"seed":>7} '
             f'{"measured":>10} {"seed":>7}']
    for name, run in runs.items():
        got, seed = figures(run), case.seed.get(name, (None, None, None))
        if case is SPECIAL and not run.diverged:
            # The seed quotes this case's settling from t = 0.
            got = (got[0], got[1] + case.ref_time_s, got[2])
            seed = (seed[0], None if seed[1] is None else seed[1] + case.ref_time_s, None)
        lines.append(f'{LABELS[name]:<20} {_fmt(got[0], 9, 2)} {_fmt(seed[0], 6, 1)} '
                     f'{_fmt(got[1], 10, 2)} {_fmt(seed[1], 7, 1)} '
                     f'{_fmt(got[2], 10, 2)} {_fmt(seed[2], 7, 1)}')
    if case is SPECIAL:
        lines.append('(settling of the reference counted from t = 0, as the seed does)')
    return '\n'.join(lines)


def plot(all_runs, path):
    """y and u of every controller per case (seed Figs 3.7-3.16), one PNG."""
    fig, axes = subplots(len(all_runs), 2, figsize=(13, 3.2 * len(all_runs)))
    for row, runs in zip(np.atleast_2d(axes), all_runs.values()):
        for name, run in runs.items():
            row[0].plot(run.t_s, run.y, label=LABELS[name])
            row[1].step(run.t_s, run.u, where='post', label=LABELS[name])
        case = next(iter(runs.values())).case
        row[0].plot(run.t_s, run.r, 'k--', lw=0.8, label='reference')
        # Diverged runs leave the axes: scale them to the runs that stayed bounded.
        kept = np.concatenate([r.y for r in runs.values() if not r.diverged] + [run.r])
        lo, hi = float(np.min(kept)), float(np.max(kept))
        margin = 0.15 * (hi - lo)
        row[0].set(title=case.title, ylabel='y', ylim=(lo - margin, hi + margin))
        row[0].title.set_fontsize(8)
        row[1].set(ylabel='u applied')
        for ax in row:
            ax.set_xlabel('t [s]')
    save_figure(fig, path, dpi=100)


def main(argv=None):
    """Entry point of ``python -m sprayer_sim.demos.psf_cases``; returns 0."""
    p = argparse.ArgumentParser(prog='python -m sprayer_sim.demos.psf_cases', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--plot', metavar='PNG', help='also write the responses to PNG')
    args = p.parse_args(argv)
    all_runs = {}
    for case in CASES.values():
        all_runs[case.name] = run_all(case)
        print(table(case, all_runs[case.name]) + '\n')
    if args.plot:
        plot(all_runs, args.plot)
        print(f'plot: {args.plot}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
