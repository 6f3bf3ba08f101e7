"""Faults, bad input and safe states (issue 5): every item drives the real node graph."""

import math
import os
import time

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, Range
from std_msgs.msg import Float64

import msg_defs
from sprayer_control.nodes.boom_controller import BoomControllerNode
from sprayer_control.nodes.flow_controller import FlowControllerNode
from sprayer_sim.demos.boom_demo import LIFT_GAIN
from sprayer_sim.harness.boom_graph import run_boom_graph
from sprayer_sim.loops.boom_loop import boom_figures
from sprayer_sim.faults import Fault, FaultSchedule, parse_fault
from sprayer_sim.harness.flow_graph import run_flow_graph
from sprayer_sim.nodes.flow_plant import FlowPlantNode
from sprayer_sim.harness.graph import SimGraph

G0 = LIFT_GAIN          # boom height at the sensor per metre of cylinder (Gb(0))


def statuses(recorder, name):
    return [s for _, m in recorder.messages['/diagnostics'] for s in m.status if s.name == name]


def with_diagnostics(hook_store):
    def hook(graph, nodes):
        hook_store['diag'] = graph.record([msg_defs.DIAGNOSTICS], name='diag_recorder')
        hook_store.update(nodes)
    return hook


# --- the fault specification ---------------------------------------------------------

def test_fault_specs_parse_and_reject_with_a_reason():
    f = parse_fault('dead_zone@0-60:5', 'flow_plant')
    assert f == Fault('dead_zone', 0.0, 60.0, 5.0) and str(f) == 'dead_zone@0-60:5'
    assert FaultSchedule(['stale@1-2', 'garbage@1.5-3'], 'flow_plant').active(1.6).keys() == \
        {'stale', 'garbage'}
    for text, reason in (('stale', 'expected'), ('dropout@1-2', 'no fault'),
                         ('stale@3-2', 'start < end'), ('dead_zone@0-1', 'needs a value'),
                         ('stale@1-2-3', 'must be numbers'), ('stale@1e-2', 'must be numbers'),
                         ('stale@0-1:5', 'takes no value'), (None, 'expected')):
        with pytest.raises(ValueError, match=reason):
            parse_fault(text, 'flow_plant')
    assert parse_fault('stale@1e1-2e1', 'flow_plant') == Fault('stale', 10.0, 20.0)
    with pytest.raises(ValueError, match='no node'):
        parse_fault('stale@0-1', 'sprayer')
    with pytest.raises(ValueError, match='a list'):
        FaultSchedule('stale@0-1', 'flow_plant')


@pytest.mark.parametrize('main, args', [
    ('flow', ['--faults', 'stale@1-2-3']), ('boom', ['--sensor-faults', 'stuck_valve@1-2']),
    ('boom', ['--plant-faults', 'dead_zone@1-2'])])
def test_the_demos_refuse_a_bad_fault_before_running(main, args, capsys):
    from sprayer_sim.demos import boom_demo, flow_demo
    with pytest.raises(SystemExit) as exc:
        {'flow': flow_demo, 'boom': boom_demo}[main].main(args)
    assert exc.value.code == 2 and 'fault' in capsys.readouterr().err


# --- bad measurements -----------------------------------------------------------------

@pytest.mark.parametrize('solver', ['exact', 'psf_sat'])
def test_flow_garbage_is_never_fed_to_the_controller(solver):
    store = {}
    run = run_flow_graph(controller={'solver': solver}, plant={'faults': ['garbage@25-27']},
                         on_built=with_diagnostics(store))
    tr = run.trace
    # A sample that came as garbage is bridged by the model's one-step prediction.
    assert 'control_predicted' in tr.mode
    assert np.all(np.isfinite(tr.duty_pct)) and np.all(np.abs(tr.duty_pct) <= 100.0)
    assert store['controller'].rejected_messages >= 6
    used = [r.step.flow_lpm for r in run.records if r.step.flow_lpm is not None]
    assert all(0.0 <= f <= 40.0 for f in used)          # only plausible flows reached it
    assert abs(tr.flow_lpm[-1] - 15.0) < 0.05            # and its memory is sound after
    gpc = [s for s in statuses(store['diag'], 'flow_controller: flow GPC')]
    assert any(s.level == DiagnosticStatus.ERROR for s in gpc)


