"""PSO tuning of the full boom's four loops on the coupled linear model, a swarm at a time.

**The coupled model** (:class:`CoupledBoomModel`): the full boom of
``sprayer_sim/plants/full_boom.py`` linearised about rest on a flat field with the mount
still (the plant is linear there but for the valves' saturation), built here from
:mod:`sprayer_control.boom.model`'s blocks and the documented geometry (this package does
not import the simulator). States, in order: the lift cylinder's hydraulics ``Gh``; the roll
cylinder's ``Gh`` and the centre frame's roll (φ, φ') on its pendulum suspension,
``J φ'' = -c φ' - (k + m g l) φ + k x_roll / r_roll``; each wing (left, right): its
cylinder's ``Gh`` and seed 001's flexible boom ``Gb`` driven by ``x_wing + side r_ref φ /
Gb(0)`` (the frame's roll reaches the wing as the roll of its base). Every cylinder has
its inner P, ``v = Kph (x_ref - x)``. Heights at a lateral position y are
:func:`point_weights` ``@ (z_c, φ, x_left, x_right, Gb_left, Gb_right)``, the plant's
rigid rotations plus the cantilever's first-mode shape.

**What each loop measures**: with ``measurement='sensors'`` the controller's own
decomposition (:class:`~sprayer_control.boom.full_controller.ModeDecomposition`,
every sensor valid), ``e = D h + (I - D H) G x_cyl`` with h the sensors' heights and G the
cylinders' static gains; with ``measurement='modes'`` a perfect decomposition, each loop
its true mode (lift: the centre's height; roll: φ · half width; a wing: its height at the
reference point less the pivot's heave and the frame's rigid rotation). With
``frame_coupling=False`` the frame's roll does not reach the wings: in 'modes' every loop
is then a single-wing cascade of its own (a wing: exactly seed 001's loop).

**The controller**: per loop seed 001's outer PID ``Kp + Ki/s + Kd s/(Tf s + 1)`` on the
loop's error, the gains the controller's (:func:`~sprayer_control.boom.full_controller.
loop_configs`): the shared (kp, ki, kd) scaled by ``Gb(0) / g_k`` (g_k the mode's static
metres per metre of its cylinder), the roll's further by ``roll_gain_scale`` and the
wings' by ``wing_gain_scale``, at sensitivity 5; linear (the controller's slow bands of the
lift and the roll are not modelled: this is their full gain).

**The experiments and the criterion** (:class:`CoupledEvaluator`): four unit steps, one
into each loop's measured deviation (the surface it tracks rising by 1 m in its mode as the
loop sees it: a ground step, so the derivative on the measurement sees it as the seed's
derivative on the error does); the response of all four measured modes to each, exact on
a uniform grid through the closed loop's modal form, one batch of matrix products per chunk
of particles. For criterion c (IAE, ISE, ITAE or ITSE, seed 001's trapezoid rule), with
y_jk the response of mode j to the step of loop k, the cost of a gain set is

    J = Σ_j [c(1 - y_jj) + Σ_{k≠j} c(y_jk)] / c_j,ref  +  PENALTY x (loops missing their
                                                          requirements),

each mode's own step as the seed scores it plus what the other loops' steps do to it (the
coupling), relative to its own-step criterion at the start (``c_j,ref``: the single-wing
tuning's, so J = 4 plus the coupling there): the four loops weigh alike although the slow
roll's ITSE is a hundred times a wing's. The requirements are seed 001's Table 2 for the
lift and the wings and :data:`ROLL_REQUIREMENTS` for the roll; missing one costs
:data:`PENALTY` (seed 001 gives a cost of 1, worse than any tuning meeting them; here the
relative sum has no such bound); an unstable closed loop costs inf.

**The PSO** (:func:`tune_coupled`): seed 001's swarm (:class:`~sprayer_control.boom.tuning.
PsoSettings`: particles, iterations, c1, c2, inertia) over the parameters the node's YAML
can set, :data:`TUNED`: the shared outer (kp, ki, kd), ``roll_gain_scale`` and
``wing_gain_scale``, Tf fixed. Particle 0 of the first swarm is the start, the single-wing
tuning (default: the controller's own defaults, seed eq 4.2, 0.05 and 1), so the result
is never worse than it; the others are drawn uniformly within the bounds as the seed draws
them. Velocities are clamped per coordinate to ``v_max_fraction`` of its range.
"""

