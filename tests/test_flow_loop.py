"""The flow controller core in closed loop, without ROS: hold modes and bumpless switching."""

import numpy as np
import pytest

from sprayer_control.flow.controller import FLOW_CONTROLLER_PARAMS, FlowController
from sprayer_control.flow.gpc import GpcController
from sprayer_control.flow.solvers import make_solver
from sprayer_sim.loops.flow_loop import scenario_figures, simulate_flow_loop
from sprayer_sim.plants.flow import flow_rig_from_config
from sprayer_sim.scenarios.schedule import SEED_FLOW_SETPOINT_LPM


def run_with_switch(changes, switch_k, reset=False, steps=150, setpoint=15.0):
    """Duty sequence of a 15 l/min run where the tuning changes before step ``switch_k``."""
    ctrl = FlowController()
    plant, meter = flow_rig_from_config()
    duty, meas, out = ctrl.duty_pct, None, []
    for k in range(1, steps + 1):
        if k == switch_k and changes is not None:
            if reset:
                config = dict(ctrl.config)
                config.update(changes)
                ctrl = FlowController(config, u0_pct=duty)
                ctrl.gpc.reset(0.0)              # a rebuild that forgets the loop's past
            else:
                ctrl.reconfigure(changes)
        flow = plant.step(duty)
        step = ctrl.step(setpoint, meas)
        duty = step.duty_pct
        meas = meter.measure(flow).flow_lpm
        out.append(duty)
    return np.array(out)


@pytest.mark.parametrize('changes', [
    {'lambda': 5.0}, {'t_filter': (1.0, -0.8)}, {'nu': 5, 'n2': 30}, {'solver': 'pgs'},
    {'solver': 'gpad', 'gpad_alpha': 0.2}, {'delta': 1.0, 'n1': 2},
    {'model_b': (0.0, 0.0, 0.0, 0.003, 0.0002)},
    {'solver': 'psf_sat'}, {'solver': 'psf_incremental'}, {'solver': 'psf_output_mod'},
    {'solver': 'psf_output_mod', 'lambda': 5.0, 't_filter': (1.0, -0.8)},
])
def test_valid_changes_in_steady_state_are_bumpless(changes):
    base = run_with_switch(None, 0)
    switched = run_with_switch(changes, 100)
    assert np.max(np.abs(switched[:99] - base[:99])) == 0.0
    # In steady state the duty barely moves at the switch...
    assert abs(switched[99] - switched[98]) < 0.05
    # ...whereas a controller rebuilt without the loop's memory jumps.
    rebuilt = run_with_switch(changes, 100, reset=True)
    assert abs(rebuilt[99] - rebuilt[98]) > 1.0


def closed_loop(setpoint_from, steps=90):
    ctrl = FlowController()
    plant, meter = flow_rig_from_config()
    duty, meas, modes, duties = ctrl.duty_pct, None, [], []
    for k in range(steps):
        flow = plant.step(duty)
        step = ctrl.step(15.0 if k >= setpoint_from else None, meas)
        duty, meas = step.duty_pct, meter.measure(flow).flow_lpm
        modes.append(step.mode)
        duties.append(duty)
    return modes, np.array(duties)


def test_hold_until_a_setpoint_then_control_as_if_it_had_just_started():
    modes, duties = closed_loop(30)
    assert modes[0] == 'hold_no_measurement'
    assert set(modes[1:30]) == {'hold_no_setpoint'}
    assert set(modes[30:]) == {'control'}
    assert np.all(duties[:30] == 0.0)
    # The memory kept tracking the plant at rest: the response is the one of a controller
    # that had the setpoint from the first measurement on, 29 samples later.
    _, ref = closed_loop(0)
    np.testing.assert_allclose(duties[30:], ref[1:61], atol=1e-9)


def test_setpoint_is_clamped_to_the_configured_maximum():
    ctrl = FlowController({'max_setpoint_lpm': 40.0})
    step = ctrl.step(80.0, 0.0)
    assert step.setpoint_lpm == 40.0


@pytest.mark.parametrize('solver', ['exact', 'psf_sat'])
def test_a_non_finite_sample_is_refused_and_changes_nothing(solver):
    ctrl = FlowController({'solver': solver})
    for k in range(20):
        ctrl.step(20.0, 0.5 * k)
    gpc = ctrl.gpc
    u_before = gpc.u
    expected = FlowController({'solver': solver})
    for k in range(20):
        expected.step(20.0, 0.5 * k)
    for setpoint, flow in ((float('nan'), 10.0), (20.0, float('nan')), (20.0, float('inf'))):
        with pytest.raises(ValueError, match='finite'):
            ctrl.step(setpoint, flow)
    with pytest.raises(ValueError, match='finite'):
        gpc.hold(float('nan'))
    assert gpc.u == u_before
    # The refused samples left no trace: the next steps are those of an untouched controller.
    for k in range(10):
        assert ctrl.step(20.0, 10.0 + k).duty_pct == expected.step(20.0, 10.0 + k).duty_pct


