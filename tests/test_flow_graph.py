"""The flow loop as separate nodes over real DDS topics on simulated time."""

import math

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

import msg_defs
from sprayer_control.flow.controller import FlowController
from sprayer_control.nodes.flow_controller import FlowControllerNode
from sprayer_sim.demos.flow_demo import (noise_table, plot, run_noise_experiment,
                                         run_seed_scenario, seed_table)
from sprayer_sim.harness.flow_graph import run_flow_graph
from sprayer_sim.harness.graph import SimGraph
from sprayer_sim.loops.flow_loop import noise_figures, scenario_figures, simulate_flow_loop
from sprayer_sim.nodes.flow_plant import FlowPlantNode
from sprayer_sim.plants.flow import flow_rig_from_config
from sprayer_sim.scenarios.schedule import SEED_FLOW_SETPOINT_LPM

#: Diagnostic status names of the nodes (msg_defs).
FLOW_STATUS = msg_defs.FLOW_CONTROLLER_DIAGNOSTIC.status_name('/flow_controller')


def core_reference(controller=None, plant=None, changes=None, duration_s=60.0):
    rig = flow_rig_from_config(plant or {})
    return simulate_flow_loop(FlowController(controller or {}), *rig, SEED_FLOW_SETPOINT_LPM,
                              duration_s, changes)


@pytest.fixture(scope='module')
def seed_runs():
    return run_seed_scenario()


@pytest.fixture(scope='module')
def noise_runs():
    return run_noise_experiment()


@pytest.mark.parametrize('controller, plant', [
    ({}, {}),
    # A plant that differs from the design model, a T-filter, PGS and a rate bound.
    ({'solver': 'pgs', 't_filter': (1.0, -0.8), 'du_max_pct': 20.0, 'du_min_pct': -20.0},
     {'model_b': (0.0, 0.0, 0.0, 0.0035, 0.0002), 'flowmeter_noise_std_lpm': 0.2}),
])
def test_graph_runs_in_lock_step_with_the_core_simulation(controller, plant):
    run = run_flow_graph(controller, plant)
    ref = core_reference(controller, plant)
    ts_ns = 300_000_000
    # One command per control instant, none lost or doubled.
    assert [s for s, _ in run.commands] == [k * ts_ns for k in range(1, 201)]
    assert run.missed == 0 and run.sim_s == pytest.approx(60.0)
    np.testing.assert_allclose(run.trace.duty_pct, ref.duty_pct, atol=1e-9)
    np.testing.assert_allclose(run.trace.flow_lpm, ref.flow_lpm, atol=1e-9)
    assert all(r.fresh for r in run.records[1:])       # every step had a new measurement


def test_seed_scenario_claims(seed_runs):
    fig = {label: scenario_figures(run.trace) for label, run in seed_runs.items()}
    exact = seed_runs['exact QP'].trace
    for label in ('PGS', 'GPAD a=1'):
        tr = seed_runs[label].trace
        # PGS and GPAD α=1 track like the exact QP.
        assert np.max(np.abs(tr.flow_lpm - exact.flow_lpm)) < 0.05
        assert abs(fig[label]['iae_lpm_s'] / fig['exact QP']['iae_lpm_s'] - 1.0) < 0.005
    # α = 0.2 spends less time saturated, at some cost in tracking (seed §6).
    assert fig['GPAD a=0.2']['saturated_pct'] < fig['exact QP']['saturated_pct']
    assert fig['GPAD a=0.2']['saturated_pct'] < fig['GPAD a=1']['saturated_pct']
    assert fig['GPAD a=0.2']['iae_lpm_s'] > 1.01 * fig['exact QP']['iae_lpm_s']
    for label, run in seed_runs.items():
        assert fig[label]['iterations_max'] <= 300
        assert run.missed == 0
        explicit = label.startswith('PSF')
        qp = {'optimal', 'converged', 'inexact'}       # never 'max_iter'
        assert set(run.trace.status) <= ({'explicit'} if explicit else qp) | \
            {'hold_no_measurement'}
        if explicit:
            # The explicit laws (seed 002) track like the constrained GPC on this scenario.
            assert fig[label]['iterations_max'] == 0
            assert abs(fig[label]['iae_lpm_s'] / fig['exact QP']['iae_lpm_s'] - 1.0) < 0.05