from dataclasses import dataclass, field
import time

import numpy as np

from sprayer_control.boom.analysis import (CRITERIA, figures_from_step, Requirements,
                                           step_responses, StepFigures)
from sprayer_control.boom.full_controller import (cylinder_gains, FULL_BOOM_PARAMS, LOOPS,
                                                  ModeDecomposition, outer_gain_scales)
from sprayer_control.boom.model import (balanced_state_space, boom_point_weights, FLEX_BOOM,
                                        LIFT_GAIN, PendulumSuspension, SEED_KPH, SEED_PID,
                                        SEED_REDUCED_HYDRAULICS)
from sprayer_control.boom.tuning import PsoSettings, swarm
from sprayer_control.common.params import merged

#: The parameters the coupled PSO tunes, as the full-boom controller's ParamSpec names them.
TUNED = ('kp', 'ki', 'kd', 'roll_gain_scale', 'wing_gain_scale')
#: Their default bounds: seed 001's for (kp, ki, kd), the roll scale's and the wings'.
LOWER = (0.0, 0.0, 0.0, 0.001, 0.3)
UPPER = (2.0, 3.0, 0.3, 0.2, 1.5)
#: Measurements a loop can have (module docstring).
MEASUREMENTS = ('sensors', 'modes')
#: The roll loop's requirements: seed 001's Table 2 with the times x ROLL_TIME_FACTOR. The
#: roll cylinder acts through the pendulum suspension (roll mode 0.154 Hz, damping 0.30),
#: which the outer PID's shape, shared with the wings, cannot speed up: with Table 4's ITSE
#: shape the roll settles (2 %) in 16.5 s at best, against the wing's 3.1 s, and 6 is the
#: least whole factor that shape meets (roll_gain_scale 0.0525-0.0575).
ROLL_TIME_FACTOR = 6.0
#: Cost of each loop that misses its requirements.
PENALTY = 1e6
#: The step responses' horizon [s] and grid points: 30 s for the roll to settle, at a 2 ms
#: step (the seed's is 1 ms over 10 s; 25 samples per period of the boom's 20.1 Hz mode).
T_END_S, N_POINTS = 30.0, 15001


def stretched(req, factor):
    """``req`` with its times multiplied by ``factor`` (the overshoot kept)."""
    return Requirements(req.rise_time_s * factor, req.overshoot_pct, req.peak_time_s * factor,
                        req.settling_time_s * factor)


ROLL_REQUIREMENTS = stretched(Requirements(), ROLL_TIME_FACTOR)


