"""The benchmark's own logic: tables, goals, problem sets, peers, probes. No timing is
asserted here: the timing goals live in ``make bench`` only."""

import math

import numpy as np
import pytest
import rclpy
from rclpy.context import Context

from bench import graph_bench, node_proc, pso_bench, qp_bench, suite_bench
from bench.report import exit_code, fmt, Goal, goal_table, ratio, stats_us, table
import msg_defs
from sprayer_control.boom.analysis import CascadeEvaluator
from sprayer_control.flow.solvers import make_solver
from sprayer_sim.harness.graph import pick_domain_id
from sprayer_sim.harness.lockstep import LockstepSchedule


def test_stats_and_ratio():
    s = stats_us([1e-6, 2e-6, 3e-6])
    assert s['p50'] == pytest.approx(2.0) and s['max'] == pytest.approx(3.0) and s['n'] == 3
    assert math.isnan(stats_us([])['p50'])
    assert ratio(30.0, 10.0) == 3.0
    assert math.isnan(ratio(1.0, 0.0)) and math.isnan(ratio(float('nan'), 1.0))


def test_table_aligns_columns_and_rejects_ragged_rows():
    text = table([['name', 'a'], ['', 'us']], [('x', 1.25), ('longer', None)], digits=[0, 2])
    lines = text.splitlines()
    assert len({len(line) for line in lines[:1] + lines[2:]}) == 1
    assert lines[2].endswith('1.25') and lines[3].endswith('-')
    with pytest.raises(ValueError):
        table(['a', 'b'], [(1,)])
    assert fmt(1e-9, 2) == '1.0e-09' and fmt(True) == 'yes' and fmt(float('inf')) == 'inf'


def test_goals_and_exit_code():
    at_most = Goal('g', 3.0, 5.0, 'us')
    at_least = Goal('h', 3.0, 5.0, 'x', kind='at_least')
    nan = Goal('n', float('nan'), 5.0)
    assert at_most.met and not at_least.met and not nan.met
    assert exit_code([at_most]) == 0 and exit_code([at_most, at_least]) == 1
    text = goal_table([at_most, at_least])
    assert 'MISSED' in text and '<= 5 us' in text and '>= 5 x' in text
    with pytest.raises(ValueError):
        Goal('bad', 1.0, 1.0, kind='equal')


def test_problem_set_mixes_the_seed_scenario_a_random_run_and_random_states():
    design, bounds, a, u, source = qp_bench.record_problems(n=400)
    assert a.shape == (400, design.tuning.nu) and u.shape == (400,)
    assert set(source) == {'seed scenario', 'random run', 'random state'}
    assert np.sum(source == 'seed scenario') == 199        # every QP of the 60 s scenario
    exact = make_solver('exact', design.S, bounds)
    active = np.array([exact.solve(a[i], u[i]).iterations > 0 for i in range(400)])
    assert 0 < active.sum() < 400
    assert np.all((u >= bounds.u_min) & (u <= bounds.u_max))


def test_every_installed_peer_solves_the_same_qp_as_the_exact_solver():
    design, bounds, a, u, _ = qp_bench.record_problems(n=260)
    box = qp_bench.BoxQp(design.S, bounds)
    peers = qp_bench.peers(box)
    assert 'daqp.solve' in peers                            # a runtime dependency
    exact = make_solver('exact', design.S, bounds)
    for name, (call, to_v) in peers.items():
        with qp_bench._quiet_stdout():
            got = [box.D @ to_v(call(a[i], u[i])) for i in range(0, 260, 13)]
        want = [exact.solve(a[i], u[i]).du for i in range(0, 260, 13)]
        assert np.max(np.abs(np.array(got) - np.array(want))) < qp_bench.TOLERANCE, name


def test_the_per_particle_path_computes_the_batch_figures():
    ev = CascadeEvaluator()
    f = pso_bench.per_particle(0.37, 0.25, 0.101, 0.174, ev.t)
    g = ev.figures(0.37, 0.25, 0.101, 0.174)
    for c in ('IAE', 'ISE', 'ITAE', 'ITSE', 'overshoot_pct', 'settling_time_s'):
        assert getattr(f, c)[0] == pytest.approx(getattr(g, c)[0], rel=1e-5, abs=1e-9), c