class _Injector(Node):
    """Publishes hand-made messages on the contract's topics."""

    def __init__(self, **kwargs):
        super().__init__('injector', **kwargs)
        self.pubs = {t.name: msg_defs.publisher(self, t) for t in msg_defs.TOPICS
                     if t.name != '/clock'}


def test_bad_stamps_are_not_used():
    with SimGraph() as graph:
        ctrl = graph.add(FlowControllerNode, sim_time=False, params={'sample_time_s': 0.05})
        inj = graph.add(_Injector, sim_time=False)
        graph.spin_until(lambda: ctrl.count_publishers('flow/measured') > 0, 10.0)
        now = inj.get_clock().now().nanoseconds
        for offset_s, flow in ((100.0, 30.0), (-100.0, 25.0)):      # future, far past
            msg = JointState(name=['flowmeter'], velocity=[flow / msg_defs.LPM_PER_M3S])
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now + int(offset_s * 1e9),
                                                                    10 ** 9)
            inj.pubs['flow/measured'].publish(msg)
        records = []
        ctrl.step_observers.append(records.append)
        graph.spin_until(lambda: len(records) >= 10, 20.0)
        assert ctrl.rejected_messages == 1                          # the future one
        assert all(r.step.flow_lpm is None for r in records)        # the old one is stale
        assert all(r.step.mode == 'fault_stale_measurement' for r in records[-3:])


def test_boom_messages_stamped_in_the_future_are_not_used():
    with SimGraph() as graph:
        ctrl = graph.add(BoomControllerNode, sim_time=False)
        inj = graph.add(_Injector, sim_time=False)
        graph.spin_until(lambda: ctrl.count_publishers('boom/height') > 0 and
                         ctrl.count_publishers('boom/cylinder') > 0, 10.0)
        stamp = inj.get_clock().now().nanoseconds + 100 * 10 ** 9
        height = Range(range=1.0, min_range=0.2, max_range=3.0)
        cylinder = JointState(name=['boom_cylinder'], position=[0.1])
        for msg in (height, cylinder):
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10 ** 9)
        inj.pubs['boom/height'].publish(height)
        inj.pubs['boom/cylinder'].publish(cylinder)
        steps = []
        ctrl.step_observers.append(lambda t, step, dt: steps.append(step))
        graph.spin_until(lambda: len(steps) >= 20, 20.0)
        assert ctrl.invalid_readings == 1 and ctrl.rejected_messages == 1
        assert all(s.mode == 'stop_no_cylinder' and s.voltage_v == 0.0 for s in steps)


def test_a_stale_cylinder_position_stops_the_valve_with_an_error():
    store = {}
    run = run_boom_graph(plant={'faults': ['stale@3-4'], 'terrain': 'flat'}, duration_s=6.0,
                         on_built=with_diagnostics(store))
    c = run.trace.control
    stopped = [v for v, m, t in zip(c['voltage_v'], c['mode'], c['t_s'])
               if m == 'stop_no_cylinder' and t > 1.0]
    assert stopped and all(v == 0.0 for v in stopped)
    assert c['mode'][-1] == 'control'
    levels = {s.message: s.level for s in statuses(store['diag'], 'boom_controller: boom height')}
    assert levels.get('valve stopped: no cylinder position') == DiagnosticStatus.ERROR


def test_boom_garbage_readings_are_never_heights_and_it_recovers():
    store = {}
    run = run_boom_graph(sensor={'faults': ['garbage@6-7']}, plant={'terrain': 'flat'},
                         duration_s=12.0, on_built=lambda graph, nodes: store.update(nodes))
    c = run.trace.control
    ctrl = store['controller']
    assert ctrl.invalid_readings >= 10                  # 50 Hz of garbage for 1 s, counted
    t = ctrl.controller.tuning
    assert np.all(np.isfinite(c['voltage_v']))
    assert np.all((c['voltage_v'] >= t.v_min) & (c['voltage_v'] <= t.v_max))
    control = [i for i, m in enumerate(c['mode']) if m == 'control']
    assert np.all((c['height_m'][control] >= 0.2) & (c['height_m'][control] <= 3.0))
    assert 'fault_raise' in c['mode']
    assert c['mode'][-1] == 'control'
    assert abs(run.trace.plant['height_m'][-1] - 1.0) < 0.05