@dataclass(frozen=True)
class CoupledBoomGeometry:
    """The full-boom plant's documented geometry and suspension (its defaults).

    centre_width_m: rigid centre section, the wing pivots at ± half of it; wing_length_m:
    pivot to tip; reference_lever_m: pivot to seed 001's Gb point; lift_ratio: centre
    height per metre of lift cylinder; roll_lever_m: the roll cylinder's lever on the
    spring anchor [m]; suspension: the centre frame's pendulum suspension (its figures are
    read through as ``inertia_kg_m2``, ``spring_nm_rad``, ... below).
    """

    centre_width_m: float = 4.0
    wing_length_m: float = 10.0
    reference_lever_m: float = 7.0
    lift_ratio: float = 1.0
    roll_lever_m: float = 0.5
    suspension: PendulumSuspension = PendulumSuspension()

    def __post_init__(self):
        if not (self.centre_width_m >= 0 and self.wing_length_m > 0 and
                0 < self.reference_lever_m <= self.wing_length_m and self.roll_lever_m > 0
                and self.inertia_kg_m2 > 0 and self.stiffness_nm_rad > 0
                and self.lift_ratio != 0):
            raise ValueError(f'implausible boom geometry {self}')

    @property
    def half_width_m(self):
        return self.centre_width_m / 2.0 + self.wing_length_m

    inertia_kg_m2 = property(lambda self: self.suspension.inertia_kg_m2)
    mass_kg = property(lambda self: self.suspension.mass_kg)
    pendulum_length_m = property(lambda self: self.suspension.pendulum_length_m)
    spring_nm_rad = property(lambda self: self.suspension.spring_nm_rad)
    damping_nms_rad = property(lambda self: self.suspension.damping_nms_rad)
    gravity_m_s2 = property(lambda self: self.suspension.gravity_m_s2)
    #: k + m g l [N·m/rad].
    stiffness_nm_rad = property(lambda self: self.suspension.stiffness_nm_rad)

    @property
    def roll_gain_rad_m(self):
        """Static frame roll per metre of roll cylinder, k / ((k + m g l) r) [rad/m]."""
        return self.spring_nm_rad / (self.stiffness_nm_rad * self.roll_lever_m)

    def controller_config(self, sensor_y_m=None):
        """The full-boom controller's geometry parameters for this boom."""
        c = {'centre_width_m': self.centre_width_m, 'wing_length_m': self.wing_length_m,
             'reference_lever_m': self.reference_lever_m, 'lift_ratio': self.lift_ratio,
             'roll_gain_rad_m': self.roll_gain_rad_m, 'wing_gain': LIFT_GAIN}
        if sensor_y_m is not None:
            c['sensor_y_m'] = tuple(float(y) for y in sensor_y_m)
        return c


def point_weights(geometry, y_m):
    """Weights W (..., 6) of the boom's points at lateral positions ``y_m`` (...,) of a
    :class:`CoupledBoomGeometry` (:func:`~sprayer_control.boom.model.boom_point_weights`,
    the plant's too)."""
    g = geometry
    return boom_point_weights(y_m, g.centre_width_m, g.wing_length_m, g.reference_lever_m)


