"""The machine's console: counters against the plant's own integral, the low-tank alarm, the
blocked-nozzle check on the physical sprayer, the rate bump and the manual mode (ROS-free and
through the node)."""

import dataclasses
import math

import numpy as np
import pytest
from rclpy.node import Node

from fault_helpers import statuses
import msg_defs
from sprayer_control.common.health import ERROR, WARN
from sprayer_control.nodes.rate_controller import RateControllerNode
from sprayer_control.rate.application import KMH_PER_MS
from sprayer_control.rate.console import Counters, RateBump
from sprayer_control.rate.nozzle_check import NozzleCheck
from sprayer_control.rate.nozzles import nozzle_type, NozzleType
from sprayer_control.rate.prescription import PrescriptionMap
from sprayer_control.rate.supervisor import RateSupervisor
from sprayer_sim.harness.graph import SimGraph
from sprayer_sim.loops import rate_loop
from sprayer_sim.plants.sprayer import load_sprayer

TS_NS = 300_000_000


def field_pass(monkeypatch, sprayer='seed_rig', fill_l=None, **changes):
    """The standard pass of ``sprayer`` (the ROS-free loop) and its rate supervisor, the
    tank filled with ``fill_l`` before the start."""
    made = []

    def make(*args, **kwargs):
        sup = make_supervisor(*args, **kwargs)
        if fill_l is not None:
            sup.console.counters.fill(fill_l)
        made.append(sup)
        return sup
    make_supervisor = rate_loop.make_supervisor
    monkeypatch.setattr(rate_loop, 'make_supervisor', make)
    result = rate_loop.run_field_pass(sprayer, 'gpc_preview', changes=changes)
    return result, made[0]


@pytest.mark.parametrize('sprayer', ['seed_rig', 'field_24m'])
def test_counters_follow_the_plants_flow_and_the_area_swept(standard_pass, sprayer):
    result, _, sup = standard_pass(sprayer, 'gpc_preview')      # the tank filled: 1000 l
    c, plant = sup.console.counters, result.plant_volumes_l
    # The liquid that left the tank for good: the nozzles and the refilling lines (not
    # field_24m's compensating returns, which the meter also sees); the plant integrates
    # them over its sub-steps, a second, independent integral.
    metered_l = plant['nozzles'] + plant['refill']
    assert c.volume_l == pytest.approx(metered_l, rel=0.01)
    assert c.tank_l == pytest.approx(1000.0 - c.volume_l, abs=1e-9)
    assert c.unmetered_s == 0.0
    # The area: what the as-applied record swept with the actual section states.
    assert c.area_m2 == pytest.approx(result.record.area_m2(), rel=0.01)
    values = sup.console.values()
    assert values['area_left_ha'] == pytest.approx(c.tank_l / sup.last.target.rate_lha)


def test_a_dropped_reading_is_bridged_and_a_lost_stream_is_not_taken_as_flow():
    c = Counters(gap_s=0.6)
    times = [k * TS_NS for k in range(11) if k not in (4, 7)]     # two readings dropped
    for t in times:
        c.on_flow(t, 12.0)
    assert c.volume_l == pytest.approx(12.0 * 3.0 / 60.0)         # 3 s at 12 l/min
    c.on_flow(times[-1] + 2 * 10 ** 9, 12.0)                      # 2 s without a reading
    assert c.volume_l == pytest.approx(0.6) and c.unmetered_s == pytest.approx(2.0)
    with pytest.raises(ValueError, match='tank volume'):
        c.fill(-1.0)


def _first(alarms, text):
    return next(a for a in alarms if text in a['message'])