def test_combined_clock_covers_both_loops_with_a_step_dividing_every_period():
    p = graph_bench.combined_clock_params(60.0)
    schedule = LockstepSchedule(p['step_s'], dict(zip(p['lockstep_topics'],
                                                      p['lockstep_periods_s'])))
    assert len(schedule.periods_ns) == 6
    lockstep = (msg_defs.FLOW_MEASURED, msg_defs.FLOW_VALVE_COMMAND, msg_defs.BOOM_CYLINDER,
                msg_defs.BOOM_TRUE_HEIGHT, msg_defs.BOOM_HEIGHT, msg_defs.BOOM_VALVE_COMMAND)
    assert {t.name for t in lockstep} == set(p['lockstep_topics'])
    assert p['events_time_s'] == [0.0, 20.0, 42.0] and p['duration_s'] == 60.0


def test_lost_steps_counts_missing_and_repeated_control_instants():
    ns = 10_000_000
    assert graph_bench.lost_steps([ns * k for k in range(1, 11)], 0.01, 0.1) == 0
    assert graph_bench.lost_steps([ns * k for k in range(1, 10)], 0.01, 0.1) == 1
    assert graph_bench.lost_steps([ns, ns] + [ns * k for k in range(2, 11)], 0.01, 0.1) == 1


def test_latency_jitter_and_startup_from_a_synthetic_record():
    ms = 1_000_000
    rec = {'starts': [100 * ms, 110 * ms, 120 * ms], 'publishes': [101 * ms, 111 * ms, 121 * ms],
           'received': {'_on_height': [(95 * ms, 94 * ms), (105 * ms, 103 * ms)]},
           'steps': [(100 * ms, 94 * ms, 'control', 1e-5), (110 * ms, 103 * ms, 'control', 1e-5),
                     (120 * ms, None, 'hold_no_height', 1e-5)],
           'spawn_ns': 0, 't_exec_ns': 10 * ms, 't_imported_ns': 20 * ms, 't_module_ns': 30 * ms,
           't_ready_ns': 40 * ms}
    lat, wait, transport, step = graph_bench.latency_figures(rec, '_on_height', (0, 200 * ms))
    assert lat.tolist() == pytest.approx([2.0, 3.0]) and wait.tolist() == pytest.approx([5, 5])
    assert transport.tolist() == pytest.approx([1.0, 2.0]) and step.tolist() == [1.0, 1.0]
    jit = graph_bench.jitter_ms([0, 10 * ms, 21 * ms, 30 * ms], 0.01, (0, 100 * ms))
    assert jit.tolist() == pytest.approx([0.0, 1.0, 1.0])
    s = graph_bench.startup_figures(rec)
    assert s['ready_ms'] == 40.0 and s['first_output_ms'] == 101.0
    assert s['first_control_step_us'] == pytest.approx(10.0)


@pytest.mark.parametrize('name', sorted(node_proc.NODES))
def test_the_probe_records_without_changing_the_node(name):
    """The probed subclass finds the node's periodic callback, publisher and inputs."""
    context = Context()
    rclpy.init(context=context, domain_id=pick_domain_id())
    try:
        node = node_proc.instrumented(name)(context=context)
        periodic = node_proc.NODES[name][2]
        getattr(node, periodic)()
        assert len(node.probe.starts) == len(node.probe.ends) == 1
        if name in ('flow_controller', 'boom_controller', 'flow_plant', 'boom_plant'):
            assert len(node.probe.publishes) == 1
        if name in ('flow_controller', 'boom_controller'):
            assert len(node.probe.steps) == 1
        for callback in node_proc.NODES[name][4]:
            assert callable(getattr(node, callback))
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_closing_line_of_pytest():
    out = '....\n=== 212 passed, 1 skipped in 60.51s (0:01:00) ===\n'
    assert suite_bench.closing_line(out) == '212 passed, 1 skipped in 60.51s (0:01:00)'
    assert suite_bench.closing_line('nothing') == ''


def test_the_lockstep_floor_runs_in_lock_step_and_costs_more_per_echo_node():
    """The floor graph's clock awaits every echo node each tick (a miss raises), and five
    echo nodes cost more wall time than one over the same span (about 3.5 times here):
    each exchange is paid."""
    from bench.lockstep_floor import floor_wall_s
    one = min(floor_wall_s(1, duration_s=1.0) for _ in range(2))
    five = min(floor_wall_s(5, 1, duration_s=1.0) for _ in range(2))
    assert 0.0 < one < five
