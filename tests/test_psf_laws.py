"""The explicit laws (PSF with anti-windup, seed 002 §3.3) in the GpcController, against the
seed's algorithms written out in positional form, the exact QP and invariants."""

import copy
import math

import numpy as np
import pytest

from sprayer_control.flow.bounds import InputBounds
from sprayer_control.flow.gpc import GpcController, GpcDesign, GpcTuning
from sprayer_control.flow.model import PolySimulator, zoh_model
from sprayer_control.flow.psf import PsfStructure
from sprayer_control.flow.solvers import EXPLICIT_LAWS, make_solver


class PositionalPsf:
    """Second method: seed 002's Algorithms 3, 4 and 5 (and the PSF without anti-windup) as
    printed, in positional form ``u = C_eq e``, ``e = F r - F_r y``, from the structure's
    polynomials (T = 1). ``C_eq = 1 / A_c`` with ``A_c = 1 + ac_1 z^-1 + ...``."""

    def __init__(self, psf, bounds, law):
        self.fr, self.F, self.c = psf.fr, psf.F, psf.c
        self.ac = psf.ceq_den
        self.lo, self.hi, self.law = bounds.u_min, bounds.u_max, law
        self.y_mem = np.zeros(self.fr.size)          # y(k), y(k-1), ... (y* for Alg 5)
        self.u_mem = np.zeros(self.ac.size - 1)      # u(k-1), u(k-2), ...
        self.du_mem = np.zeros(self.c.size)          # Δu(k-1), ... (Alg 4: computed)
        self.u_applied = 0.0

    def sat(self, u):
        return min(max(u, self.lo), self.hi)

    def step(self, r, y):
        self.y_mem = np.roll(self.y_mem, 1)
        self.y_mem[0] = y
        e = self.F * r - self.fr @ self.y_mem                       # r_f - y_fr
        if self.law == 'psf_incremental':                           # Alg 4, C_eqsi eq 3.17
            du = e + self.c @ self.du_mem
            u = self.sat(self.u_applied + du)
            self.du_mem = np.roll(self.du_mem, 1)
            self.du_mem[0] = du
        else:
            past = self.ac[1:] @ self.u_mem
            u_ctrl = e - past                                       # eq 3.19 for u(k)
            u = self.sat(u_ctrl)
            if self.law == 'psf_output_mod' and u != u_ctrl:        # Alg 5
                e_star = u + past                                   # eq 3.25
                aux1 = self.fr[1:] @ self.y_mem[1:]
                self.y_mem[0] = (self.F * r - e_star - aux1) / self.fr[0]   # eq 3.26
            self.u_mem = np.roll(self.u_mem, 1)
            # Without anti-windup the controller keeps its own u (Alg 3 and 5: the clipped one).
            self.u_mem[0] = u_ctrl if self.law == 'psf_none' else u
        self.u_applied = u
        return u


def seed002_design(model, n, nu, lam, t=(1.0,)):
    d = model.delay
    return GpcDesign(model, GpcTuning(n2=d + n, nu=nu, lam=lam, delta=1.0, n1=d + 1, t=t))


UNSTABLE = zoh_model([3.433], [103.1, -1.0], 5.0, dead_time_s=20.0)
INTEGRATING = zoh_model([0.1], np.polymul(np.polymul([1.0, 0.0], [0.5, 1.0]),
                                          np.polymul([1.0, 1.0], [0.1, 1.0])), 2.0, 8.0)
CASES = {
    # (model, (N, Nu, λ), bounds, reference step, output disturbance step)
    'unstable': (UNSTABLE, (30, 20, 4.0), InputBounds(-1.0, 1.0), (22, 2.0), (70, 0.2)),
    'integrating': (INTEGRATING, (10, 10, 3.0), InputBounds(-math.inf, 1.0), (25, 2.0),
                    (125, -0.3)),
}


def loop(controller, model, ref, dist, steps=200):
    """Closed loop on the model itself: y(k) measured, u(k) applied over the next sample.

    ref, dist: (step index, amplitude) of a reference step and an output-disturbance step,
    or arrays of shape (steps,). Returns u, y and the controller's step results."""
    r = ref if not isinstance(ref, tuple) else np.where(np.arange(steps) >= ref[0], ref[1], 0.0)
    d = dist if not isinstance(dist, tuple) else \
        np.where(np.arange(steps) >= dist[0], dist[1], 0.0)
    plant = PolySimulator(model)
    u, y, results = np.zeros(steps), np.zeros(steps), []
    u_prev = 0.0
    for k in range(steps):
        y[k] = plant.step(u_prev) + d[k]
        res = controller.step(r[k], y[k])
        results.append(res)
        u_prev = getattr(res, 'u', res)
        u[k] = u_prev
    return u, y, results


def gpc(design, bounds, name):
    ctrl = GpcController(design, bounds, make_solver(name, design.S, bounds))
    ctrl.reset(0.0, 0.0)
    return ctrl