def test_every_published_command_is_within_bounds(seed_runs):
    for run in seed_runs.values():
        duties = np.array([d for _, d in run.commands])
        assert duties.size == 200
        assert np.all(np.isfinite(duties))
        assert np.all(np.abs(duties) <= 100.0)


def test_t_filter_reduces_the_command_variance_under_flowmeter_noise(noise_runs):
    plain = noise_figures(noise_runs['T = 1'].trace, 15.0)
    filt = noise_figures(noise_runs['T = 1 - 0.8 z^-1'].trace, 15.0)
    assert filt['duty_var_pct2'] < plain['duty_var_pct2'] / 3.0
    assert filt['flow_error_var_lpm2'] < plain['flow_error_var_lpm2']


def test_the_demo_prints_the_figures_of_the_runs_and_plots_them(seed_runs, noise_runs, tmp_path):
    """What ``make demo`` prints is what the runs measured: one row per solver with its
    IAE and its difference from the exact QP, the noise variances; and the PNG is written."""
    lines = seed_table(seed_runs).splitlines()[2:]
    assert len(lines) == len(seed_runs)
    for line, (label, run) in zip(lines, seed_runs.items()):
        assert line.startswith(f'{label:<11} ')
        iae, d_iae = line[11:].split()[:2]
        assert float(iae) == pytest.approx(scenario_figures(run.trace)['iae_lpm_s'], abs=5e-4)
        if label == 'exact QP':
            assert d_iae == '+0.00'
    noise = noise_table(noise_runs).splitlines()
    plain = noise_figures(noise_runs['T = 1'].trace, 15.0)
    assert float(noise[1].split()[-2]) == pytest.approx(plain['duty_var_pct2'], abs=5e-4)
    plot(seed_runs, noise_runs, tmp_path / 'flow.png')
    assert (tmp_path / 'flow.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_parameter_updates_in_a_running_graph():
    """An invalid update at 30 s changes nothing; a valid one at 36 s re-designs bumplessly,
    exactly as the core controller reconfigured between the same two steps."""
    results = {}

    def hook(graph, nodes):
        ctrl = nodes['controller']

        def observer(rec):
            if rec.t_ns == 30_000_000_000:
                results['bad'] = ctrl.set_parameters([Parameter('nu', value=25)])[0]
            if rec.t_ns == 36_000_000_000:
                results['good'] = ctrl.set_parameters_atomically(
                    [Parameter('lambda', value=5.0), Parameter('t_filter', value=[1.0, -0.8])])
        ctrl.step_observers.append(observer)

    run = run_flow_graph(on_built=hook)
    assert not results['bad'].successful and 'Nu must be in' in results['bad'].reason
    assert results['good'].successful
    ref = core_reference(changes={36.1: {'lambda': 5.0, 't_filter': (1.0, -0.8)}})
    np.testing.assert_allclose(run.trace.duty_pct, ref.duty_pct, atol=1e-9)
    k = int(round(36.1 / 0.3)) - 1
    assert abs(run.trace.duty_pct[k] - run.trace.duty_pct[k - 1]) < 0.05


def test_switching_to_the_explicit_laws_in_a_running_graph():
    """solver set at run time to psf_sat at 30 s, psf_output_mod at 45 s and back to exact
    at 51 s: the graph follows the core controller reconfigured between the same steps, and
    the duty does not jump at the switches."""
    switches = {30: 'psf_sat', 45: 'psf_output_mod', 51: 'exact'}
    results = []

    def hook(graph, nodes):
        ctrl = nodes['controller']

        def observer(rec):
            law = switches.get(rec.t_ns / 1e9)
            if law:
                results.append(ctrl.set_parameters([Parameter('solver', value=law)])[0])
        ctrl.step_observers.append(observer)

    run = run_flow_graph(on_built=hook)
    assert [r.successful for r in results] == [True] * 3
    ref = core_reference(changes={t + 0.1: {'solver': law} for t, law in switches.items()})
    np.testing.assert_allclose(run.trace.duty_pct, ref.duty_pct, atol=1e-9)
    status, duty = run.trace.status, run.trace.duty_pct
    exact = core_reference().duty_pct
    for t, law in switches.items():
        k = int(round((t + 0.3) / 0.3)) - 1                    # first step of the new law
        assert status[k] == ('optimal' if law == 'exact' else 'explicit')
        assert status[k - 1] == ('optimal' if t == 30 else 'explicit')
        # No bump: the duty moves at the switch as the loop that never switched does.
        assert abs((duty[k] - duty[k - 1]) - (exact[k] - exact[k - 1])) < 0.05


@pytest.mark.parametrize('name, value, reason', [
    ('nu', 25, 'Nu must be in'),
    ('lambda', -1.0, 'lambda'),
    ('t_filter', [1.0, -1.25], 'unit circle'),
    ('u_min_pct', 120.0, ''),
    ('solver', 'quadprog', 'must be one of'),
    ('solver', 'psf_none', 'must be one of'),
    ('gpad_alpha', 1.5, ''),
    ('model_a', [1.0, float('nan')], 'non-finite'),
    ('sample_time_s', 0.1, 'read-only'),
])
def test_invalid_parameters_are_rejected_over_the_parameter_service(name, value, reason):
    with SimGraph() as graph:
        ctrl = graph.add(FlowControllerNode, sim_time=False)
        client_node = graph.add(_ClientNode, sim_time=False)
        client = AsyncParameterClient(client_node, 'flow_controller')
        graph.spin_until(lambda: client.services_are_ready(), 10.0)
        before = dict(ctrl.controller.config)
        design = ctrl.controller.parts.design
        future = client.set_parameters([Parameter(name, value=value)])
        graph.spin_until(future.done, 10.0)
        result = future.result().results[0]
        assert not result.successful
        assert reason.lower() in result.reason.lower()
        assert ctrl.controller.config == before and ctrl.controller.parts.design is design
        # Consistency across parameters: u_min above u_max, set atomically.
        future = client.set_parameters_atomically(
            [Parameter('u_min_pct', value=50.0), Parameter('u_max_pct', value=10.0)])
        graph.spin_until(future.done, 10.0)
        assert not future.result().result.successful
        assert ctrl.controller.config == before


class _ClientNode(Node):
    def __init__(self, **kwargs):
        super().__init__('param_client', **kwargs)


def test_nodes_run_on_wall_time_without_a_clock():
    with SimGraph() as graph:
        rec = graph.record([msg_defs.FLOW_VALVE_COMMAND, msg_defs.DIAGNOSTICS])
        graph.add(FlowControllerNode, sim_time=False, params={'sample_time_s': 0.05})
        graph.add(FlowPlantNode, sim_time=False, params={'sample_time_s': 0.05})
        graph.spin_until(lambda: len(rec.messages[msg_defs.FLOW_VALVE_COMMAND.name]) >= 25, 20.0)
        stamps = np.array([s for s, _ in rec.messages[msg_defs.FLOW_VALVE_COMMAND.name]]) / 1e9
        assert stamps[0] > 1e9                 # wall-clock stamps, not simulated time
        assert 0.03 < np.median(np.diff(stamps)) < 0.08


@pytest.mark.parametrize('solver', ['gpad', 'psf_incremental'])
def test_diagnostics_report_solver_iterations_saturation_and_timing(solver):
    def hook(graph, nodes):
        hook.rec = graph.record([msg_defs.DIAGNOSTICS], name='diagnostics_recorder')
    run_flow_graph(controller={'solver': solver}, on_built=hook, duration_s=12.0)
    statuses = [st for _, msg in hook.rec.messages[msg_defs.DIAGNOSTICS.name] for st in msg.status
                if st.name == FLOW_STATUS]
    assert len(statuses) >= 10
    values = {kv.key: kv.value for kv in statuses[-1].values}
    for key in ('solver', 'iterations_mean', 'iterations_max', 'saturated_pct',
                'step_time_p50_us', 'step_time_max_us', 'duty_pct', 'flow_lpm'):
        assert key in values
    assert values['solver'].startswith(solver)
    if solver.startswith('psf'):
        assert values['iterations_max'] == '0' and values['solver_status'].startswith('explicit')
    assert statuses[0].level == DiagnosticStatus.WARN
    assert 'no flow measurement' in statuses[0].message
    assert statuses[-1].level == DiagnosticStatus.OK
    saturated = [float({kv.key: kv.value for kv in s.values}['saturated_pct'])
                 for s in statuses]
    assert max(saturated) > 0.0                      # Dv pinned at 100 % early on
    assert not math.isnan(float(values['flow_lpm']))