class CoupledBoomModel:
    """The full boom's linear model with its inner P loops (module docstring).

    geometry: :class:`CoupledBoomGeometry`; sensor_y_m: the sensors (default: both tips and
    the centre); hydraulics: every cylinder's ``Gh`` (num, den) [m/V] (default: seed 001's
    reduced, as the single-wing tuner uses); kph [V/m]; boom: each wing's ``Gb``;
    measurement: 'sensors' or 'modes'; frame_coupling: whether the frame's roll reaches the
    wings; ground_fit and end_share: the controller's ``ground_fit`` and
    ``width_fit_end_share`` (ModeDecomposition's, with 'sensors'); lift_ground_filter_s:
    the controller's ``lift_ground_filter_s`` [s] (with 'sensors', > 0: one more state, the
    first-order low-pass of the ground's part of the lift's measurement, ``f' = (e_lift -
    G_lift x_lift - f) / τ``, and the lift measures ``G_lift x_lift + f``; its band is
    taken as wide, the model's deviations small). :meth:`from_config` builds the model a
    controller configuration runs.

    Attributes: ``a`` (n, n), ``b_voltage`` (n, 4) the valve voltages' input [V] in
    :data:`~sprayer_control.boom.full_controller.LOOPS` order; ``c_state`` (6, n) the
    vector of :func:`point_weights`; ``c_cylinder`` (4, n) the cylinders' positions [m];
    ``c_modes`` (4, n) what each loop measures [m]; ``cylinder_gains`` (4,) G.
    """

    def __init__(self, geometry=CoupledBoomGeometry(), sensor_y_m=None,
                 hydraulics=SEED_REDUCED_HYDRAULICS, kph=SEED_KPH, boom=FLEX_BOOM,
                 measurement='sensors', frame_coupling=True, ground_fit='sensors',
                 end_share=0.0, lift_ground_filter_s=0.0):
        if measurement not in MEASUREMENTS:
            raise ValueError(f'measurement must be one of {MEASUREMENTS}, got {measurement!r}')
        g = geometry
        self.geometry, self.kph = g, float(kph)
        if sensor_y_m is None:
            sensor_y_m = (-g.half_width_m, 0.0, g.half_width_m)
        self.sensor_y_m = np.asarray(sensor_y_m, float)
        ah, bh, ch, dh = balanced_state_space(hydraulics)
        ab, bb, cb, db = balanced_state_space(boom)
        if np.any(dh) or np.any(db):
            raise ValueError('the hydraulics and the boom models must be strictly proper')
        nh, nb = ah.shape[0], ab.shape[0]
        # Offsets of the blocks: lift Gh, roll Gh, frame (φ, φ'), left (Gh, Gb), right.
        lift, roll, frame = 0, nh, 2 * nh
        wings = (2 * nh + 2, 3 * nh + 2 + nb)
        n = 4 * nh + 2 + 2 * nb
        a, bv = np.zeros((n, n)), np.zeros((n, 4))
        cyl = np.zeros((4, n))
        for k, off in enumerate((lift, roll) + wings):
            a[off:off + nh, off:off + nh] = ah
            bv[off:off + nh, k] = bh[:, 0]
            cyl[k, off:off + nh] = ch[0]
        j, c = g.inertia_kg_m2, g.damping_nms_rad
        a[frame, frame + 1] = 1.0
        a[frame + 1, frame] = -g.stiffness_nm_rad / j
        a[frame + 1, frame + 1] = -c / j
        a[frame + 1, roll:roll + nh] = g.spring_nm_rad / (j * g.roll_lever_m) * ch[0]
        state = np.zeros((6, n))
        state[0, lift:lift + nh] = g.lift_ratio * ch[0]
        state[1, frame] = 1.0
        base_roll = g.reference_lever_m / LIFT_GAIN if frame_coupling else 0.0
        for i, (side, off) in enumerate(zip((-1.0, 1.0), wings)):
            ob = off + nh
            a[ob:ob + nb, ob:ob + nb] = ab
            a[ob:ob + nb, off:off + nh] = bb @ ch
            a[ob:ob + nb, frame] = side * base_roll * bb[:, 0]
            state[2 + i, off:off + nh] = ch[0]
            state[4 + i, ob:ob + nb] = cb[0]
        self.a, self.b_voltage, self.c_state, self.c_cylinder = a, bv, state, cyl
        config = merged(FULL_BOOM_PARAMS, g.controller_config(self.sensor_y_m))
        self.cylinder_gains = np.asarray(cylinder_gains(config), float)
        if measurement == 'sensors':
            dec = ModeDecomposition(self.sensor_y_m, g.centre_width_m, g.wing_length_m,
                                    g.reference_lever_m, ground_fit, end_share)
            d, p = dec.matrices(np.ones(self.sensor_y_m.size, bool))
            if not dec.configured().all():
                raise ValueError('the sensors must serve all four loops')
            self.c_modes = d @ self.heights(self.sensor_y_m) + \
                p @ (self.cylinder_gains[:, None] * cyl)
            if lift_ground_filter_s > 0.0:
                self._filter_lift(float(lift_ground_filter_s))
        else:
            modes = np.zeros((4, n))
            modes[0] = state[0]
            modes[1] = g.half_width_m * state[1]
            for i, side in enumerate((-1.0, 1.0)):
                modes[2 + i] = state[4 + i] - side * g.reference_lever_m * \
                    (1.0 if frame_coupling else 0.0) * state[1]
            self.c_modes = modes

    @classmethod
    def from_config(cls, config, geometry=CoupledBoomGeometry(), **kw):
        """The model of the boom a full-boom controller's ``config`` (FULL_BOOM_PARAMS
        values by name, the rest its defaults) measures: its sensors, ground fit, the fit's
        end share and the lift's ground filter; ``kw`` as the constructor's."""
        c = merged(FULL_BOOM_PARAMS, dict(config))
        return cls(geometry, sensor_y_m=c['sensor_y_m'], ground_fit=c['ground_fit'],
                   end_share=c['width_fit_end_share'],
                   lift_ground_filter_s=c['lift_ground_filter_s'], **kw)

    def _filter_lift(self, tau_s):
        # The controller filters only the ground's part of the lift's deviation (its
        # cylinder's own share exact): one more state f, the low-pass of that part.
        n = self.a.shape[0]
        own = self.cylinder_gains[0] * self.c_cylinder[0]
        ground = self.c_modes[0] - own
        a = np.zeros((n + 1, n + 1))
        a[:n, :n] = self.a
        a[n, :n] = ground / tau_s
        a[n, n] = -1.0 / tau_s
        self.a = a
        self.b_voltage = np.vstack([self.b_voltage, np.zeros((1, 4))])
        self.c_state = np.hstack([self.c_state, np.zeros((6, 1))])
        self.c_cylinder = np.hstack([self.c_cylinder, np.zeros((4, 1))])
        modes = np.hstack([self.c_modes, np.zeros((4, 1))])
        modes[0, :n] = own
        modes[0, n] = 1.0
        self.c_modes = modes

    def heights(self, y_m):
        """(len(y), n): the heights [m] of the boom's points at ``y_m`` from the state."""
        return point_weights(self.geometry, np.atleast_1d(y_m)) @ self.c_state

    def with_inner_loops(self):
        """``(A, B)`` with every inner P closed: input the four cylinder references [m]."""
        return (self.a - self.kph * self.b_voltage @ self.c_cylinder,
                self.kph * self.b_voltage)