@pytest.mark.parametrize('solver', ['exact', 'pgs', 'gpad', 'psf_sat'])
def test_the_warm_up_leaves_the_solver_as_built(solver):
    """prepare() runs a throwaway controller through both saturations: the controller's
    own steps are still exactly those of a GPC on a solver that never saw the warm-up."""
    ctrl = FlowController({'solver': solver})
    parts = ctrl.parts
    cold = GpcController(parts.design, parts.bounds,
                         make_solver(solver, parts.design.S, parts.bounds))
    rng = np.random.default_rng(3)
    for k in range(60):
        y = float(rng.uniform(0.0, 40.0))
        r = 60.0 if k < 30 else 5.0                      # both saturations
        assert ctrl.step(r, y).duty_pct == cold.step(r, y).u


def test_invalid_reconfiguration_leaves_the_controller_untouched():
    ctrl = FlowController()
    before = dict(ctrl.config)
    design = ctrl.parts.design
    for bad in ({'nu': 25}, {'lambda': -1.0}, {'t_filter': (1.0, -1.5)},
                {'u_min_pct': 50.0, 'u_max_pct': 10.0}, {'solver': 'osqp'},
                {'model_a': (1.0, float('nan'))}, {'gpad_alpha': 0.0},
                {'solver': 'psf_none'}):        # winds up: not offered on the valve
        with pytest.raises(ValueError):
            ctrl.reconfigure(bad)
        assert ctrl.config == before and ctrl.parts.design is design


@pytest.mark.parametrize('solver', ['exact', 'psf_sat'])
def test_a_law_longer_than_the_memory_is_refused_at_design_time(solver):
    with pytest.raises(ValueError, match='past samples'):
        FlowController({'solver': solver, 'model_b': [0.0] + [1e-3] * 300})


def test_core_seed_scenario_has_the_seed_shape():
    plant, meter = flow_rig_from_config()
    tr = simulate_flow_loop(FlowController(), plant, meter, SEED_FLOW_SETPOINT_LPM, 60.0)
    f = scenario_figures(tr)
    assert f['max_violation_pct'] == 0.0
    assert 0.0 < f['saturated_pct'] < 10.0              # Dv pinned at 100 % early on
    assert np.max(tr.duty_pct) == pytest.approx(100.0)
    assert abs(tr.flow_lpm[-1] - 15.0) < 0.01          # integral action: no offset
    assert abs(tr.flow_lpm[(tr.t_s > 38) & (tr.t_s < 42)] - 20.0).max() < 0.02
    assert {s.name for s in FLOW_CONTROLLER_PARAMS} >= {'lambda', 'delta', 'solver', 'e0'}


LAWS = ('exact', 'pgs', 'gpad', 'psf_sat', 'psf_incremental', 'psf_output_mod')


def seed_run(controller=None, changes=None):
    plant, meter = flow_rig_from_config()
    return simulate_flow_loop(FlowController(controller or {}), plant, meter,
                              SEED_FLOW_SETPOINT_LPM, 60.0, changes)


def test_explicit_laws_track_the_seed_scenario_like_the_constrained_gpc():
    exact = seed_run()
    for law in ('psf_sat', 'psf_incremental', 'psf_output_mod'):
        tr = seed_run({'solver': law})
        f = scenario_figures(tr)
        assert set(tr.status) == {'explicit', 'hold_no_measurement'}
        assert set(tr.iterations) == {0}
        assert f['max_violation_pct'] == 0.0 and np.max(tr.duty_pct) == pytest.approx(100.0)
        assert abs(f['iae_lpm_s'] / scenario_figures(exact)['iae_lpm_s'] - 1.0) < 0.05
        assert np.max(np.abs(tr.flow_lpm - exact.flow_lpm)) < 1.0
        assert abs(tr.flow_lpm[-1] - 15.0) < 0.01


def test_switching_the_law_at_every_step_stays_bumpless():
    """The law changes before every control step, cycling through every QP solver and
    explicit law, saturated or not: the duty never moves more in a step than the laws do
    on their own, and the loop tracks as well as they do."""
    alone = {law: seed_run({'solver': law}) for law in LAWS}
    changes = {0.3 * k - 0.01: {'solver': LAWS[k % len(LAWS)]} for k in range(1, 201)}
    tr = seed_run(changes=changes)
    assert set(tr.status) >= {'explicit', 'optimal'}
    largest_step = max(np.max(np.abs(np.diff(a.duty_pct))) for a in alone.values())
    assert np.max(np.abs(np.diff(tr.duty_pct))) <= largest_step + 1e-9
    iae = [scenario_figures(a)['iae_lpm_s'] for a in alone.values()]
    assert min(iae) <= scenario_figures(tr)['iae_lpm_s'] <= max(iae)
    assert np.all(np.abs(tr.duty_pct) <= 100.0) and abs(tr.flow_lpm[-1] - 15.0) < 0.01


def test_the_demo_timing_table_covers_every_run():
    """Structure only (no timing is asserted): every run of the demo is timed on every
    control step, and the table prints each with its ratio to the exact QP."""
    from sprayer_sim.demos.flow_demo import SEED_RUNS, time_steps, timing_table
    times = time_steps(repeats=1)
    assert list(times) == [label for label, _ in SEED_RUNS]
    for label, (t, solved) in times.items():
        assert t.shape == solved.shape == (199,) and np.all(t > 0.0)
        assert not (label.startswith('PSF') and solved.any())
    text = timing_table(times)
    assert all(label in text for label in times) and 'exact QP / this' in text
