"""The controllers as managed nodes: configure, activate, deactivate to the safe hold (the
operator override ISO 4254-6 asks for), bumpless back."""

import numpy as np
from rclpy.node import Node

import msg_defs
from sprayer_control.boom.model import LIFT_GAIN
from sprayer_sim.harness.boom_graph import run_boom_graph
from sprayer_sim.harness.flow_graph import run_flow_graph

BOOM_STATUS = msg_defs.BOOM_CONTROLLER_DIAGNOSTIC.status_name('/boom_controller')


class _Operator(Node):
    """Calls ``actions`` {t_s: method name of the controller} on simulated time."""

    def __init__(self, controller, actions, **kwargs):
        super().__init__('operator', **kwargs)
        self._ctrl, self._todo = controller, sorted(actions.items())
        self.done = []
        self.create_timer(0.01, self._on_timer)

    def _on_timer(self):
        t = self.get_clock().now().nanoseconds * 1e-9
        while self._todo and self._todo[0][0] <= t + 1e-9:
            _, action = self._todo.pop(0)
            getattr(self._ctrl, action)()
            self.done.append((round(t, 3), action, self._ctrl.lifecycle_state))


def _boom_run(actions, autostart):
    store = {}

    def hook(graph, nodes):
        store['diag'] = graph.record([msg_defs.DIAGNOSTICS, msg_defs.BOOM_VALVE_COMMAND],
                                     name='diag_recorder')
        store['operator'] = graph.add(_Operator, controller=nodes['controller'], actions=actions)
        store['controller'] = nodes['controller']
    run = run_boom_graph(controller={'autostart': autostart}, plant={'terrain': 'flat'},
                         duration_s=5.0, setpoints={0.0: 1.2}, on_built=hook)
    return run, store


def test_a_controller_waits_for_its_transitions_and_holds_until_then():
    run, store = _boom_run({1.0: 'trigger_configure', 1.5: 'trigger_activate',
                            3.0: 'trigger_deactivate', 4.0: 'trigger_activate'}, False)
    assert [a for _, a, _ in store['operator'].done] == [
        'trigger_configure', 'trigger_activate', 'trigger_deactivate', 'trigger_activate']
    assert [label for _, _, label in store['operator'].done] == [
        'inactive', 'active', 'inactive', 'active']
    commands = [(s * 1e-9, m.effort[0]) for s, m in
                store['diag'].messages[msg_defs.BOOM_VALVE_COMMAND.name]]
    held = [v for t, v in commands if t < 1.5 or 3.0 < t < 4.0]
    assert held and all(v == 0.0 for v in held)          # unconfigured, inactive: 0 V
    p = run.trace.plant
    # Valve closed: the cylinder comes to rest, never lowering the boom faster than ISO
    # 4254-6's 10 mm/s at the sensor.
    off = (p['t_s'] > 3.0) & (p['t_s'] < 4.0)
    speed = np.gradient(p['cylinder_m'][off], p['t_s'][off]) * LIFT_GAIN
    assert -speed.min() <= 0.010
    assert np.ptp(p['cylinder_m'][(p['t_s'] > 3.6) & (p['t_s'] < 4.0)]) < 1e-3
    # Held at 1 m until active, then on its way to the 1.2 m setpoint.
    c = run.trace.control
    h = p['height_m']
    assert np.all(np.abs(h[p['t_s'] < 1.5] - 1.0) < 0.02)
    assert h[np.searchsorted(p['t_s'], 3.0)] > 1.1
    # Bumpless back: the first reference after the activation is the cylinder's position.
    first = int(np.searchsorted(c['t_s'], 4.0))
    cyl = p['cylinder_m'][np.searchsorted(p['t_s'], c['t_s'][first]) - 1]
    assert abs(c['cylinder_ref_m'][first] - cyl) < 0.01
    statuses = [s for _, m in store['diag'].messages[msg_defs.DIAGNOSTICS.name]
                for s in m.status if s.name == BOOM_STATUS]
    transitions = {kv.value for s in statuses for kv in s.values if kv.key == 'last_transition'}
    assert {'configured', 'activated', 'deactivated: holding'} <= transitions
    assert any('not controlling' in s.message for s in statuses)


def test_by_default_a_controller_is_active_at_once():
    run = run_flow_graph(duration_s=3.0)
    assert all(m == 'hold_no_measurement' or m.startswith('control') for m in run.trace.mode)
    assert len(run.records) == 10                         # a step every period from t = Ts


def test_the_lifecycle_services_are_there():
    store = {}

    def hook(graph, nodes):
        store['services'] = dict(nodes['controller'].get_service_names_and_types_by_node(
            'boom_controller', '/'))
    run_boom_graph(duration_s=0.5, on_built=hook)
    assert 'lifecycle_msgs/srv/ChangeState' in store['services']['/boom_controller/change_state']
