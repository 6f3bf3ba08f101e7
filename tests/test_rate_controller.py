"""The rate layer's core: the formula and units, sections and width, the nozzles' window,
the gate and floor, input conditioning and preview (ROS-free), then the node's inputs."""

import math

from geometry_msgs.msg import Quaternion, TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
import pytest

from fault_helpers import _Injector, statuses
import msg_defs
from sprayer_control.common.conditioning import refusal_text
from sprayer_control.common.health import ERROR, OK, WARN
from sprayer_control.nodes.rate_controller import RateControllerNode
from sprayer_control.rate.application import flow_lpm, KMH_PER_MS, rate_lha, speed_for_kmh
from sprayer_control.rate.controller import RateController
from sprayer_control.rate.nozzles import nozzle_type, safe_speed_window_kmh
from sprayer_control.rate.prescription import PrescriptionMap
from sprayer_control.rate.sections import BoomLayout
from sprayer_control.rate.supervisor import RateSupervisor
from sprayer_sim.harness.graph import SimGraph

TS_NS = 300_000_000
ALL_ON = (True,) * 4


def test_the_rate_formula_and_its_units():
    # Documented figure: 190 l/ha at 10 km/h on 0.5 m spacing is 1.58 l/min per nozzle.
    assert flow_lpm(190.0, 10.0, 0.5) == pytest.approx(1.5833, abs=1e-4)
    # Units by hand: 200 l/ha = 0.02 l/m²; 8 km/h over 7 m covers 8000/60 · 7 m²/min.
    assert flow_lpm(200.0, 8.0, 7.0) == pytest.approx(0.02 * 8000.0 / 60.0 * 7.0)
    assert rate_lha(flow_lpm(200.0, 8.0, 7.0), 8.0, 7.0) == pytest.approx(200.0)
    assert speed_for_kmh(200.0, flow_lpm(200.0, 8.0, 7.0), 7.0) == pytest.approx(8.0)
    assert rate_lha(10.0, 0.0, 7.0) is None
    with pytest.raises(ValueError):
        flow_lpm(-1.0, 8.0, 7.0)
    with pytest.raises(ValueError):
        flow_lpm(200.0, math.nan, 7.0)


def test_sections_and_width():
    layout = BoomLayout((4, 3, 3, 4), 0.5)
    assert layout.width_m == 7.0 and layout.nozzles == 14
    assert layout.active_width_m((True, False, False, True)) == 4.0
    assert layout.section_offsets_m() == (2.5, 0.75, -0.75, -2.5)
    with pytest.raises(ValueError, match='3 section states'):
        layout.active_width_m((True, True, True))
    with pytest.raises(ValueError):
        BoomLayout((4, 0))


def test_the_nozzle_window_message_names_the_speed_that_works():
    nozzle = nozzle_type('ARAG 11005')
    assert nozzle.flow_lpm(3.0) == pytest.approx(1.97)
    lo, hi = nozzle.speed_window_kmh(200.0, 0.5)
    # Orifice law by hand: Q(5 bar) = 1.97 sqrt(5/3); v = 600 Q / (R s).
    assert hi == pytest.approx(600.0 * 1.97 * math.sqrt(5.0 / 3.0) / 100.0)
    assert lo == pytest.approx(600.0 * 1.97 * math.sqrt(1.0 / 3.0) / 100.0)
    rc = RateController()
    fast = rc.target(200.0, 17.0, ALL_ON)
    assert fast.window == 'too_fast'
    assert rc.window_message(fast) == \
        'speed too high for ARAG 11005 at 200 l/ha: at most 15.2 km/h'
    slow = rc.target(200.0, 6.0, ALL_ON)
    assert rc.window_message(slow) == \
        'speed too low for ARAG 11005 at 200 l/ha: at least 6.9 km/h'
    assert rc.target(200.0, 10.0, ALL_ON).window is None