# --- stale data and safe states -------------------------------------------------------

@pytest.mark.parametrize('solver', ['exact', 'psf_sat'])
def test_flow_stale_stream_holds_the_valve_and_recovers_bumplessly(solver):
    store = {}
    run = run_flow_graph(controller={'solver': solver}, plant={'faults': ['stale@25-30']},
                         on_built=with_diagnostics(store))
    tr = run.trace
    modes = np.array(tr.mode)
    fault = modes == 'fault_stale_measurement'
    assert fault.any() and np.all(tr.duty_pct[fault] == 0.0)        # the plunger holds
    # The rate cannot be verified: the off-rate alarm is on at once, and off once it is.
    alarm = [r.alarm for r in run.records if r.step.mode == 'fault_stale_measurement']
    assert alarm and all(alarm) and not run.records[-1].alarm
    # Two control periods (0.6 s) after the last sample, not before.
    assert tr.t_s[np.argmax(fault)] == pytest.approx(25.8)
    after = np.argmax(tr.t_s > 30.0)
    normal = np.max(np.abs(np.diff(tr.duty_pct[100:150])))          # steps around 30-45 s
    assert np.max(np.abs(np.diff(tr.duty_pct[after:after + 10]))) <= max(normal, 5.0)
    levels = [s.level for s in statuses(store['diag'], 'flow_controller: flow GPC')]
    assert DiagnosticStatus.ERROR in levels and levels[-1] == DiagnosticStatus.OK


@pytest.mark.parametrize('fault', ['stale@2.5-6', 'dropout@2.5-6', 'garbage@2.5-6'])
def test_boom_height_loss_holds_then_raises_and_never_lowers(fault):
    """ISO 4254-6 §4.4.2: after a sensor failure the boom lowers no faster than 10 mm/s.
    Lowering is the cylinder's lift at the sensor, G0 x. Here the boom is rising when the
    height is lost (see the test below for a loss during a descent)."""
    store = {}
    run = run_boom_graph(sensor={'faults': [fault]}, duration_s=10.0,
                         on_built=with_diagnostics(store))
    p, c = run.trace.plant, run.trace.control
    lift = np.gradient(p['cylinder_m'], p['t_s']) * G0
    braked = (p['t_s'] > 2.5) & (p['t_s'] < 6.0)
    assert lift[braked].min() > -0.010
    assert 'hold_no_height' in c['mode'] and 'fault_raise' in c['mode']
    assert c['mode'][-1] == 'control'
    # The PID re-engages from the reference it held: no jump at recovery.
    back = next(k for k in range(len(c['mode']) - 1, 0, -1)
                if c['mode'][k] == 'control' and c['mode'][k - 1] != 'control')
    ref = c['cylinder_ref_m']
    assert abs(ref[back] - ref[back - 1]) <= 2 * np.max(np.abs(np.diff(ref[50:200])))
    levels = [s.level for s in statuses(store['diag'], 'boom_controller: boom height')]
    assert DiagnosticStatus.ERROR in levels


@pytest.mark.parametrize('failure, at_s, within_s', [
    ('stale', 3.75, 0.1), ('stale', 4.0, 0.1), ('control', 4.0, 0.06)])
def test_a_descent_under_way_when_a_failure_comes_stops_at_once(failure, at_s, within_s):
    """The boom is lowering at 0.7-2.3 m/s (at the sensor) when the height is lost or the
    controller dies. It cannot stop before the failure is seen: the height is lost after
    ``height_hold_s`` (60 ms) without a valid reading, the controller after the plant's
    ``command_timeout_s`` (50 ms) without a command. Then the hold brakes the descent (or
    the load-holding valve locks the cylinder) and from ``within_s`` after the failure on,
    the boom never lowers faster than 10 mm/s."""
    kw = ({'controller_fails_at_s': at_s} if failure == 'control' else
          {'sensor': {'faults': [f'stale@{at_s}-{at_s + 2.0}']}})
    p = run_boom_graph(duration_s=at_s + 1.5, **kw).trace.plant
    t = p['t_s']
    lift = np.gradient(p['cylinder_m'], t) * G0
    assert lift[np.searchsorted(t, at_s)] < -0.5           # the boom is coming down fast
    assert lift[t > at_s + within_s].min() > -0.010