@pytest.mark.parametrize('case', sorted(CASES))
@pytest.mark.parametrize('law', EXPLICIT_LAWS)
def test_explicit_laws_are_the_seed_algorithms(case, law):
    model, tuning, bounds, ref, dist = CASES[case]
    design = seed002_design(model, *tuning)
    u, y, _ = loop(gpc(design, bounds, law), model, ref, dist)
    u_ref, y_ref, _ = loop(PositionalPsf(PsfStructure.from_design(design), bounds, law),
                           model, ref, dist)
    np.testing.assert_allclose(u, u_ref, atol=1e-9)
    np.testing.assert_allclose(y, y_ref, atol=1e-9)
    assert np.max(u) == pytest.approx(bounds.u_max)             # the bound was hit


def test_the_laws_differ_only_once_a_bound_is_active():
    """Until an input is clipped the explicit laws are one controller, and the constrained
    GPC is that controller too as long as its unconstrained optimum is feasible over the
    whole horizon (it anticipates a saturation the explicit laws only meet)."""
    model, tuning, bounds, ref, dist = CASES['unstable']
    design = seed002_design(model, *tuning)
    runs = {law: loop(gpc(design, bounds, law), model, ref, dist)
            for law in EXPLICIT_LAWS + ('exact',)}
    clipped = int(np.argmax([r.qp.violation > 0 for r in runs['psf_none'][2]]))
    qp_active = int(np.argmax([r.qp.iterations > 0 for r in runs['exact'][2]]))
    assert ref[0] <= qp_active <= clipped
    for law in EXPLICIT_LAWS:
        np.testing.assert_allclose(runs[law][0][:clipped], runs['psf_sat'][0][:clipped],
                                   atol=1e-12)
    np.testing.assert_allclose(runs['exact'][0][:qp_active], runs['psf_sat'][0][:qp_active],
                               atol=1e-9)
    assert np.max(np.abs(runs['psf_none'][0] - runs['psf_sat'][0])) > 0.1


@pytest.mark.parametrize('t_filter', [(1.0,), (1.0, -0.7)])
def test_with_nu_1_the_constrained_gpc_is_the_clipped_unconstrained_law(t_filter):
    """Nu = 1: the QP is one-dimensional and its solution is the clipped optimum, so Alg 3
    (psf_sat) and the exact QP are the same controller."""
    model = zoh_model([1.5], [1.05, 1.0], 0.15, dead_time_s=0.15)
    design = seed002_design(model, 10, 1, 0.5, t_filter)
    bounds = InputBounds(0.0, 1.0)
    k = np.arange(200)
    r = np.where((k >= 16) & (k < 120), 1.0, 0.0)              # up, then back to 0
    d = np.where(k >= 80, 0.2, 0.0)
    u_sat, _, _ = loop(gpc(design, bounds, 'psf_sat'), model, r, d, 200)
    u_qp, _, res = loop(gpc(design, bounds, 'exact'), model, r, d, 200)
    np.testing.assert_allclose(u_sat, u_qp, atol=1e-9)
    assert np.sum(u_qp[16:] == 1.0) > 1 and np.sum(u_qp[120:] == 0.0) > 1


@pytest.mark.parametrize('law', EXPLICIT_LAWS)
def test_explicit_laws_respect_amplitude_and_rate_bounds_and_report_like_a_solver(law):
    rng = np.random.default_rng(3)
    model = zoh_model([1.0], [1.0, 0.0, -1.0], 0.2, dead_time_s=1.0)       # seed §3.4.4
    design = seed002_design(model, 20, 20, 0.5, (1.0, -0.5))
    bounds = InputBounds(-1.5, 0.5, du_min=-0.2, du_max=0.3)
    ctrl = gpc(design, bounds, law)
    u_prev, clipped = 0.0, 0
    for _ in range(300):
        res = ctrl.step(rng.uniform(-3, 3), rng.normal(scale=2.0))
        assert -1.5 <= res.u <= 0.5 and -0.2 - 1e-12 <= res.u - u_prev <= 0.3 + 1e-12
        assert res.qp.status == 'explicit' and res.qp.iterations == 0
        assert res.qp.du.shape == (1,)
        asked = u_prev + res.qp.du[0]
        assert res.qp.violation == pytest.approx(bounds.violation(u_prev, asked))
        clipped += res.qp.violation > 0.0
        assert (res.qp.violation > 0.0) == (abs(asked - res.u) > 0.0)
        u_prev = res.u
    assert clipped > 10