def loop_scales(model, roll_gain_scale, wing_gain_scale=1.0):
    """Per loop (:data:`LOOPS`), the outer gains' factor on the shared (kp, ki, kd), shape
    (P, 4): ``Gb(0) / g_k``, the roll's times ``roll_gain_scale`` (P,), the wings' times
    ``wing_gain_scale`` (P,), as :func:`~sprayer_control.boom.full_controller.loop_configs`
    at sensitivity 5."""
    return outer_gain_scales(model.cylinder_gains, np.atleast_1d(roll_gain_scale),
                             np.atleast_1d(wing_gain_scale))


@dataclass
class CoupledFigures:
    """Figures of P gain sets: ``loops``, one :class:`~sprayer_control.boom.analysis.
    StepFigures` per loop (shapes (P,)) of its own step (y_kk); ``coupling`` {criterion:
    (P, 4, 4)} the criterion of y_jk, mode j's response to loop k's step (0 on the
    diagonal); ``stable`` (P,)."""

    loops: tuple
    coupling: dict
    stable: np.ndarray

    def own(self, criterion):
        """(P, 4): each loop's criterion of its own step, c(1 - y_kk)."""
        return np.stack([getattr(f, criterion.upper()) for f in self.loops], axis=1)

    def missing(self, requirements):
        """(P, 4) bool: the loops that miss their requirements (one per loop)."""
        return ~np.stack([f.meets(r) for f, r in zip(self.loops, requirements)], axis=1)

    def cost(self, criterion, requirements, reference):
        """(P,): the coupled cost J (module docstring) with ``reference`` (4,) the modes'
        own-step criteria it is relative to; inf where unstable."""
        per_mode = self.own(criterion) + self.coupling[criterion].sum(axis=2)
        total = (per_mode / np.asarray(reference, float)).sum(axis=1) + \
            PENALTY * self.missing(requirements).sum(axis=1)
        return np.where(self.stable, total, np.inf)

    def row(self, criterion, requirements, reference, i=0):
        """Gain set ``i``'s figures as a dict: ``cost``, ``stable`` and per loop its
        StepFigures row, whether it meets its requirements and ``coupling`` {mode: the
        criterion of that mode's response to this loop's step}."""
        out = {'cost': float(self.cost(criterion, requirements, reference)[i]),
               'stable': bool(self.stable[i]), 'loops': {}}
        missing = self.missing(requirements)[i]
        for k, (name, f) in enumerate(zip(LOOPS, self.loops)):
            row = f.row(i)
            row.update(meets_requirements=not missing[k],
                       coupling={LOOPS[j]: float(self.coupling[criterion][i, j, k])
                                 for j in range(4) if j != k})
            out['loops'][name] = row
        return out