def test_control_failure_locks_the_cylinder():
    """The controller dies at 3 s: the plant's valve watchdog engages the load-holding valve."""
    store = {}
    run = run_boom_graph(duration_s=6.0, controller_fails_at_s=3.0,
                         on_built=lambda graph, nodes: store.update(nodes))
    p = run.trace.plant
    lift = np.gradient(p['cylinder_m'], p['t_s']) * G0
    assert store['plant'].plant.locked and store['plant'].lock_events == 1
    after = p['t_s'] > 3.0 + 0.05 + 0.02
    assert np.all(np.abs(lift[after]) < 1e-9)


# --- dropout bursts ---------------------------------------------------------------------

def test_dropout_bursts_and_random_dropout_in_the_contour_crossing():
    clean = boom_figures(run_boom_graph(duration_s=10.0).trace)
    results = {}
    for n in (1, 5, 10, 20):
        # n consecutive missed echoes (50 Hz) while the boom climbs the ridge.
        fault = f'dropout@2.5-{2.5 + 0.02 * n - 0.001:.3f}'
        results[n] = boom_figures(run_boom_graph(sensor={'faults': [fault]},
                                                 duration_s=10.0).trace)
    results['10 %'] = boom_figures(run_boom_graph(
        sensor={'missed_echo_prob': 0.1, 'seed': 2}, duration_s=10.0).trace)
    for f in results.values():
        assert f['min_height_m'] > 0.0                       # no ground contact
        assert f['rms_error_m'] < clean['rms_error_m'] + 0.1
        assert f['within_10cm'] > clean['within_10cm'] - 0.15
    assert results[1]['rms_error_m'] == pytest.approx(clean['rms_error_m'], abs=0.01)


# --- setpoints and parameters -----------------------------------------------------------

@pytest.mark.parametrize('node_cls, name, value', [
    (FlowControllerNode, 'lambda', 'one'), (FlowControllerNode, 'nu', 2.5),
    (FlowControllerNode, 'solver', 3), (FlowControllerNode, 't_filter', 'x'),
    (BoomControllerNode, 'kp', 'fast'), (BoomControllerNode, 'anti_windup', 1.0)])
def test_a_parameter_of_the_wrong_type_is_rejected_with_a_reason(node_cls, name, value):
    with SimGraph() as graph:
        node = graph.add(node_cls, sim_time=False)
        before = node.get_parameter(name).value
        result, = node.set_parameters([Parameter(name, value=value)])
        assert not result.successful and result.reason
        assert node.get_parameter(name).value == before


def test_bad_setpoints_and_a_burst_of_updates_leave_the_loops_running():
    store = {}

    def hook(graph, nodes):
        store.update(nodes)
        ctrl = nodes['controller']
        inj = graph.add(_Injector)
        rng = np.random.default_rng(0)
        names = ['lambda', 'nu', 'n2', 't_filter', 'u_min_pct', 'solver', 'e0', 'delta']

        store['results'] = []

        def observer(rec):
            if rec.t_ns != 30_000_000_000:
                return
            for i in range(1000):
                name = names[i % len(names)]
                value = {'lambda': float(rng.uniform(-1, 5)), 'nu': int(rng.integers(0, 30)),
                         'n2': int(rng.integers(0, 40)),
                         't_filter': [1.0, float(rng.uniform(-1.5, 0.5))],
                         'u_min_pct': float(rng.uniform(-150, 50)),
                         'solver': ['exact', 'pgs', 'gpad', 'osqp'][i % 4],
                         'e0': float(rng.uniform(-0.1, 1)),
                         'delta': float(rng.uniform(-1, 20))}[name]
                store['results'] += ctrl.set_parameters([Parameter(name, value=value)])
                inj.pubs['flow/setpoint'].publish(Float64(data=float(rng.choice(
                    [math.nan, -1.0, 1e300, rng.uniform(0, 5e-4)]))))
            ctrl.set_parameters_atomically([Parameter(n, value=v) for n, v in (
                ('lambda', 1.0), ('nu', 3), ('n2', 20), ('t_filter', [1.0]),
                ('u_min_pct', -100.0), ('solver', 'exact'), ('e0', 0.1), ('delta', 15.0))])
        ctrl.step_observers.append(observer)

    run = run_flow_graph(on_built=hook)
    assert [s for s, _ in run.commands] == [k * 300_000_000 for k in range(1, 201)]
    duties = np.array([d for _, d in run.commands])
    assert np.all(np.isfinite(duties)) and np.all(np.abs(duties) <= 100.0)
    sp = [r.step.setpoint_lpm for r in run.records if r.step.setpoint_lpm is not None]
    assert all(0.0 <= s <= 100.0 for s in sp)      # NaN, negative rejected; 1e300 clamped
    refused = [r for r in store['results'] if not r.successful]
    assert len(store['results']) == 1000 and len(refused) > 100
    assert all(r.reason for r in refused)