def test_the_speed_limits_shown_are_on_the_safe_side():
    """A speed inside the figures the operator is told is inside the window: the upper
    limit (15.26 km/h at 200 l/ha) is rounded down, the lower one (6.82) up. By hand, the
    pressure one ARAG 11005 nozzle needs at v: p = 3 (R v s / 600 / 1.97)^2 [bar]."""
    def bar(v_kmh):
        return 3.0 * (200.0 * v_kmh * 0.5 / 600.0 / 1.97) ** 2
    rc = RateController()
    for v in (17.0, 6.0):
        target = rc.target(200.0, v, ALL_ON)
        shown = float(rc.window_message(target).split()[-2])
        assert 1.0 <= bar(shown) <= 5.0
        # One step of the last digit further out is outside the window.
        assert not 1.0 <= bar(shown + (0.1 if v > 10 else -0.1)) <= 5.0
    assert bar(15.3) > 5.0 and bar(6.8) < 1.0
    assert safe_speed_window_kmh(6.8, 15.0) == (6.8, 15.0)           # on the grid: kept
    assert safe_speed_window_kmh(6.81, 15.29) == (6.9, 15.2)


def test_regulation_off_floor_gate_and_width_basis():
    rc = RateController({'regulation_min_speed_kmh': 2.0, 'min_flow_per_nozzle_lpm': 1.0,
                         'line_max_pressure_bar': 4.0})
    assert rc.target(200.0, 1.0, ALL_ON).off == 'speed'
    assert rc.target(200.0, 8.0, (False,) * 4).off == 'sections'
    assert rc.target(200.0, None, ALL_ON).off == 'no_speed'
    floor = rc.target(50.0, 8.0, ALL_ON)         # 4.67 l/min needed, 14 l/min floor
    assert floor.limit == 'floor' and floor.flow_lpm == pytest.approx(14.0)
    gate = rc.target(200.0, 17.0, ALL_ON)        # 39.7 l/min needs 6.2 bar
    cap = 14 * 1.97 * math.sqrt(4.0 / 3.0)
    assert gate.limit == 'gate' and gate.flow_lpm == pytest.approx(cap)
    # A line reading above the gate brings the setpoint down by the orifice law.
    measured = rc.target(200.0, 8.0, ALL_ON, pressure_bar=9.0, flow_lpm_=20.0)
    assert measured.flow_lpm == pytest.approx(20.0 * math.sqrt(4.0 / 9.0))
    full = RateController({'width_basis': 'full'}).target(200.0, 8.0, (True, False, False,
                                                                       False))
    assert full.flow_lpm == pytest.approx(flow_lpm(200.0, 8.0, 7.0))


def test_setpoints_ahead_hold_where_regulation_will_be_off():
    rc = RateController()
    flows = rc.future_flows([200.0] * 4, [8.0, 8.0, 8.0, 8.0],
                            [ALL_ON, (False,) * 4, (False,) * 4, ALL_ON])
    assert flows.tolist() == pytest.approx([flow_lpm(200.0, 8.0, 7.0)] * 4)
    assert rc.future_flows([200.0], [8.0], [(False,) * 4]) is None


def feed(sup, k, speed_kmh=8.0, states=ALL_ON, flow=18.67, pressure=1.4):
    """Offer one sample of every input at instant k and control."""
    t = k * TS_NS
    sup.on_speed(t, t, speed_kmh / KMH_PER_MS)
    sup.on_sections(t, t, states)
    step = sup.control(t)
    sup.on_flow(t, t, flow)
    sup.on_pressure(t, t, pressure)
    return step


def test_bad_speed_and_section_inputs_are_refused_like_every_measurement():
    sup = RateSupervisor()
    feed(sup, 1)
    t = 2 * TS_NS
    assert sup.on_speed(t, t, math.nan) == 'not_finite'
    assert sup.on_speed(t, t, 100.0) == 'implausible'            # 360 km/h
    assert sup.on_speed(t, t, 2.22 + 3.0) == 'rate'              # 10 m/s² in 0.3 s
    assert sup.on_speed(t, t + 10**10, 2.22) == 'future_stamp'
    assert sup.on_sections(t, t, (True, True)) == 'wrong_length'
    health = sup.health(t)
    assert health.values['rejected_speed_rate'] == 1
    assert health.values['rejected_sections_wrong_length'] == 1