class CoupledEvaluator:
    """The coupled closed loop's step figures for batches of gain sets (module docstring).

    model: :class:`CoupledBoomModel`; t_end_s, n_points: the grid
    ``linspace(0, t_end_s, n_points)`` (:data:`T_END_S`, :data:`N_POINTS`; seed 001's is 10 s,
    10000); chunk: particles per batch
    of matrix products (bounds the memory: chunk x 16 x n_points doubles).
    """

    def __init__(self, model=None, t_end_s=T_END_S, n_points=N_POINTS, block=100,
                 chunk=50):
        self.model = model or CoupledBoomModel()
        self.t = np.linspace(0.0, t_end_s, n_points)
        self.dt = self.t[1] - self.t[0]
        self._a, self._b = self.model.with_inner_loops()
        self._c = self.model.c_modes
        self._block, self._chunk = block, chunk

    def closed_loop(self, kp, ki, kd, roll_gain_scale, wing_gain_scale, tf):
        """Closed-loop ``(A, B, C)``: A (P, n, n), B (P, n, 4) the four steps' input, C (4, n)
        the measured modes; the PID states (integral, filter) per loop after the plant's."""
        kp, ki, kd, rs, ws, tf = np.broadcast_arrays(*(
            np.atleast_1d(np.asarray(v, float))
            for v in (kp, ki, kd, roll_gain_scale, wing_gain_scale, tf)))
        scale = loop_scales(self.model, rs, ws)               # (P, 4)
        p = kp.size
        kp_l, ki_l, kd_l = (g[:, None] * scale for g in (kp, ki, kd))
        tf_l = np.broadcast_to(tf[:, None], (p, 4))
        ap, bp, cp = self._a, self._b, self._c
        n = ap.shape[0]
        dc = kp_l + kd_l / tf_l                               # (P, 4)
        a = np.zeros((p, n + 8, n + 8))
        a[:, :n, :n] = ap[None] - np.einsum('ik,pk,kj->pij', bp, dc, cp)
        a[:, :n, n:n + 4] = bp[None] * ki_l[:, None, :]
        a[:, :n, n + 4:] = -bp[None] * (kd_l / tf_l)[:, None, :]
        a[:, n:n + 4, :n] = -cp[None]
        a[:, n + 4:, :n] = -cp[None] / tf_l[:, :, None]
        idx = np.arange(4)
        a[:, n + 4 + idx, n + 4 + idx] = -1.0 / tf_l
        b = np.zeros((p, n + 8, 4))
        b[:, :n, :] = bp[None] * dc[:, None, :]
        b[:, n + idx, idx] = 1.0
        b[:, n + 4 + idx, idx] = 1.0 / tf_l
        c = np.hstack([cp, np.zeros((4, 8))])
        return a, b, c

    def step(self, kp, ki, kd, roll_gain_scale, wing_gain_scale, tf):
        """The 16 step responses, shape (P, 4, 4, n_points) (mode j, step of loop k), and the
        stability flags (P,)."""
        a, b, c = self.closed_loop(kp, ki, kd, roll_gain_scale, wing_gain_scale, tf)
        p = a.shape[0]
        y = np.empty((p, 4, 4, self.t.size))
        stable = np.zeros(p, bool)
        for lo in range(0, p, self._chunk):
            sl = slice(lo, lo + self._chunk)
            y[sl], stable[sl] = step_responses(a[sl], b[sl], c, self.dt, self.t.size,
                                               self._block)
        return y, stable

    def figures(self, kp, ki, kd, roll_gain_scale, wing_gain_scale, tf, criteria=CRITERIA):
        """:class:`CoupledFigures` of the gain sets (scalars or arrays (P,)); the costs not
        in ``criteria`` are NaN (the step figures are always computed). The responses are
        reduced to figures chunk by chunk, never held for the whole swarm."""
        a, b, c = self.closed_loop(kp, ki, kd, roll_gain_scale, wing_gain_scale, tf)
        parts = []
        for lo in range(0, a.shape[0], self._chunk):
            sl = slice(lo, lo + self._chunk)
            y, stable = step_responses(a[sl], b[sl], c, self.dt, self.t.size, self._block)
            parts.append(self._reduce(y, stable, criteria))
        loops = tuple(StepFigures(**{name: np.concatenate([getattr(part[0][k], name)
                                                           for part in parts])
                                     for name in StepFigures.__dataclass_fields__})
                      for k in range(4))
        coupling = {cr: np.concatenate([part[1][cr] for part in parts]) for cr in criteria}
        return CoupledFigures(loops, coupling, np.concatenate([part[2] for part in parts]))

    def _reduce(self, y, stable, criteria):
        # Each loop's own step to its StepFigures, the other twelve responses to the
        # criteria of the response itself (the deviation of a mode that should stay at 0).
        p = y.shape[0]
        loops = tuple(figures_from_step(self.t, y[:, k, k].copy(), stable, criteria=criteria)
                      for k in range(4))
        y[:, np.arange(4), np.arange(4)] = 0.0
        y[~stable] = 0.0
        f = y.reshape(p * 16, -1)
        coupling = {}
        for cr in criteria:
            e = np.abs(f) if cr in ('iae', 'itae') else f * f
            if cr in ('itae', 'itse'):
                e *= self.t
            coupling[cr] = (self.dt * (e.sum(axis=1) - 0.5 * (e[:, 0] + e[:, -1]))
                            ).reshape(p, 4, 4)
        return loops, coupling, stable