def test_a_burst_of_boom_updates_and_setpoints_leaves_the_loop_running():
    """1000 parameter updates (some invalid) and 1000 setpoints (NaN, negative, huge among
    them) in one control period at 3 s: every update answered, the invalid ones with a
    reason, the loop steps on at its period with commands within the valve limits."""
    store = {'results': []}

    def hook(graph, nodes):
        ctrl = nodes['controller']
        inj = graph.add(_Injector)
        rng = np.random.default_rng(3)

        def observer(t_ns, step, dt):
            if t_ns != 3_000_000_000:
                return
            for i in range(1000):
                name, value = [('kp', float(rng.uniform(-0.2, 1.0))),
                               ('ki', float(rng.uniform(-0.2, 1.0))),
                               ('kd', float(rng.uniform(-0.05, 0.3))),
                               ('tf_s', float(rng.uniform(-0.1, 0.5))),
                               ('anti_windup', ['conditional', 'back_calculation',
                                                'bogus'][i % 3])][i % 5]
                store['results'] += ctrl.set_parameters([Parameter(name, value=value)])
                inj.pubs['boom/height_setpoint'].publish(Float64(data=float(rng.choice(
                    [math.nan, -1.0, 1e300, rng.uniform(0.5, 1.5)]))))
            ctrl.set_parameters_atomically([Parameter(n, value=v) for n, v in (
                ('kp', 0.37), ('ki', 0.25), ('kd', 0.101), ('tf_s', 0.174),
                ('anti_windup', 'back_calculation'))])
        ctrl.step_observers.append(observer)
        store['ctrl'] = ctrl

    run = run_boom_graph(plant={'terrain': 'flat'}, duration_s=6.0, on_built=hook)
    assert [round(t * 100) for t in run.trace.control['t_s']] == list(range(1, 601))
    v = np.asarray(run.trace.control['voltage_v'])
    assert np.all(np.isfinite(v)) and np.all(np.abs(v) <= 10.0)
    refused = [r for r in store['results'] if not r.successful]
    assert len(store['results']) == 1000 and 100 < len(refused) < 900
    assert all(r.reason for r in refused)
    sp = store['ctrl'].controller.setpoint_m
    assert 0.3 <= sp <= 2.5 and math.isfinite(sp)


# --- the clock --------------------------------------------------------------------------

class _Clock(Node):
    def __init__(self, **kwargs):
        super().__init__('fake_clock', **kwargs)
        self.pub = msg_defs.publisher(self, msg_defs.CLOCK)

    def send(self, t_s):
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(int(round(t_s * 1e9)), 10 ** 9)
        self.pub.publish(msg)


def test_clock_pauses_and_jumps_are_survived():
    with SimGraph() as graph:
        rec = graph.record([msg_defs.FLOW_VALVE_COMMAND, msg_defs.BOOM_VALVE_COMMAND])
        graph.add(FlowControllerNode)
        graph.add(FlowPlantNode)
        graph.add(BoomControllerNode)
        clock = graph.add(_Clock, sim_time=False)
        graph.spin_until(lambda: clock.count_subscribers('/clock') >= 4, 10.0)
        # Steady, a pause, a jump forward of 1000 s, a jump back of 500 s, steady again.
        times = [0.1 * k for k in range(1, 60)] + [5.9] * 20 + \
            [1005.9 + 0.1 * k for k in range(30)] + [505.0 + 0.1 * k for k in range(30)]
        for t in times:
            clock.send(t)
            graph.spin_until(lambda: True, 1.0)
            for _ in range(3):
                graph.executor.spin_once(timeout_sec=0.005)
        flow = [m for _, m in rec.messages['flow/valve_command']]
        boom = [m for _, m in rec.messages['boom/valve_command']]
        # No burst of catch-up commands: at most one per clock message the nodes saw.
        assert 0 < len(flow) <= len(times) and 0 < len(boom) <= len(times)
        for m in flow + boom:
            assert math.isfinite(m.effort[0])
        assert max(abs(m.effort[0]) for m in flow) <= 1.0