def test_speed_lost_holds_the_valve_and_the_fallback_takes_over():
    sup = RateSupervisor({'fallback_speed': True})
    for k in range(1, 6):
        feed(sup, k)
    # Primary stops; the fallback reports.
    for k in range(6, 12):
        t = k * TS_NS
        sup.on_speed(t, t, 8.0 / KMH_PER_MS, fallback=True)
        step = sup.control(t)
        sup.on_flow(t, t, 18.67)
    assert step.speed_source == 'fallback' and step.target.flow_lpm is not None
    assert sup.health(11 * TS_NS).message == \
        'primary ground speed stale: using the fallback speed'
    for k in range(12, 18):
        t = k * TS_NS
        step = sup.control(t)
        sup.on_flow(t, t, 18.67)
    assert step.target.off == 'no_speed' and step.duty_pct == 0.0
    health = sup.health(17 * TS_NS)
    assert (health.level, health.message) == (ERROR, 'ground speed lost: valve held')


def test_stale_sections_keep_the_last_states_and_warn():
    sup = RateSupervisor()
    feed(sup, 1, states=(True, True, False, False))
    for k in range(2, 12):
        t = k * TS_NS
        sup.on_speed(t, t, 8.0 / KMH_PER_MS)
        step = sup.control(t)
        sup.on_flow(t, t, 9.33)
    assert step.states == (True, True, False, False)
    health = sup.health(11 * TS_NS)
    assert (health.level, health.message) == (WARN, 'section states stale: keeping the last ones')


def test_simulated_speed_for_stationary_tests():
    sup = RateSupervisor({'speed_source': 'simulated', 'simulated_speed_kmh': 10.0})
    t = TS_NS
    sup.on_sections(t, t, ALL_ON)
    step = sup.control(2 * t)
    assert step.speed_source == 'simulated'
    assert step.target.flow_lpm == pytest.approx(flow_lpm(200.0, 10.0, 7.0))


def test_the_window_diagnostic_fires_with_the_speed_range():
    sup = RateSupervisor()
    for k in range(1, 8):
        feed(sup, k, speed_kmh=17.0, flow=39.7, pressure=6.2)
    health = sup.health(7 * TS_NS)
    assert (health.level, health.message) == \
        (WARN, 'speed too high for ARAG 11005 at 200 l/ha: at most 15.2 km/h')
    assert health.values['nozzle_window_kmh'] == '6.9-15.2'


class Plan:
    """A speed step 10 samples ahead."""

    def __init__(self, t_step_s):
        self.t_step_s = t_step_s

    def speeds_kmh(self, times_s):
        return np.where(np.asarray(times_s) >= self.t_step_s, 12.0, 8.0)

    def sections(self, times_s):
        return None


def duties(preview, plan):
    sup = RateSupervisor({'preview': preview}, plan=plan)
    out = []
    for k in range(1, 30):
        out.append(feed(sup, k, flow=18.0 + 0.01 * k).duty_pct)
    return np.array(out)


def test_preview_changes_the_response_only_when_the_future_is_known():
    np.testing.assert_array_equal(duties(True, None), duties(False, None))
    with_plan = duties(True, Plan(6.0))
    assert not np.allclose(with_plan, duties(False, Plan(6.0)))


def test_regulation_off_is_ok_on_the_diagnostics():
    sup = RateSupervisor()
    for k in range(1, 8):
        feed(sup, k, speed_kmh=1.0)
    sup.health(7 * TS_NS)                  # the window with the start-up's first step
    for k in range(8, 12):
        feed(sup, k, speed_kmh=1.0)
    health = sup.health(11 * TS_NS)
    assert health.level == OK and health.message.startswith('regulation off below 1.5 km/h')