def test_the_low_tank_warns_and_the_empty_tank_is_an_error(monkeypatch):
    fill, low = 40.0, 10.0
    result, sup = field_pass(monkeypatch, fill_l=fill, tank_low_l=low)
    t = result.trace.t_s
    # When the metered flow, integrated independently from the trace, crosses each mark
    # (the meter lags the nozzles: its own integral, of the reading the loop saw).
    used = np.concatenate(([0.0], np.cumsum(0.5 * (result.trace.measured_lpm[1:] +
                                                   result.trace.measured_lpm[:-1]) *
                                            np.diff(t) / 60.0)))
    warn, error = _first(result.alarms, 'tank low'), _first(result.alarms, 'tank empty')
    assert warn['level'] == WARN and error['level'] == ERROR
    # Health is reported every second: each within a second of its mark.
    for alarm, mark in ((warn, fill - low), (error, fill)):
        crossed = t[np.argmax(used >= mark)]
        assert crossed <= alarm['t_s'] <= crossed + 1.0 + 1e-6
    assert sup.console.counters.tank_l == 0.0
    assert sup.health(sup.last.t_ns).message.startswith('tank empty')


def _blocked(spec, fraction):
    """``spec`` with every nozzle's conductance times ``fraction``: with all 14 open, 12 of 14
    (fraction 12/14) is 2 nozzles blocked, the manifold's conductance being the sum of its
    nozzles' (sprayer_control/rate/circuit.py); the controller keeps the catalogue's."""
    n = spec.nozzle
    return dataclasses.replace(spec, nozzle=NozzleType(n.name, n.q_nom_lpm * fraction,
                                                       n.p_nom_bar, n.p_min_bar, n.p_max_bar))


@pytest.mark.parametrize('sprayer', ['seed_rig', 'field_24m'])
def test_the_nozzle_check_is_silent_over_the_standard_pass(standard_pass, sprayer):
    result, _, sup = standard_pass(sprayer, 'gpc_preview')
    assert not [a for a in result.alarms if 'flow than' in a['message']]
    assert not sup.console.nozzles.active


def test_two_blocked_nozzles_of_fourteen_warn_with_the_deviation():
    spec = load_sprayer('seed_rig')
    assert spec.layout.nozzles == 14
    result = rate_loop.run_field_pass(_blocked(spec, 12.0 / 14.0), 'gpc_preview')
    warnings = [a for a in result.alarms if 'less flow than 14 ARAG 11005 nozzles' in
                a['message']]
    assert warnings and all(a['level'] == WARN for a in warnings)
    assert 'blocked nozzles or a meter fault' in warnings[0]['message']
    # 2 of 14 is 14.3 % less; the meter's lag adds to it while the flow ramps.
    shown = [int(a['message'].split(' % less')[0].split()[-1]) for a in warnings]
    assert np.median(shown) in range(13, 17) and 5 < min(shown) and max(shown) < 35
    # The other way: more flow than the nozzles pass.
    more = rate_loop.run_field_pass(_blocked(spec, 16.0 / 14.0), 'gpc_preview')
    assert any('% more flow than 14 ARAG 11005 nozzles' in a['message'] and
               'a worn or missing nozzle, a leak or a meter fault' in a['message']
               for a in more.alarms)


def test_the_nozzle_check_by_hand():
    nozzle = nozzle_type('ISO 110-05')
    check = NozzleCheck(nozzle, band_pct=5.0, delay_s=10.0)
    expected = 24 * 2.0 * math.sqrt(3.1 / 3.0)                   # orifice law, l/min
    assert check.expected_lpm(3.1, 24) == pytest.approx(expected)
    for k in range(35):                                          # 10.2 s at 0.3 s
        check.update(k * TS_NS, 0.92 * expected, 3.1, 24)
        assert check.active == (k * 0.3 >= 10.0)
    assert check.message() == ('8 % less flow than 24 ISO 110-05 nozzles pass at 3.1 bar: '
                               'blocked nozzles or a meter fault')
    check.update(35 * TS_NS, 0.97 * expected, 3.1, 24)          # back inside the band
    assert not check.active and check.message() is None