# --- actuator faults --------------------------------------------------------------------

def test_the_flow_plant_stops_the_valve_driver_when_commands_stop():
    """Control failure on the flow side: with no command for ``command_timeout_s`` the
    plant's H-bridge stops (duty 0: the plunger holds), once."""
    with SimGraph() as graph:
        plant = graph.add(FlowPlantNode, sim_time=False,
                          params={'sample_time_s': 0.02, 'command_timeout_s': 0.1})
        inj = graph.add(_Injector, sim_time=False)
        graph.spin_until(lambda: inj.count_subscribers('flow/valve_command') > 0, 10.0)
        inj.pubs['flow/valve_command'].publish(msg_defs.joint_state(
            msg_defs.FLOW_VALVE_COMMAND, inj.get_clock().now().to_msg(), effort=0.5))
        graph.spin_until(lambda: plant._duty_pct == 50.0, 5.0)
        end = time.monotonic() + 0.5
        graph.spin_until(lambda: time.monotonic() > end, 5.0)
        assert plant._duty_pct == 0.0 and plant.watchdog_trips == 1


@pytest.mark.parametrize('fault', ['stuck_valve@25-60', 'valve_limit@20-60:1',
                                   'dead_zone@20-60:50'])
def test_flow_actuator_faults_raise_the_off_rate_alarm(fault):
    store = {}
    run = run_flow_graph(plant={'faults': [fault]}, controller={'off_rate_delay_s': 3.0},
                         on_built=with_diagnostics(store))
    assert np.all(np.abs(run.trace.duty_pct) <= 100.0)
    gpc = statuses(store['diag'], 'flow_controller: flow GPC')
    alarms = [s for s in gpc if 'off-rate' in s.message]
    assert alarms and all(s.level == DiagnosticStatus.WARN for s in alarms)


@pytest.mark.parametrize('fault', ['stuck_valve@1-10', 'dead_zone@1-10:2',
                                   'valve_limit@1-10:0.02'])
def test_boom_actuator_faults_are_reported_not_tracking(fault):
    """A servo-valve that is stuck, has a 2 V dead zone or saturates at 0.02 V (the
    plant's side: the controller cannot see it) shows as 'not tracking'."""
    store = {}
    run = run_boom_graph(plant={'faults': [fault], 'terrain': 'flat'},
                         setpoints={1.5: 1.5}, duration_s=8.0, on_built=with_diagnostics(store))
    assert np.all(np.abs(run.trace.control['voltage_v']) <= 10.0)
    msgs = [s.message for s in statuses(store['diag'], 'boom_controller: boom height')]
    assert any('not tracking' in m for m in msgs)


def test_boom_command_saturation_is_reported():
    """The controller's own valve limits narrowed to ±0.2 V: the 0.5 m setpoint step
    saturates the command, within the limits, and the diagnostics say so."""
    store = {}
    run = run_boom_graph(controller={'valve_min_v': -0.2, 'valve_max_v': 0.2},
                         plant={'terrain': 'flat'}, setpoints={1.5: 1.5}, duration_s=4.0,
                         on_built=with_diagnostics(store))
    v = run.trace.control['voltage_v']
    assert np.all(np.abs(v) <= 0.2) and np.isclose(np.max(v), 0.2)
    msgs = [s.message for s in statuses(store['diag'], 'boom_controller: boom height')]
    assert 'servo-valve command saturated' in msgs


# --- message floods -----------------------------------------------------------------------