def seed_requirements(roll=ROLL_REQUIREMENTS, others=Requirements()):
    """Per loop (:data:`LOOPS`) the requirements: seed 001's Table 2, the roll's stretched."""
    return (others, roll, others, others)


@dataclass(frozen=True)
class CoupledSettings:
    """The coupled PSO's settings: ``pso`` seed 001's swarm (its bounds and requirements are
    not used), ``lower`` / ``upper`` the bounds of :data:`TUNED`, ``v_max_fraction`` the
    velocity clamp per coordinate as a fraction of its range, ``tf`` the derivative filter
    [s] (fixed), ``requirements`` one per loop."""

    pso: PsoSettings = field(default_factory=PsoSettings)
    lower: tuple = LOWER
    upper: tuple = UPPER
    v_max_fraction: float = 1.0
    tf: float = SEED_PID[3]
    requirements: tuple = field(default_factory=seed_requirements)

    def __post_init__(self):
        lo, hi = np.asarray(self.lower, float), np.asarray(self.upper, float)
        n = len(TUNED)
        if lo.shape != (n,) or hi.shape != (n,) or not np.all(np.isfinite(lo)) or \
                not np.all(np.isfinite(hi)) or np.any(lo >= hi) or np.any(lo < 0):
            raise ValueError(f'bounds must be {n} values ({", ".join(TUNED)}) with 0 <= lower '
                             f'< upper, got {self.lower}, {self.upper}')
        if not (self.v_max_fraction > 0 and self.tf > 0) or len(self.requirements) != 4:
            raise ValueError('v_max_fraction and tf must be > 0, and 4 requirements')