def test_sections_opening_one_after_another_are_not_a_blocked_nozzle():
    """At a slanted headland the sections open one after the other, 3 s apart, and each time
    the meter lags the nozzles just opened (valve latency, a line refilling): below the band
    for 12 s in all, but never for the delay at one count of open nozzles."""
    nozzle = nozzle_type('ISO 110-05')
    check = NozzleCheck(nozzle, band_pct=5.0, delay_s=10.0)
    for k in range(41):                                          # 12 s at 0.3 s
        nozzles = 8 * (1 + min(k // 10, 3))
        check.update(k * TS_NS, 0.7 * check.expected_lpm(3.0, nozzles), 3.0, nozzles)
        assert not check.active
    for k in range(41, 41 + 35):                                 # then 10.2 s at 32 nozzles
        check.update(k * TS_NS, 0.7 * check.expected_lpm(3.0, 32), 3.0, 32)
    assert check.active and check.message().startswith('30 % less flow than 32 ISO 110-05')


# --- rate bump and manual mode --------------------------------------------------------------

def feed(sup, k, flow=18.67, pressure=1.4, speed_kmh=8.0):
    t = k * TS_NS
    sup.on_speed(t, t, speed_kmh / KMH_PER_MS)
    sup.on_sections(t, t, (True,) * 4)
    step = sup.control(t)
    sup.on_flow(t, t, flow)
    sup.on_pressure(t, t, pressure)
    return step


def test_the_rate_bump_steps_the_target_within_its_bound():
    bump = RateBump(10.0, 50.0)
    for steps, pct in ((1, 10.0), (1, 20.0), (-3, -10.0), (9, 50.0), (0, 0.0), (-9, -50.0)):
        bump.command(steps)
        assert bump.pct == pytest.approx(pct)
    sup = RateSupervisor({'speed_source': 'twist'})
    feed(sup, 0)
    sup.console.bump.command(2)
    step = feed(sup, 1)
    assert step.target.rate_lha == pytest.approx(240.0)
    # 240 l/ha at 8 km/h over the 7 m boom.
    assert step.target.demand_lpm == pytest.approx(240.0 * 8.0 * 7.0 / 600.0)
    h = sup.health(2 * TS_NS)
    assert h.values['rate_bump_pct'] == 20.0 and h.values['target_rate_lha'] == 240.0


def test_the_rate_bump_scales_the_map_here_and_ahead():
    zones = PrescriptionMap.from_zones([([(-100, -50), (50, -50), (50, 50), (-100, 50)], 100.0),
                                        ([(50, -50), (200, -50), (200, 50), (50, 50)], 300.0)],
                                       default_rate_lha=200.0)
    sup = RateSupervisor({'speed_source': 'twist'}, prescription=zones)
    sup.console.bump.command(-1)
    for k in range(8):
        t = k * TS_NS
        sup.on_pose(t, t, 48.0, 0.0, 0.0)          # 2 m before the 300 l/ha zone, heading x
        step = feed(sup, k, speed_kmh=10.0)
    assert step.target.rate_lha == pytest.approx(90.0)
    # Ahead on the path (preview): 100 then 300 l/ha, each 10 % lower, at 10 km/h on 7 m: the
    # nozzles' needs (the setpoints ahead are those seen through the meter's lag).
    future, _ = sup.needs_ahead(step.t_ns, 10.0, step.target.rate_lha, sup.flow.config['n2'])
    assert future[0] == pytest.approx(90.0 * 10.0 * 7.0 / 600.0)
    assert future[-1] == pytest.approx(270.0 * 10.0 * 7.0 / 600.0)


def test_manual_mode_holds_or_drives_the_valve_within_the_pressure_gate():
    sup = RateSupervisor({'speed_source': 'twist', 'manual_duty_timeout_s': 1.0})
    for k in range(5):
        feed(sup, k)
    sup.health(5 * TS_NS)                   # a new window: the GPC regulates by now
    sup.console.manual.command(5 * TS_NS, 0.4)
    assert feed(sup, 5).duty_pct == 40.0
    h = sup.health(6 * TS_NS)
    assert h.level == WARN and h.message.startswith('manual mode: valve duty +40 %')
    # Opening above the line's maximum pressure is refused; closing is not.
    assert feed(sup, 6, pressure=9.0).duty_pct == 40.0          # that reading comes next
    assert feed(sup, 7, pressure=9.0).duty_pct == 0.0
    sup.console.manual.command(8 * TS_NS, -0.5)
    assert feed(sup, 8, pressure=9.0).duty_pct == -50.0
    # The fixed duty lasts manual_duty_timeout_s after its command, then the valve holds.
    assert [feed(sup, k).duty_pct for k in (9, 10, 11, 12)] == [-50.0, -50.0, -50.0, 0.0]
    sup.console.manual.command(13 * TS_NS, 0.0)
    assert feed(sup, 13).duty_pct == 0.0 and sup.console.manual.mode == 'hold'
    sup.console.manual.command(14 * TS_NS, math.nan)
    assert sup.console.manual.mode is None
    feed(sup, 14, flow=17.0)
    step = feed(sup, 15, flow=17.0)
    assert step.record.step.mode == 'control' and step.duty_pct > 0.0   # too little: opens
    sup.health(16 * TS_NS)
    assert sup.health(16 * TS_NS).values['manual_mode'] == 'off'


def test_back_from_a_manual_duty_the_loop_recovers_on_the_plant(monkeypatch):
    """+30 % duty for 2 s on the seed rig's standard pass from 20.1 s (the flow at target,
    8 km/h), automatic again at 23.1 s: the flow rises, and is back within 5 % of the dose
    (held 1 s) within 4 s (docs/console.md: 2.1 s; the pass's own events, met by the
    feedforward, take 0.0-1.1 s, docs/rate.md)."""
    made = []

    def make(*args, **kwargs):
        sup = make_supervisor(*args, **kwargs)
        control = sup.control

        def scheduled(t_ns):
            for at_s, value in ((20.1, 0.3), (23.1, math.nan)):
                if abs(t_ns * 1e-9 - at_s) < 1e-6:
                    sup.console.manual.command(t_ns, value)
            return control(t_ns)
        sup.control = scheduled
        made.append(sup)
        return sup
    make_supervisor = rate_loop.make_supervisor
    monkeypatch.setattr(rate_loop, 'make_supervisor', make)
    trace = rate_loop.run_field_pass('seed_rig', 'gpc_preview', duration_s=29.0).trace
    manual = (trace.t_s > 20.1 + 1e-6) & (trace.t_s <= 22.1 + 1e-6)
    assert np.all(trace.duty_pct[manual] == 30.0)
    before = trace.target_lpm[trace.t_s <= 20.1 + 1e-6][-1]
    assert before > 18.0 and trace.nozzle_lpm[trace.t_s <= 23.1].max() > 1.12 * before
    assert rate_loop.recovery_s(trace, 23.1) < 4.0


class _Console(Node):
    """Feeds the rate controller a steady flow and pressure, and the console's commands."""

    def __init__(self, **kwargs):
        super().__init__('console_injector', **kwargs)
        self.pubs = {t.name: msg_defs.publisher(self, t) for t in
                     (msg_defs.FLOW_MEASURED, msg_defs.FLOW_PRESSURE, msg_defs.TANK_FILL,
                      msg_defs.RATE_BUMP, msg_defs.RATE_MANUAL)}
        self.pressure_pa = 1.4e5
        self.create_timer(0.05, self._tick)

    def _tick(self):
        stamp = self.get_clock().now().to_msg()
        self.pubs[msg_defs.FLOW_MEASURED.name].publish(msg_defs.joint_state(
            msg_defs.FLOW_MEASURED, stamp, velocity=18.67 / msg_defs.LPM_PER_M3S))
        p = msg_defs.FLOW_PRESSURE.msg_type()
        p.header.stamp, p.fluid_pressure = stamp, self.pressure_pa
        self.pubs[msg_defs.FLOW_PRESSURE.name].publish(p)

    def send(self, topic, value):
        msg = topic.msg_type()
        msg.data = value
        self.pubs[topic.name].publish(msg)


def test_bump_manual_and_tank_through_the_node():
    status_name = msg_defs.RATE_CONTROLLER_DIAGNOSTIC.status_name('/rate_controller')
    with SimGraph() as graph:
        rec = graph.record([msg_defs.DIAGNOSTICS, msg_defs.FLOW_VALVE_COMMAND,
                            msg_defs.CONSOLE_COUNTERS])
        # Diagnostics every 0.1 s (default 1 s): each step below waits for the next report.
        ctrl = graph.add(RateControllerNode, sim_time=False,
                         params={'speed_source': 'simulated', 'manual_duty_timeout_s': 30.0,
                                 'diagnostics_period_s': 0.1})
        inj = graph.add(_Console, sim_time=False)
        graph.spin_until(lambda: all(inj.pubs[t.name].get_subscription_count() > 0 for t in (
            msg_defs.RATE_BUMP, msg_defs.RATE_MANUAL, msg_defs.TANK_FILL)), 10.0)

        def last(key, want):
            def check():
                found = [dict((v.key, v.value) for v in s.values)
                         for s in statuses(rec, status_name)]
                return found and found[-1].get(key) == want
            return check
        inj.send(msg_defs.TANK_FILL, 0.5)                        # m^3
        inj.send(msg_defs.RATE_BUMP, 1)
        graph.spin_until(last('rate_bump_pct', '10'), 10.0)
        graph.spin_until(last('target_rate_lha', '220'), 5.0)
        inj.send(msg_defs.RATE_MANUAL, 0.25)
        graph.spin_until(last('manual_duty_pct', '25'), 10.0)
        message = statuses(rec, status_name)[-1].message
        assert message.startswith('manual mode: valve duty +25 %')
        commands = rec.messages[msg_defs.FLOW_VALVE_COMMAND.name]
        assert msg_defs.joint_value(msg_defs.FLOW_VALVE_COMMAND, commands[-1][1],
                                    'effort') == 0.25
        inj.pressure_pa = 9e5                                    # above the 8 bar gate
        graph.spin_until(lambda: msg_defs.joint_value(
            msg_defs.FLOW_VALVE_COMMAND, rec.messages[msg_defs.FLOW_VALVE_COMMAND.name][-1][1],
            'effort') == 0.0, 10.0)
        inj.send(msg_defs.RATE_MANUAL, math.nan)
        inj.send(msg_defs.RATE_BUMP, 0)
        graph.spin_until(last('manual_mode', 'off'), 10.0)
        graph.spin_until(last('rate_bump_pct', '0'), 5.0)
        counters = rec.messages[msg_defs.CONSOLE_COUNTERS.name][-1][1]
        tank = dict(zip(counters.name, counters.position))
        c = ctrl.supervisor.console.counters
        assert 0.0 < c.volume_l and 0.5 - tank[msg_defs.COUNTER_JOINTS[0]] == pytest.approx(
            tank[msg_defs.COUNTER_JOINTS[1]], abs=1e-9)
        # A new design (cleanup, configure) keeps the machine's counters.
        ctrl.trigger_deactivate()
        tank_l = c.tank_l
        ctrl.trigger_cleanup()
        ctrl.trigger_configure()
        assert ctrl.supervisor.console.counters.tank_l == tank_l < 500.0


def test_a_new_design_keeps_the_machines_counters_bump_and_mode():
    sup = RateSupervisor({'speed_source': 'twist'})
    sup.console.counters.fill(100.0)
    for k in range(8):
        feed(sup, k)
    sup.console.bump.command(3)
    sup.console.manual.command(8 * TS_NS, 0.0)
    new = RateSupervisor({'speed_source': 'twist', 'rate_bump_step_pct': 20.0})
    new.console.take_over(sup.console)
    old, c = sup.console.counters, new.console.counters
    assert (c.tank_l, c.volume_l, c.area_m2) == (old.tank_l, old.volume_l, old.area_m2)
    assert 0.0 < c.volume_l and c.tank_l == pytest.approx(100.0 - c.volume_l)
    # 3 steps of the new 20 % are beyond the 50 % bound: 2 steps.
    assert new.console.bump.pct == 40.0 and new.console.manual.mode == 'hold'