def test_old_twists_never_crowd_out_the_fresh_speed():
    """1 kHz of old twists (0.2 s old, within the speed timeout, and 10 s old) beside the
    real speed: every duty as without them, each refused and counted. (Before, they pushed
    the fresh speeds out of the window: 'ground speed lost: valve held'.)"""
    def run(attacked):
        sup = RateSupervisor()
        duties = []
        for k in range(1, 30):
            t = k * TS_NS
            sup.on_speed(t, t, 8.0 / KMH_PER_MS)
            if attacked:
                for j in range(300):                      # 300 per 0.3 s: 1 kHz
                    age_ns = 200_000_000 if j % 2 else 10 * 10 ** 9
                    sup.on_speed(t, t - age_ns, 3.0 / KMH_PER_MS)
            sup.on_sections(t, t, ALL_ON)
            duties.append(sup.control(t).duty_pct)
            sup.on_flow(t, t, 10.0 + 0.3 * k)
        return sup, duties
    _, clean = run(False)
    sup, attacked = run(True)
    assert attacked == clean
    health = sup.health(29 * TS_NS)
    assert health.message != 'ground speed lost: valve held'
    assert health.values['speed_kmh'] == pytest.approx(8.0)
    assert health.values['rejected_speed_out_of_order'] == 29 * 150
    assert health.values['rejected_speed_stale'] == 29 * 150


@pytest.mark.parametrize('count', [54, 60, 120, 1024])
def test_any_number_of_sections(count):
    """Per-nozzle section control: the states are bools end to end. 60 sections with 1-59
    open and 60 closed is 59 open nozzles (a float bit mask read it as 'only 60 open'); 1024
    raised OverflowError; a list of another length is refused with its length named."""
    sup = RateSupervisor({'section_nozzles': (1.0,) * count})
    states = (True,) * (count - 1) + (False,)
    for k in range(1, 4):
        t = k * TS_NS
        sup.on_speed(t, t, 8.0 / KMH_PER_MS)
        assert sup.on_sections(t, t, states) is None
        step = sup.control(t)
        sup.on_flow(t, t, 10.0)
    assert step.states == states and step.target.nozzles == count - 1
    assert step.target.flow_lpm == pytest.approx(flow_lpm(200.0, 8.0, (count - 1) * 0.5))
    assert sup.on_sections(t, t, states[:-1]) == 'wrong_length'
    assert refusal_text(sup.sections.rules, 'wrong_length', states[:-1]) == \
        f'ignored section states: {count - 1} states, {count} expected'
    health = sup.health(t)
    assert health.values['rejected_sections_wrong_length'] == 1
    assert health.values['open_sections'] == '1' * (count - 1) + '0'


# --- the vehicle's pose and frames ----------------------------------------------------------

def test_speeds_and_poses_from_another_frame_are_refused_and_counted():
    """A twist must be in the vehicle's frame and an odometry from the map's frame to the
    vehicle's ('map', 'gps', 'imu' are no vehicle)."""
    sup = RateSupervisor()
    feed(sup, 1)
    t = 2 * TS_NS
    for frame in ('map', 'gps', 'imu', ''):
        assert sup.on_speed(t, t, 2.0, frame_id=frame) == 'wrong_source'
    assert sup.on_speed(t, t, 2.22, frame_id='base_link') is None
    assert sup.on_pose(t, t, 1.0, 2.0, 0.0, 'odom', 'base_link') == 'wrong_source'
    assert sup.on_pose(t, t, 1.0, 2.0, 0.0, 'map', 'gps') == 'wrong_source'
    assert sup.on_pose(t, t, 1.0, 2.0, 0.0, 'map', 'base_link') is None
    other = RateSupervisor({'vehicle_frame_id': 'tractor', 'map_frame_id': 'field'})
    assert other.on_speed(t, t, 2.0, frame_id='base_link') == 'wrong_source'
    assert other.on_pose(t, t, 1.0, 2.0, 0.0, 'field', 'tractor') is None
    values = sup.health(t).values
    assert values['rejected_speed_wrong_source'] == 4
    assert values['rejected_pose_wrong_source'] == 2