class _Flood(Node):
    """Publishes ``per_tick`` random-field messages on a measurement topic every ``period``
    (drawn from a pool of 200, restamped: building 60 000 messages would dominate)."""

    def __init__(self, topic, per_tick=10, period=0.01, **kwargs):
        super().__init__('flood', **kwargs)
        self.topic, self.per_tick = topic, per_tick
        self.rng = np.random.default_rng(1)
        self.pool = [self._message(None) for _ in range(200)]
        self.pub = msg_defs.publisher(self, topic)
        self.sent = 0
        self.create_timer(period, self._on_timer)

    def _value(self):
        return float(self.rng.choice([math.nan, math.inf, -math.inf, 1e308, -1.0, 0.3,
                                      self.rng.normal(), 2.5e-4]))

    def _message(self, stamp):
        if self.topic.msg_type is Range:
            msg = Range(range=self._value(), min_range=abs(self._value()) % 5,
                        max_range=abs(self._value()) % 5)
        else:
            names = ['flowmeter', 'boom_cylinder', 'x']
            msg = JointState(
                name=[names[int(i)] for i in self.rng.integers(0, 3, self.rng.integers(0, 3))],
                position=[self._value() for _ in range(int(self.rng.integers(0, 3)))],
                velocity=[self._value() for _ in range(int(self.rng.integers(0, 3)))])
        return msg

    def _on_timer(self):
        stamp = self.get_clock().now().to_msg()
        for _ in range(self.per_tick):
            msg = self.pool[self.sent % len(self.pool)]
            msg.header.stamp = stamp
            self.pub.publish(msg)
            self.sent += 1


def _resident_bytes():
    """The process's resident set size, bytes (Linux). Not tracemalloc: tracing every
    allocation triples the flood's run time."""
    with open('/proc/self/statm') as f:
        return int(f.read().split()[1]) * os.sysconf('SC_PAGE_SIZE')


def _flooded_graph(controller_cls, plant_cls, lockstep, flood_topic, duration_s, extra=(),
                   step_s=0.01, per_tick=10):
    from sprayer_sim.nodes.sim_clock import SimClockNode
    marks, steps = [], []
    with SimGraph() as graph:
        ctrl = graph.add(controller_cls)
        graph.add(plant_cls)
        for cls in extra:
            graph.add(cls)
        flood = graph.add(_Flood, topic=flood_topic, per_tick=per_tick, period=step_s)
        clock = graph.add(SimClockNode, sim_time=False, params={
            'step_s': step_s, 'duration_s': duration_s, 'start_delay_s': 0.1,
            'lockstep_topics': [t for t, _ in lockstep],
            'lockstep_periods_s': [p for _, p in lockstep]})

        def observer(*args):
            t_ns = args[0] if isinstance(args[0], int) else args[0].t_ns
            steps.append(t_ns)
            if t_ns in (int(duration_s / 4 * 1e9), int(duration_s * 1e9)):
                marks.append(_resident_bytes())
        ctrl.step_observers.append(observer)
        graph.run_clock(clock, 300.0)
        return flood.sent, steps, marks, ctrl


def test_a_flooded_measurement_topic_keeps_the_period_and_flat_memory():
    # 100 messages every 0.1 s of simulated time: 1 kHz.
    sent, steps, marks, ctrl = _flooded_graph(
        FlowControllerNode, FlowPlantNode,
        [('flow/measured', 0.1), ('flow/valve_command', 0.3)], msg_defs.FLOW_MEASURED, 60.0,
        step_s=0.1, per_tick=100)
    assert sent >= 60_000                                    # 1 kHz for 60 s of sim time
    assert steps == [k * 300_000_000 for k in range(1, 201)]
    # The sensor QoS keeps the last 5 of each burst: the node sees thousands, not 60 000.
    assert ctrl.rejected_messages > 2_000
    # Flat: between the marks (15 s, 60 s) the node takes ~2 250 messages; keeping each one
    # would add 1.5 MB of RSS; the measured growth without a leak is 12-41 kB.
    assert marks[1] - marks[0] < 512 * 1024


def test_random_fields_on_the_boom_topics():
    from sprayer_sim.nodes.ultrasonic_sensor import UltrasonicSensorNode
    from sprayer_sim.nodes.boom_plant import BoomPlantNode
    for topic in (msg_defs.BOOM_HEIGHT, msg_defs.BOOM_CYLINDER):
        sent, steps, _, ctrl = _flooded_graph(
            BoomControllerNode, BoomPlantNode,
            [('boom/cylinder', 0.01), ('boom/valve_command', 0.01)], topic, 2.0,
            extra=(UltrasonicSensorNode,))
        assert sent >= 2000 and steps == [k * 10_000_000 for k in range(1, 201)]
        assert math.isfinite(ctrl.controller.voltage_v)