def test_output_modification_works_in_the_filtered_domain():
    """With T != 1, Alg 5 changes the filtered y(k) so that K x* is the applied Δu: the
    memory stays consistent with the applied input, exactly like T = 1 (where the seed's
    eq 3.26 is checked above): a clipped step leaves psf_output_mod's next unclipped move
    equal to the unconstrained law's move from the modified memory."""
    model, tuning, bounds, ref, dist = CASES['unstable']
    design = seed002_design(model, *tuning, t=(1.0, -0.6))
    ctrl = gpc(design, bounds, 'psf_output_mod')
    k = design.unconstrained_gain()
    plant = PolySimulator(model)
    u_prev, checked = 0.0, 0
    for step in range(150):
        y = plant.step(u_prev)
        res = ctrl.step(2.0 if step >= 20 else 0.0, y)
        # The memories as the step used them: Δu up to k-1 (index 0 is the new one now).
        x = np.concatenate([ctrl._du.filt[1:design.n_du + 1], ctrl._y_mod.filt[:design.n_y],
                            [res.r]])
        assert k @ x == pytest.approx(res.du, abs=1e-9)      # K x* = applied Δu, always
        checked += res.qp.violation > 0.0
        u_prev = res.u
    assert checked > 3


def unconstrained_move(design, u, y, r):
    """K x from a recorded loop: x = applied Δu(k-1..), measured y(k..), r (T = 1)."""
    du = np.diff(np.r_[0.0, u])[::-1]                 # most recent first
    x = np.r_[du[:design.n_du], y[::-1][:design.n_y], r]
    return float(design.unconstrained_gain() @ x)


@pytest.mark.parametrize('before', ['exact', 'psf_none', 'psf_output_mod'])
def test_a_law_switched_in_finds_the_memory_of_the_applied_input(before):
    """After another law ran into saturation, psf_sat, psf_output_mod and (from any law but
    psf_none, whose own Δu it shares) psf_incremental start from the applied input: their
    first move is the unconstrained law's on the recorded applied Δu and measured y."""
    model, tuning, bounds, ref, dist = CASES['unstable']
    design = seed002_design(model, *tuning)
    ctrl = gpc(design, bounds, before)
    plant = PolySimulator(model)
    u, y = [], []
    for k in range(40):
        y.append(plant.step(u[-1] if u else 0.0))
        u.append(ctrl.step(2.0 if k >= 22 else 0.0, y[-1]).u)
    assert np.max(np.abs(u)) == 1.0                                 # it ran saturated
    y.append(plant.step(u[-1]))
    expected = unconstrained_move(design, np.array(u), np.array(y), 2.0)
    laws = EXPLICIT_LAWS if before != 'psf_none' else ('psf_sat', 'psf_output_mod')
    for law in laws:
        c = copy.deepcopy(ctrl)
        c.configure(design, bounds, make_solver(law, design.S, bounds))
        assert c.step(2.0, y[-1]).qp.du[0] == pytest.approx(expected, abs=1e-9), law


def test_output_modification_refuses_a_law_blind_to_the_current_output():
    model, tuning, bounds, _, _ = CASES['unstable']
    design = seed002_design(model, *tuning)

    class Blind(GpcDesign):
        def unconstrained_gain(self):
            k = super().unconstrained_gain()
            k[self.n_du] = 0.0
            return k

    blind = Blind(design.model, design.tuning)
    with pytest.raises(ValueError, match='y\\(k\\)'):
        GpcController(blind, bounds, make_solver('psf_output_mod', blind.S, bounds))
    GpcController(blind, bounds, make_solver('psf_sat', blind.S, bounds))   # fine


def test_unknown_law_and_mismatched_solver_are_refused():
    model, tuning, bounds, _, _ = CASES['unstable']
    design = seed002_design(model, *tuning)
    with pytest.raises(ValueError, match='psf_output_mod'):
        make_solver('psf_backcalc', design.S, bounds)
    with pytest.raises(ValueError, match='different bounds'):
        GpcController(design, bounds, make_solver('psf_sat', design.S, InputBounds(-2, 2)))


def test_the_controller_history_is_the_signal_and_its_1_over_t_filtering():
    """The ring buffer behind every memory, over several wrap-arounds and a T change."""
    from scipy.signal import lfilter
    from sprayer_control.flow.memory import SignalHistory
    rng = np.random.default_rng(9)
    x = rng.normal(size=700)
    t = np.array([1.0, -0.8, 0.15])
    h = SignalHistory(64)
    h.fill(0.0, t)
    for v in x:
        h.push(v, t)
    np.testing.assert_array_equal(h.raw, x[::-1][:64])
    np.testing.assert_allclose(h.filt, lfilter([1.0], t, x)[::-1][:64], atol=1e-12)
    h.shift_newest(0.5)
    assert h.raw[0] == x[-1] + 0.5 and h.filt[1] == pytest.approx(lfilter([1.0], t, x)[-2])
    t2 = np.array([1.0, -0.5])
    h.refilter(t2)
    np.testing.assert_array_equal(h.raw[1:], x[::-1][1:64])
    h.push(1.0, t2)
    assert h.filt[0] == pytest.approx(1.0 + 0.5 * h.filt[1])