def _zones():
    """100 l/ha for x < 50 m, 300 l/ha from 50 to 200 m; 200 l/ha elsewhere."""
    return PrescriptionMap.from_zones([([(-100, -50), (50, -50), (50, 50), (-100, 50)], 100.0),
                                       ([(50, -50), (200, -50), (200, 50), (50, 50)], 300.0)],
                                      default_rate_lha=200.0)


def test_a_nan_pose_and_a_jump_faster_than_the_vehicle_are_refused_and_counted():
    sup = RateSupervisor(prescription=_zones())
    assert sup.on_pose(0, 0, 10.0, 0.0, 0.0) is None
    assert sup.on_pose(100_000_000, 100_000_000, math.nan, 0.0, 0.0) == 'not_finite'
    assert sup.on_pose(100_000_000, 100_000_000, 0.0, 0.0, math.inf) == 'not_finite'
    # 110 m in 0.1 s (60 km/h allows 1.7 m, and 1 m of tolerance): refused.
    assert sup.on_pose(100_000_000, 100_000_000, 120.0, 0.0, 0.0) == 'rate'
    # 2 m in 0.1 s: within 16.7 m/s x 0.1 s + 1 m.
    assert sup.on_pose(200_000_000, 200_000_000, 12.0, 0.0, 0.0) is None
    feed(sup, 1)
    assert sup.last.target.rate_lha == 100.0
    # A true relocation (a fix regained far away) is taken once the vehicle could be there:
    # 108 m at 16.7 m/s plus 1 m after 6.4 s.
    t = 200_000_000 + int(6.5e9)
    assert sup.on_pose(t, t, 120.0, 0.0, 0.0) is None
    values = sup.health(TS_NS).values
    assert values['rejected_pose_not_finite'] == 2 and values['rejected_pose_rate'] == 1


def test_a_pose_that_stops_coming_is_not_used_for_the_map():
    """The pose stops in the 100 l/ha zone while the vehicle drives on: after pose_timeout_s
    the map's rate there is not used (target_rate_lha instead), WARN. (Before, the 100 l/ha
    zone's rate was applied for ever.)"""
    sup = RateSupervisor({'target_rate_lha': 250.0}, prescription=_zones())
    for k in range(1, 6):
        t = k * TS_NS
        sup.on_pose(t, t, 40.0 + k, 0.0, 0.0)
        feed(sup, k)
    assert sup.last.target.rate_lha == 100.0
    sup.health(5 * TS_NS)
    for k in range(6, 12):                                  # 1.8 s without a pose
        feed(sup, k)
    assert sup.pose is None and sup.last.target.rate_lha == 250.0
    health = sup.health(11 * TS_NS)
    assert (health.level, health.message) == \
        (WARN, 'vehicle pose stale: the map\'s rate is not used, applying 250 l/ha')
    assert health.values['pose_stale'] is True
    t = 12 * TS_NS
    sup.on_pose(t, t, 60.0, 0.0, 0.0)                       # back, in the 300 l/ha zone
    feed(sup, 13)
    assert sup.last.target.rate_lha == 300.0


def test_reversing_holds_the_valve():
    """Reversing is not spraying forward: the valve holds (as below the regulation speed)
    and the health says so. (Before, -8 km/h was applied as +8 km/h.)"""
    sup = RateSupervisor()
    for k in range(1, 8):
        feed(sup, k)
    duty_forward = sup.last.duty_pct
    for k in range(8, 12):
        feed(sup, k, speed_kmh=-8.0)
    assert sup.last.target.off == 'reversing' and sup.last.target.flow_lpm is None
    assert sup.last.duty_pct == 0.0 and duty_forward != 0.0
    sup.health(11 * TS_NS)
    feed(sup, 12, speed_kmh=-8.0)
    health = sup.health(12 * TS_NS)
    assert (health.level, health.message) == (WARN, 'reversing: valve held')
    assert RateController().target(200.0, -1.0, ALL_ON).off == 'speed'    # creeping