@dataclass
class CoupledResult:
    """Outcome of :func:`tune_coupled`: ``params`` {name: value} of :data:`TUNED` (the
    best), ``tf``; ``cost`` and ``start_cost`` (the start's); ``history`` best cost after
    each iteration; ``evaluations``; ``wall_s``; ``figures`` and ``start_figures``
    (:meth:`CoupledFigures.row` of the best and of the start); ``reference`` (4,) the
    start's own-step criteria J is relative to."""

    criterion: str
    params: dict
    tf: float
    cost: float
    start: dict
    start_cost: float
    history: list
    evaluations: int
    wall_s: float
    figures: dict
    start_figures: dict
    reference: tuple


def default_start():
    """The single-wing tuning as the controller ships it: seed eq 4.2 and its roll scale."""
    c = merged(FULL_BOOM_PARAMS, {})
    return {name: float(c[name]) for name in TUNED}


def tune_coupled(criterion, settings=CoupledSettings(), seed=0, start=None, evaluator=None,
                 progress=None):
    """Minimise the coupled cost J for ``criterion`` over :data:`TUNED`.

    start: {name: value} of :data:`TUNED` (default :func:`default_start`), particle 0 of the
    first swarm and the reference of J (ValueError if its closed loop is unstable);
    evaluator: a :class:`CoupledEvaluator` (default: the default boom); progress: optional
    ``(iteration, best_cost)`` callback. Seed 001's update (as
    :func:`~sprayer_control.boom.tuning.tune`): ``V = w V + c1 r1 (pbest - X) + c2 r2
    (gbest - X)``, w from w_max to w_min, V and X clamped per coordinate. Reproducible for
    a given seed.
    """
    if criterion not in CRITERIA:
        raise ValueError(f'criterion must be one of {CRITERIA}, got {criterion!r}')
    ev = evaluator or CoupledEvaluator()
    s, ps = settings, settings.pso
    start = dict(default_start(), **(start or {}))
    x0 = np.array([start[n] for n in TUNED], float)
    lo, hi = np.asarray(s.lower, float), np.asarray(s.upper, float)
    if np.any(x0 < lo) or np.any(x0 > hi):
        raise ValueError(f'the start {start} lies outside the bounds {s.lower}, {s.upper}')
    t0 = time.perf_counter()
    first = ev.figures(*x0, s.tf, criteria=(criterion,))
    if not first.stable[0]:
        raise ValueError(f'the start {start} gives an unstable closed loop')
    reference = first.own(criterion)[0]
    v_max = s.v_max_fraction * (hi - lo)
    rng = np.random.default_rng(seed)
    x = lo + (hi - lo) * rng.random((ps.particles, len(TUNED)))
    x[0] = x0
    v = (2.0 * rng.random((ps.particles, len(TUNED))) - 1.0) * v_max
    gbest, gbest_cost, history = swarm(
        lambda x: ev.figures(*x.T, s.tf, criteria=(criterion,)).cost(
            criterion, s.requirements, reference), x, v, lo, hi, v_max, ps, rng, progress)
    wall = time.perf_counter() - t0
    both = ev.figures(*np.stack([gbest, x0]).T, s.tf)
    rows = [both.row(criterion, s.requirements, reference, i) for i in (0, 1)]
    return CoupledResult(criterion, {n: float(g) for n, g in zip(TUNED, gbest)}, s.tf,
                         gbest_cost, {n: float(g) for n, g in zip(TUNED, x0)},
                         rows[1]['cost'], history, ps.particles * ps.iterations, wall,
                         rows[0], rows[1], tuple(float(r) for r in reference))
