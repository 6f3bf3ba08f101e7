"""The GPC given the reference ahead (preview): the same as without it when the future is
constant, the cost's minimiser when it is not, and earlier action on a known step."""

import math

import numpy as np
import pytest

from sprayer_control.flow.bounds import InputBounds
from sprayer_control.flow.controller import FlowController
from sprayer_control.flow.gpc import GpcController, GpcDesign, GpcTuning
from sprayer_control.flow.model import LOOP_DELAY, SEED_FLOW_MODEL
from sprayer_control.flow.solvers import make_solver
from sprayer_sim.plants.flow import FlowPlant

DESIGN_MODEL = SEED_FLOW_MODEL.with_delay(LOOP_DELAY)
TUNING = GpcTuning(n2=20, nu=3, lam=1.0, delta=15.0)


def controller(solver='exact', tuning=TUNING, bounds=InputBounds(-100.0, 100.0)):
    design = GpcDesign(DESIGN_MODEL, tuning)
    return GpcController(design, bounds, make_solver(solver, design.S, bounds))


def run(gpc, references, with_future, steps=150):
    """Closed loop on the seed plant; ``references[k]`` is the setpoint at step k."""
    plant = FlowPlant()
    n2 = gpc.design.tuning.n2
    y_meas, duty, flows = 0.0, 0.0, []
    for k in range(steps):
        flow = plant.step(duty)
        future = references[k + 1:k + 1 + n2] if with_future else None
        duty = gpc.step(references[k], y_meas, future).u
        y_meas = flow
        flows.append(flow)
    return np.array(flows)


@pytest.mark.parametrize('solver', ['exact', 'pgs', 'psf_sat', 'psf_incremental'])
def test_a_constant_future_gives_the_same_steps_as_none(solver):
    refs = np.where(np.arange(200) < 60, 15.0, 20.0)
    a = run(controller(solver), refs, with_future=False)
    constant = controller(solver)
    plant, y, duty, b = FlowPlant(), 0.0, 0.0, []
    for k in range(150):
        flow = plant.step(duty)
        duty = constant.step(refs[k], y, [refs[k]] * 20).u
        y = flow
        b.append(flow)
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-9)


def test_the_preview_step_minimises_the_cost_over_the_known_future():
    # Second method: the unconstrained GPC move is the least-squares minimiser of
    # δ||H1 Δu + f - w||² + λ||Δu||², f the free response from the predictor's P and Q.
    design = GpcDesign(DESIGN_MODEL, TUNING)
    rng = np.random.default_rng(3)
    du_past = rng.normal(0.0, 1.0, design.n_du)
    y_past = rng.normal(15.0, 0.5, design.n_y)
    w = np.linspace(14.0, 21.0, 20)
    a = design.a_vector(du_past, y_past, 0.0, w)
    du = -np.linalg.solve(design.S, a)
    h1 = design.H[:, :TUNING.nu]
    f = design.P @ du_past + design.Q @ y_past
    lhs = TUNING.delta * h1.T @ h1 + TUNING.lam * np.eye(TUNING.nu)
    expected = np.linalg.solve(lhs, TUNING.delta * h1.T @ (w - f))
    np.testing.assert_allclose(du, expected, rtol=1e-10, atol=1e-12)


def test_a_short_future_is_held_at_its_last_value():
    design = GpcDesign(DESIGN_MODEL, TUNING)
    np.testing.assert_array_equal(design.future_rows([16.0, 17.0]), [16.0] + [17.0] * 19)
    np.testing.assert_array_equal(design.future_rows(np.arange(30.0)), np.arange(20.0))
    shifted = GpcDesign(DESIGN_MODEL, GpcTuning(n1=3, n2=20, nu=3, lam=1.0, delta=15.0))
    assert shifted.future_rows(np.arange(20.0)).tolist() == list(np.arange(2.0, 20.0))


@pytest.mark.parametrize('solver', ['exact', 'psf_sat'])
def test_a_known_step_ahead_is_met_earlier_and_with_less_error(solver):
    refs = np.where(np.arange(260) < 120, 15.0, 20.0)
    blind = run(controller(solver), refs, with_future=False, steps=220)
    seeing = run(controller(solver), refs, with_future=True, steps=220)
    # Without preview nothing moves before the step; with it the flow starts rising.
    assert np.ptp(blind[100:120]) < 1e-3
    assert seeing[119] > blind[119] + 0.2
    after = slice(100, 220)
    iae = [float(np.sum(np.abs(refs[after] - f[after]))) for f in (blind, seeing)]
    assert iae[1] < 0.8 * iae[0], iae


def test_bad_futures_are_refused_and_leave_the_controller_as_it_was():
    gpc = controller()
    gpc.step(15.0, 0.0)
    u = gpc.u
    for bad in ([], [math.nan], [15.0, math.inf]):
        with pytest.raises(ValueError, match='future reference'):
            gpc.step(15.0, 1.0, bad)
        assert gpc.u == u
    flow = FlowController()
    with pytest.raises(ValueError, match='future setpoints'):
        flow.step(15.0, 1.0, future_lpm=[15.0, -1.0])
    step = flow.step(15.0, 1.0, future_lpm=[500.0])
    assert step.mode == 'control'