def test_a_fallback_speed_that_disagrees_is_reported_and_not_trusted():
    """Both sources known: they agree within max(10 %, 0.5 km/h) of the primary. A fallback
    that disagreed the last time both were known does not replace a stale primary."""
    sup = RateSupervisor({'fallback_speed': True})
    for k in range(1, 6):
        t = k * TS_NS
        sup.on_speed(t, t, 5.0 / KMH_PER_MS, fallback=True)          # 5 against 8 km/h
        feed(sup, k)
    assert sup.last.speed_source == 'primary' and sup.fallback_agrees is False
    health = sup.health(5 * TS_NS)
    assert (health.level, health.message) == \
        (WARN, 'ground speed sources disagree: primary 8.0 km/h, fallback 5.0 km/h')
    for k in range(6, 10):                                 # the primary stops
        t = k * TS_NS
        sup.on_speed(t, t, 5.0 / KMH_PER_MS, fallback=True)
        step = sup.control(t)
        sup.on_flow(t, t, 18.67)
    assert step.target.off == 'no_speed' and step.duty_pct == 0.0
    assert sup.health(9 * TS_NS).message == \
        'ground speed lost: valve held (the fallback speed disagreed with the primary)'
    agreeing = RateSupervisor({'fallback_speed': True})
    for k in range(1, 6):
        t = k * TS_NS
        agreeing.on_speed(t, t, 7.3 / KMH_PER_MS, fallback=True)      # 0.7 km/h < 10 %
        feed(agreeing, k)
    for k in range(6, 10):
        t = k * TS_NS
        agreeing.on_speed(t, t, 7.3 / KMH_PER_MS, fallback=True)
        step = agreeing.control(t)
    assert agreeing.fallback_agrees is True and step.speed_source == 'fallback'


def test_refused_target_rates_are_counted_on_the_diagnostics():
    sup = RateSupervisor()
    feed(sup, 1)
    for rate in (-5.0, math.nan, 1e300):
        assert sup.on_target_rate(TS_NS, rate) is not None
    assert sup.target_rate_lha == 200.0
    values = sup.health(TS_NS).values
    assert values['rejected_rate_target_implausible'] == 2
    assert values['rejected_rate_target_not_finite'] == 1


def test_section_flapping_has_its_own_diagnostic():
    """Every section closing and opening at every step keeps the valve held on resume: the
    health names the flapping, not 'no flow setpoint yet'; a single restart is OK."""
    sup = RateSupervisor()
    for k in range(1, 12):
        feed(sup, k)
    sup.health(11 * TS_NS)
    for k in range(12, 16):                     # used from the next instant: 3 changes
        feed(sup, k, states=ALL_ON if k % 2 else (False,) * 4)
    health = sup.health(15 * TS_NS)
    assert health.level == WARN
    assert health.message == ('sections flapping: 3 changes in 1.2 s, the valve holds 1 s '
                              'at each restart')
    assert health.values['section_changes'] == 3
    feed(sup, 16)                                           # open: one restart
    health = sup.health(16 * TS_NS)
    assert (health.level, health.message) == \
        (OK, 'regulation resuming: valve held 1 s while the flowmeter catches up')


# --- the node -------------------------------------------------------------------------------

def _stamped(msg, t_ns):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 10 ** 9)
    return msg


def test_the_node_reads_frames_and_any_number_of_sections_and_counts_refusals():
    """On the running node: twists and odometry from other frames, a NaN pose and a
    section message of the wrong length are refused and counted on /diagnostics; 60 section
    states arrive as 60 bools."""
    status_name = msg_defs.RATE_CONTROLLER_DIAGNOSTIC.status_name('/rate_controller')
    with SimGraph() as graph:
        diag = graph.record([msg_defs.DIAGNOSTICS])
        ctrl = graph.add(RateControllerNode, sim_time=False,
                         params={'section_nozzles': (1.0,) * 60, 'speed_source': 'odometry',
                                 'prescription_file': '', 'diagnostics_period_s': 0.1})
        inj = graph.add(_Injector, sim_time=False)
        graph.spin_until(lambda: ctrl.count_publishers(msg_defs.VEHICLE_ODOMETRY.name) > 0 and
                         ctrl.count_publishers(msg_defs.SECTION_STATES.name) > 0, 10.0)
        now = inj.get_clock().now().nanoseconds
        for k, (frame, child, x) in enumerate([('map', 'base_link', 1.0), ('map', 'gps', 1.0),
                                               ('odom', 'base_link', 1.0),
                                               ('map', 'base_link', math.nan)]):
            odom = _stamped(Odometry(), now - 10 ** 6 * (10 - k))
            odom.header.frame_id, odom.child_frame_id = frame, child
            odom.pose.pose.position.x = x
            odom.pose.pose.orientation.w = 1.0
            odom.twist.twist.linear.x = 2.0
            inj.pubs[msg_defs.VEHICLE_ODOMETRY.name].publish(odom)
        twist = _stamped(TwistStamped(), now)
        twist.header.frame_id = 'base_link'
        inj.pubs[msg_defs.VEHICLE_TWIST.name].publish(twist)    # not subscribed: odometry
        states = (True,) * 59 + (False,)
        inj.pubs[msg_defs.SECTION_STATES.name].publish(
            msg_defs.section_states_msg(_stamped(TwistStamped(), now).header.stamp, states))
        inj.pubs[msg_defs.SECTION_STATES.name].publish(
            msg_defs.section_states_msg(_stamped(TwistStamped(), now + 1).header.stamp,
                                        states[:-1]))

        def counted():
            found = [dict((v.key, v.value) for v in s.values)
                     for s in statuses(diag, status_name)]
            return found and found[-1].get('rejected_sections_wrong_length') == '1' and \
                found[-1].get('rejected_pose_not_finite') == '1' and found[-1]
        graph.spin_until(counted, 15.0)
        values = counted()
        s = ctrl.supervisor
        assert s.poses.rejected == {'wrong_source': 2, 'not_finite': 1}
        assert s.speed.rejected == {'wrong_source': 1}      # the twist is in the child frame
        assert values['rejected_pose_wrong_source'] == '2'
        assert values['rejected_speed_wrong_source'] == '1'
        assert s.sections.latest(now + 2).value == states


def test_a_quaternion_that_is_no_rotation_is_a_nan_heading_and_refused():
    """An odometry message's default orientation (all zero) read as heading 0 before; a
    scaled quaternion gives the unit one's heading (30 degrees about z, by hand)."""
    half = math.radians(30.0) / 2.0
    unit = Quaternion(z=math.sin(half), w=math.cos(half))
    scaled = Quaternion(z=3.0 * math.sin(half), w=3.0 * math.cos(half))
    assert msg_defs.yaw_of(unit) == pytest.approx(math.radians(30.0))
    assert msg_defs.yaw_of(scaled) == pytest.approx(math.radians(30.0))
    assert math.isnan(msg_defs.yaw_of(Quaternion(w=0.0)))
    assert math.isnan(msg_defs.yaw_of(Quaternion(x=math.inf, w=1.0)))
    sup = RateSupervisor(prescription=_zones())
    assert sup.on_pose(100_000_000, 100_000_000, 1.0, 2.0,
                       msg_defs.yaw_of(Quaternion(w=0.0))) == 'not_finite'


def test_an_odometry_message_reads_back_as_the_pose_it_was_made_from():
    stamp = _stamped(Odometry(), 5).header.stamp
    msg = msg_defs.odometry_msg(stamp, ('map', 'base_link'), 3.0, -4.0, 2.5, 3.3)
    p = msg.pose.pose
    assert (p.position.x, p.position.y, msg_defs.yaw_of(p.orientation)) == \
        pytest.approx((3.0, -4.0, 2.5))
    assert (msg.header.frame_id, msg.child_frame_id, msg.twist.twist.linear.x) == \
        ('map', 'base_link', 3.3)
