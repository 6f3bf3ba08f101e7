"""The full boom's controller: the decomposition's decoupling on the plant's geometry, each
loop against today's single-wing controller, echoes, failover, ISO 4254-6, override, and
closed loops on the full-boom plant."""

import math

import numpy as np
import pytest

from sprayer_control.boom.controller import BoomController
from sprayer_control.boom.full_controller import (FULL_BOOM_PARAMS, FullBoomController,
                                                  loop_configs, LOOPS, ModeDecomposition,
                                                  select_echo, sensitivity_factor)
from sprayer_control.boom.full_supervisor import FullBoomSupervisor
from sprayer_control.boom.layouts import layout_settings
from sprayer_control.boom.model import LIFT_GAIN, PendulumSuspension, SEED_PID
from sprayer_control.common.health import ERROR, OK, WARN
from sprayer_control.common.params import defaults
from sprayer_sim.loops.full_boom_loop import simulate_full_boom
from sprayer_sim.plants.full_boom import FullBoom
from sprayer_sim.sensors.ultrasonic import UltrasonicSensor

LAYOUTS = [(-12.0, 0.0, 12.0), (-12.0, -5.0, 0.0, 5.0, 12.0), (-12.0, -7.0, 7.0, 12.0),
           (-12.0, 12.0), (0.0,), (-12.0, -8.0, -1.0, 1.0, 8.0, 12.0), (-11.0, 0.5, 9.0)]
TS_NS = 10_000_000


def _static_heights(boom, y, lift, roll_cyl, left, right, roll_gain):
    """Sensor heights [m] of the plant's geometry at rest (FullBoom.point_weights), the
    flexible booms at their static deflection (Gb(0) x plus the base roll's lever)."""
    phi = roll_gain * roll_cyl
    state = np.array([boom.height0_m + boom.lift_ratio * lift, phi, left, right,
                      LIFT_GAIN * left - phi * boom.reference_lever_m,
                      LIFT_GAIN * right + phi * boom.reference_lever_m])
    return boom.point_weights(np.asarray(y)) @ state


# --- the decomposition ------------------------------------------------------------------

@pytest.mark.parametrize('layout', LAYOUTS)
def test_moving_one_actuator_shows_only_in_its_own_loop(layout):
    """The plant's static geometry as the second method: the lift or the roll cylinder
    moved alone (from a random pose, on a random ground) changes the lift's and the roll's
    measurements only in its own loop, by its mode's static gain, whatever the sensors (the
    cylinders' share covers what they cannot see). A wing measures its own sensors over
    their ground: any cylinder's move changes it by the least-squares fold of the height
    change at its sensors (the plant's), scaled to its outermost sensor; a one-sensor wing
    by that sensor's height change, its own cylinder by Gb(0) x lever / 7 m, the other
    wing's by nothing."""
    boom = FullBoom(sensor_y_m=layout)
    c = defaults(FULL_BOOM_PARAMS)
    gains = np.array([1.0, c['roll_gain_rad_m'] * 12.0, LIFT_GAIN, LIFT_GAIN])
    dec = ModeDecomposition(layout)
    valid = np.ones(len(layout), bool)
    rng = np.random.default_rng(len(layout))
    observed = dec.observed(valid)
    for _ in range(3):
        pose = rng.uniform(-0.03, 0.03, 4)
        ground = rng.uniform(-0.2, 0.2, len(layout))
        h0 = _static_heights(boom, layout, *pose, c['roll_gain_rad_m']) - ground - 1.0
        base = dec.modes(h0, valid, gains * pose)
        for j in range(4):
            moved = pose.copy()
            moved[j] += 0.01
            h1 = _static_heights(boom, layout, *moved, c['roll_gain_rad_m']) - ground - 1.0
            e = dec.modes(h1, valid, gains * moved)
            expected = np.where(np.arange(4) == j, gains * 0.01, 0.0)
            check = observed & (np.arange(4) < 2)
            np.testing.assert_allclose((e - base)[check], expected[check], atol=1e-12)
            for k, side in ((2, -1), (3, 1)):
                if not observed[k]:
                    continue
                on = dec.side == side
                shape = np.clip(np.abs(boom.sensor_y_m[on]) - 2.0, 0.0, None)
                outer = shape.max()
                change = (shape @ (h1 - h0)[on]) / (shape @ shape) * outer
                assert e[k] - base[k] == pytest.approx(change, abs=1e-12)
                if on.sum() == 1:
                    assert e[k] - base[k] == pytest.approx((h1 - h0)[on][0], abs=1e-12)
                if j == k:
                    assert e[k] - base[k] == pytest.approx(0.01 * LIFT_GAIN * outer / 7.0)
                elif j == 5 - k:
                    assert e[k] - base[k] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize('layout', LAYOUTS)
def test_the_wings_take_the_rolls_tilt_the_roll_loop_does_not_see_them(layout):
    """The split on the plant's static geometry: after a roll (cylinder or chassis: the
    sensors cannot tell), moving the lift and wing cylinders by what their loops then
    measure brings each wing's sensors back to their heights before it where a wing has
    one sensor (three-sensor layouts, exactly), else to their least-squares best (the
    residual orthogonal to the fold's shape at them); the roll loop's measurement is the
    same before and after the wings' move (it sees the tilt as if the wings were straight:
    the wings' antisymmetric fold is what it re-centres). A wing's measurement is its own
    sensors' height, so its correction is that change over Gb(0) x lever / 7 m."""
    boom = FullBoom(sensor_y_m=layout)
    c = defaults(FULL_BOOM_PARAMS)
    gains = np.array([1.0, c['roll_gain_rad_m'] * 12.0, LIFT_GAIN, LIFT_GAIN])
    dec = ModeDecomposition(layout)
    valid = np.ones(len(layout), bool)
    observed = dec.observed(valid)
    if not observed[2:].any():
        return
    ground = np.random.default_rng(3).uniform(-0.2, 0.2, len(layout))

    def heights(pose):
        return _static_heights(boom, layout, *pose, c['roll_gain_rad_m']) - ground - 1.0
    pose = np.zeros(4)
    before = heights(pose)
    pose[1] = 0.01                       # the roll cylinder: 0.18 m at the tips
    e = dec.modes(heights(pose), valid, gains * pose)
    if observed[1]:
        assert e[1] == pytest.approx(gains[1] * 0.01 + dec.modes(before, valid, 0 * pose)[1])
    e0 = dec.modes(before, valid, 0 * pose)
    corr = pose.copy()
    # A wing's measurement is its outermost sensor's height: Gb(0) x lever / 7 m per m.
    regulated = gains * np.r_[1.0, 1.0, dec.wing_point_scale]
    for k in (0, 2, 3):
        if observed[k]:
            corr[k] -= (e[k] - e0[k]) / regulated[k]
    after = heights(corr)
    e_after = dec.modes(after, valid, gains * corr)
    if observed[1]:
        assert e_after[1] == pytest.approx(e[1], abs=1e-12)
    for k, side in ((2, -1), (3, 1)):
        on = dec.side == side
        if not observed[k]:
            continue
        shape = dec.effect[on, k]
        change = after[on] - before[on]
        if on.sum() == 1 and 0.0 in layout:
            assert change == pytest.approx(0.0, abs=1e-12)
        elif np.all(np.abs(boom.sensor_y_m[dec.side == 0]) < 1e-12):
            assert abs(shape @ change) < 1e-9 * (1 + np.abs(change).sum())
        else:           # a centre sensor off the axis: the lift takes some of the roll too
            assert np.abs(change).max() < 0.2 * np.abs(heights(pose) - before)[on].max()


def test_three_sensors_priorities():
    """Left tip, centre, right tip: lift from the centre, roll from the tips' difference;
    each wing its own tip alone, whole (its regulated point is its outermost sensor, as a
    per-wing loop's is), with the lift, roll and chassis under it included."""
    dec = ModeDecomposition((-12.0, 0.0, 12.0))
    d, p = dec.matrices(np.ones(3, bool))
    np.testing.assert_allclose(d, [[0, 1, 0], [-0.5, 0, 0.5], [1, 0, 0], [0, 0, 1]],
                               atol=1e-12)
    np.testing.assert_allclose(dec.wing_point_scale, [10 / 7, 10 / 7])
    # The roll's measurement takes out the wings' antisymmetric fold (what the tilt would
    # be with straight wings: 10/7 / 2 of the fold difference); the others take out nothing.
    np.testing.assert_allclose(p[1], [0, 0, 5 / 7, -5 / 7], atol=1e-12)
    np.testing.assert_allclose(p[[0, 2, 3]], 0.0, atol=1e-12)


def test_fewer_sensors_leave_loops_unobserved():
    dec = ModeDecomposition((-12.0, 0.0, 12.0))
    assert dec.observed([False, True, True]).tolist() == [True, False, False, True]
    assert dec.observed([True, False, True]).tolist() == [False, True, True, True]
    assert ModeDecomposition((0.0,)).configured().tolist() == [True, False, False, False]
    # Without a centre sensor the lift is served by all of them.
    assert ModeDecomposition((-12.0, 12.0)).observed([True, False]).tolist() == [
        True, False, True, False]


# --- each loop is today's controller ------------------------------------------------------

def _drive(full, sequence, cylinders):
    """Feed full's sensors ``sequence`` (steps, n) and cylinders (steps, 4); its commands."""
    out = []
    for k, (heights, cyl) in enumerate(zip(sequence, cylinders)):
        t = (k + 1) * TS_NS
        for i, h in enumerate(heights):
            full.on_echoes(i, t - 1, t - 1, float(h))
        full.on_cylinders(t - 1, t - 1, list(cyl))
        out.append(full.control(t).voltages_v)
    return np.array(out)


def _today(config, heights, cylinder):
    ctrl = BoomController(config)
    return np.array([ctrl.step(float(h), float(x), 0.0).voltage_v
                     for h, x in zip(heights, cylinder)])


@pytest.mark.parametrize('loop', LOOPS)
def test_each_loop_driven_alone_is_todays_controller(loop):
    """Five sensors (every mode seen): a sensor pattern that is one mode's alone, with a
    moving cylinder, gives that loop exactly the commands of a BoomController fed the same
    heights: a wing its outermost sensor's height (10/7 of the fold at 7 m), the lift and
    the roll their mode through their slow band (the numbers of banded(): 0.02 of a
    deviation within ±5 cm, ±15 cm). The wings use the seed tuning as it is. A lift or
    roll pattern also reaches the wings (they measure their own sensors); nothing else
    crosses."""
    layout = (-12.0, -5.0, 0.0, 5.0, 12.0)
    full = FullBoomController({'sensor_y_m': layout})
    k = LOOPS.index(loop)
    t = np.arange(400) * 0.01
    mode = 0.1 * np.sin(1.3 * t) + 0.05 * (t > 1.0)
    heights = 1.0 + np.outer(mode, ModeDecomposition(layout).effect[:, k])
    cyl = np.zeros((t.size, 4))
    cyl[:, k] = 0.01 * np.cos(0.7 * t)
    volts = _drive(full, heights, cyl)
    cfg = loop_configs({'sensor_y_m': layout})[k]
    band = {'lift': 0.05, 'roll': 0.15}.get(loop)
    if band is None:
        fed = mode * 10.0 / 7.0
    else:
        inner = np.clip(mode, -band, band)
        fed = 0.02 * inner + mode - inner
        assert np.abs(fed - mode).max() > 0.01          # the band acted
    np.testing.assert_allclose(volts[:, k], _today(cfg, 1.0 + fed, cyl[:, k]), atol=1e-12)
    others = [j for j in range(4) if j != k and not (loop in ('lift', 'roll') and j >= 2)]
    assert np.abs(volts[:, others]).max() < 1e-12
    if loop in ('lift', 'roll'):
        assert np.abs(volts[:, 2:]).max() > 1e-3
    if loop in ('left', 'right'):
        assert (cfg['kp'], cfg['ki'], cfg['kd'], cfg['tf_s']) == SEED_PID


def test_the_lift_and_roll_scaling():
    """Lift and roll: the seed's static loop gain, Gb(0) / g times the seed's gains; the
    roll further by roll_gain_scale, the wings by wing_gain_scale; sensitivity multiplies
    every outer gain."""
    c = defaults(FULL_BOOM_PARAMS)
    lift, roll, left, _ = loop_configs({})
    assert lift['kp'] * c['lift_ratio'] == pytest.approx(SEED_PID[0] * LIFT_GAIN)
    assert roll['ki'] * c['roll_gain_rad_m'] * 12.0 == pytest.approx(
        SEED_PID[1] * LIFT_GAIN * 0.05)
    assert lift['safe_raise_m'] == pytest.approx(0.05 * LIFT_GAIN) and roll['safe_raise_m'] == 0
    assert [sensitivity_factor(s) for s in (1, 5, 9)] == pytest.approx([0.5, 1.0, 2.0])
    assert loop_configs({'sensitivity': 9})[2]['kd'] == pytest.approx(2.0 * left['kd'])
    scaled = loop_configs({'wing_gain_scale': 0.7})
    assert [scaled[k]['ki'] for k in (2, 3)] == pytest.approx([0.7 * left['ki']] * 2)
    assert scaled[0] == lift and scaled[1] == roll      # the wings' scale is the wings'


def test_the_roll_scale_keeps_the_roll_loop_stable_at_every_sensitivity():
    """Linear roll loop (seed inner loop, the plant's default pendulum): stable with a gain
    margin at every sensitivity with the default scale; the seed's static gain is not."""
    import control
    from sprayer_control.boom.model import SEED_KPH, SEED_REDUCED_HYDRAULICS
    s = control.tf('s')
    p = PendulumSuspension()
    pend = control.tf([p.spring_nm_rad], [p.inertia_kg_m2, p.damping_nms_rad,
                                          p.stiffness_nm_rad]) * (12.0 / 0.5)
    inner = control.feedback(SEED_KPH * control.tf(*SEED_REDUCED_HYDRAULICS), 1)

    def poles(cfg):
        pid = cfg['kp'] + cfg['ki'] / s + cfg['kd'] * s / (cfg['tf_s'] * s + 1)
        loop = pid * inner * pend
        return control.poles(control.feedback(loop, 1)), control.margin(loop)[0]
    for sens in (1, 5, 10):
        pl, gm = poles(loop_configs({'sensitivity': sens})[1])
        assert pl.real.max() < 0 and gm > 1.3
    assert poles(loop_configs({'roll_gain_scale': 1.0})[1])[0].real.max() > 0


# --- target modes -------------------------------------------------------------------------

@pytest.mark.parametrize('mode', ['soil', 'crop', 'hybrid'])
def test_the_target_modes_pick_the_echoes_the_sensor_model_reports(mode):
    """The ultrasonic model in each echo mode as the second method: a 0.4 m canopy that
    always echoes over soil 1.5 m below the sensor."""
    sensor = UltrasonicSensor(noise_std_m=0.0, canopy_height_m=0.4, canopy_density=1.0,
                              echo_mode=mode)
    ping = sensor.ping(1.5)
    picked = select_echo(mode, 1.1, 1.5)
    if mode == 'soil':               # the sensor's soil echo is hidden; the last echo is it
        assert ping.status == 'hidden' and picked == 1.5
    else:
        assert picked == pytest.approx(ping.range_m, abs=1e-12)
    bare = UltrasonicSensor(noise_std_m=0.0, echo_mode=mode).ping(1.5)
    assert select_echo(mode, 1.5, 1.5) == pytest.approx(bare.range_m)


def test_crop_mode_warns_without_canopy_cover():
    full = FullBoomController({'target_mode': 'crop'})
    for k in range(50):
        t = (k + 1) * TS_NS
        for i in range(3):
            first = 0.6 if (k + i) % 10 < 3 else 1.0             # 30 % cover
            full.on_echoes(i, t - 1, t - 1, first, 1.0)
        full.on_cylinders(t - 1, t - 1, [0.0] * 4)
        step = full.control(t)
    assert full.canopy_cover(0) == pytest.approx(0.3)
    assert full.sensors[0].latest(TS_NS * 51).value in (0.6, 1.0)      # the first echo
    health = full.health(TS_NS * 51)
    assert health.level == WARN and 'canopy cover 30 %' in health.message
    assert step.steps[0].mode == 'control'


# --- failover, ISO 4254-6, override: on the plant -----------------------------------------

def _run(duration_s, **kw):
    full = FullBoomController(kw.pop('config', {}))
    return full, simulate_full_boom(full, FullBoom(dt_s=0.01), duration_s, **kw)


def test_a_lost_tip_sensor_holds_then_raises_its_wing_while_the_others_control():
    """Left tip stale from 3 s to 10 s, the mount heaving: the left wing holds from
    height_hold_s (60 ms) after its last reading and from height_timeout_s (0.5 s) raises
    its cylinder by safe_raise_m (0.05 m, 0.5 m at the 7 m point) at 0.01 m/s, never lowering;
    the roll holds; the lift and the right wing control on: the right tip at target, the
    right half within the lift's band."""
    full, tr = _run(13.0, sensor_faults={0: [(3.0, 10.0, 'stale')]},
                    mount=lambda t: (0.1 * math.sin(t), 0.0, 0.0))
    c, p = tr.control, tr.plant
    modes = c['modes']
    tc = c['t_s']
    lost = (tc > 3.0) & (tc <= 10.0)
    assert set(modes[lost, 0]) == {'control'} and set(modes[lost, 3]) == {'control'}
    first_hold = tc[np.flatnonzero((modes[:, 2] == 'hold_no_height') & (tc > 2.0))[0]]
    first_raise = tc[np.flatnonzero((modes[:, 2] == 'fault_raise') & (tc > 2.0))[0]]
    # Last reading stamped 2.98 s (50 Hz), used from 2.99 s.
    assert first_hold == pytest.approx(2.98 + 0.07, abs=0.011)
    assert first_raise == pytest.approx(2.98 + 0.51, abs=0.011)
    assert set(modes[lost & (tc > first_raise), 1]) == {'fault_raise'}   # roll: held
    # The raise starts from the hold's reference (never below the cylinder) just before it.
    held = c['refs_m'][np.flatnonzero(tc == first_raise)[0] - 1, 2]
    refs = c['refs_m'][(tc >= first_raise) & (tc <= 9.0), 2]
    # The raise's amount (the reference then follows the cylinder's overshoot up, tens of
    # µm: the mount heaves 0.1 m and the lift, banded, leaves most of it to the wings).
    assert refs.max() == pytest.approx(held + 0.05, abs=5e-5)
    assert 0.0 <= np.diff(refs).min() and np.diff(refs).max() <= 0.01 * 0.01 + 1e-12
    x_left = p['cylinders_m'][:, 2]
    t = p['t_s']
    raising = (t >= first_raise) & (t <= 10.0)
    assert x_left[raising][-1] - x_left[raising][0] == pytest.approx(0.05, abs=0.005)
    assert np.diff(x_left[raising]).min() > -1e-6                        # never lowered
    right = FullBoom().nozzle_y_m > 2.0
    band = (t > 3.5) & (t < 10.0)
    # The right wing holds its tip; the lift, slow within its ±5 cm band, lets the centre
    # ride part of the mount's 0.1 m heave: the right half within the band + 2.5 cm (7.1 cm).
    assert np.abs(p['nozzle_m'][band, -1] - 1.0).max() < 0.03
    assert np.abs(p['nozzle_m'][np.ix_(band, right)] - 1.0).max() < 0.05 + 0.025
    assert modes[-1].tolist() == ['control'] * 4
    health = full.health(int(13e9))        # the window: the whole run
    assert health.level == ERROR
    assert health.message == 'roll: height lost, held; left: height lost, raising'
    # At 0.01 s no cylinder position yet (a WARN, not the ERROR of one lost), at 0.02 s no
    # reading yet.
    assert health.values['left_modes'] == \
        'control, fault_raise, hold_no_height, stop_no_cylinder'
    assert health.values['right_modes'] == 'control, hold_no_height, stop_no_cylinder'
    assert health.values['sensor0_valid'] is True
    full.control(int(13.01e9))
    assert full.health(int(13.01e9)).level == OK


def test_a_lost_wing_sensor_gives_that_loop_todays_hold_and_raise():
    """Composition check: while its sensor is lost the left loop's commands are those of a
    BoomController with its tuning given no height and the same cylinder positions."""
    full = FullBoomController()
    today = BoomController(loop_configs({})[2])
    rng = np.random.default_rng(1)
    for k in range(150):
        t = (k + 1) * TS_NS
        for i in range(3):
            if i or k < 50:
                full.on_echoes(i, t - 1, t - 1, 1.0 + 0.01 * rng.standard_normal())
        x = 0.002 * math.sin(0.05 * k) - 0.0001 * k
        full.on_cylinders(t - 1, t - 1, [0.0, 0.0, x, 0.0])
        v = full.control(t).voltages_v[2]
        if k >= 50:
            age = (t - 50 * TS_NS + 1) / 1e9
            height = full.last.mode_errors_m[2]
            expected = today.step(None if math.isnan(height) else 1.0 + height, x, age)
            assert v == pytest.approx(expected.voltage_v, abs=1e-12)
        else:
            today.step(1.0 + full.last.mode_errors_m[2], x, 0.0)
    assert full.last.steps[2].mode == 'fault_raise'


def test_every_cylinder_keeps_iso_4254_6_when_all_sensors_are_lost_in_a_descent():
    """The target drops from 1.3 to 1.0 m at 3 s and every sensor is lost at 3.3 s while
    the boom comes down (0.38 m/s at the nozzles: the lift's flow limit; 0.56 m/s
    unbounded): from 0.1 s after the loss is seen (60 ms) no nozzle lowers faster than
    ISO 4254-6's 10 mm/s until the sensors are back, over one period of the wings' 7.8 Hz
    flexible mode (a flow-limited wing cylinder stopped rings it: ±50 mm/s at the tips, the
    boom's vibration, not a lowering); no cylinder lowers at all; every loop holds, then
    the lift and the wings raise."""
    _, tr = _run(8.0, targets={0.0: 1.3, 3.0: 1.0},
                 sensor_faults={i: [(3.3, 6.5, 'stale')] for i in range(3)})
    t, z = tr.plant['t_s'], tr.plant['nozzle_m']
    speed = np.gradient(z, t, axis=0)
    assert speed[(t > 3.0) & (t < 3.3)].min() < -0.3
    held = (t > 3.3 + 0.06 + 0.1) & (t < 6.5)
    period = 13                         # 0.13 s of 10 ms samples: one 7.8 Hz period
    mean = np.array([np.convolve(s, np.ones(period) / period, 'valid') for s in speed.T]).T
    assert mean[held[period // 2:-(period // 2)]].min() > -0.010
    cylinders = np.gradient(tr.plant['cylinders_m'], t, axis=0)
    assert cylinders[held][:, [0, 2, 3]].min() > -1e-4
    m = tr.control['modes'][np.searchsorted(tr.control['t_s'], [3.4, 4.0, 6.6])]
    assert m[0].tolist() == ['hold_no_height'] * 4
    assert m[1].tolist() == ['fault_raise'] * 4 and m[2].tolist() == ['control'] * 4


def test_override_takes_precedence_and_is_bumpless_back():
    """The operator raises the left wing from 3 s to 4 s (its sensor valid throughout) and
    lowers everything from 6 s to 6.5 s: manual steps ramp the cylinder reference at
    manual_speed_m_s; back to automatic the valve command continues from the one just
    before the release (no jump), and the height returns to target."""
    full, tr = _run(12.0, overrides={3.0: ('left', 'raise'), 4.0: ('left', None),
                                     6.0: ('all', 'lower'), 6.5: ('all', None)})
    c = tr.control
    tc, v, modes = c['t_s'], c['voltages_v'], c['modes']
    manual = (tc >= 3.0 - 1e-9) & (tc < 4.0 - 1e-9)
    assert set(modes[manual, 2]) == {'manual'} and set(modes[manual, 3]) == {'control'}
    refs = c['refs_m'][manual, 2]
    np.testing.assert_allclose(np.diff(refs), 0.01 * 0.01, rtol=1e-9)     # the ramp
    x = tr.plant['cylinders_m'][:, 2]
    t = tr.plant['t_s']
    # The ramp starts from the (noisy: 4.7 mm RMS) reference in use; the slow inner P lags
    # it: the cylinder ends the ramp's 10 mm second well above where the ramp began.
    assert x[np.searchsorted(t, 4.0) - 1] - refs[0] > 0.003
    for release in (4.0, 6.5):
        k = int(np.searchsorted(tc, release - 1e-9))
        assert np.all(modes[k] != 'manual') and np.all(modes[k - 1][[2]] == 'manual')
        assert np.abs(v[k] - v[k - 1]).max() < 0.01
    assert set(modes[(tc >= 6.0 - 1e-9) & (tc < 6.5 - 1e-9)].ravel()) == {'manual'}
    # Back to target: the lift and wings at once; the tilt the lowered roll cylinder left
    # past its peak (the roll loop is slow by design: its crossover is below the
    # suspension's 0.15 Hz roll mode).
    z, t = tr.plant['nozzle_m'], tr.plant['t_s']
    assert np.abs(z[-1, 22:26] - 1.0).max() < 0.02
    tilt = z[:, -1] - z[:, 0]
    after = t > 6.5
    assert np.abs(tilt[-1]) < 0.6 * np.abs(tilt[after]).max()
    assert full.health(int(12e9)).level == WARN                 # overridden in the window


def test_override_beats_the_failover():
    full, tr = _run(5.0, sensor_faults={2: [(1.0, 5.0, 'stale')]},
                    overrides={2.0: ('right', 'lower')})
    x = tr.plant['cylinders_m'][:, 3]
    t = tr.plant['t_s']
    assert tr.control['modes'][-1, 3] == 'manual'
    assert x[-1] < x[np.searchsorted(t, 2.0)] - 0.01                # lowered on command
    health = full.health(int(5e9))
    assert health.level == ERROR or 'override' in health.message


class _StuckTip(FullBoomController):
    """The left tip sensor (0) reads 1.0 m whatever the boom does."""

    def on_echoes(self, index, now_ns, stamp_ns, first_m, last_m=None):
        if index == 0:
            first_m = last_m = 1.0
        return super().on_echoes(index, now_ns, stamp_ns, first_m, last_m)


def test_a_stuck_tip_sensor_is_reported_not_tracking():
    """The left tip stuck at 1.0 m under a 1.3 m target: the left wing folds up to the end
    of its travel chasing it and /diagnostics said OK 'controlling'; the loop is off by
    0.3 m > tracking_tolerance_m (0.25 m) for more than tracking_delay_s (2 s): a WARN
    naming it, and the key-value."""
    full = _StuckTip()
    tr = simulate_full_boom(full, FullBoom(dt_s=0.01), 8.0, targets={0.0: 1.3})
    assert tr.plant['nozzle_m'][-1, 0] > 3.0                 # the left tip, folded up
    full.health(int(7e9))                                      # a window of the last second
    full.control(int(8.01e9))
    health = full.health(int(8.01e9))
    assert health.level == WARN and health.values['left_not_tracking'] is True
    assert 'left: not tracking the target (off by more than 0.25 m for 2 s)' in health.message
    assert health.values['lift_not_tracking'] is False
    assert health.values['right_not_tracking'] is False


def test_a_latched_lower_ends_at_the_floor_and_a_latched_command_times_out():
    """'lower' on every loop, latched from 1 s (it took the boom 7.8 m below the ground in
    57 s): each loop's command ends when a valid sensor under what it lowers reads
    override_min_height_m (0.3 m) and the loop regulates the target again; the boom's own
    dynamics (the inner loop's lag, the roll of the suspension) carry the lowest nozzle
    less than 7 cm past the floor. A latched 'lower' on the lift alone, where the wings keep
    the tips up, ends override_timeout_s (10 s) after its first control instant."""
    full = FullBoomController()
    tr = simulate_full_boom(full, FullBoom(dt_s=0.01), 14.0, overrides={1.0: ('all', 'lower')})
    t, z = tr.plant['t_s'], tr.plant['nozzle_m']
    assert z[t > 1.0].min() > 0.3 - 0.07 and z[t > 1.0].min() < 0.35
    tc, modes = tr.control['t_s'], tr.control['modes']
    assert set(modes[tc > 10.0].ravel()) == {'control'}
    assert np.abs(z[-1] - 1.0).max() < 0.1                   # back towards the target
    health = full.health(int(14e9))
    assert health.level >= WARN
    for name in LOOPS:
        assert f'{name}: operator override lower ended at the 0.3 m floor' in health.message
        assert health.values[f'{name}_override'] == 'automatic'

    full = FullBoomController()
    tr = simulate_full_boom(full, FullBoom(dt_s=0.01), 12.0,
                            overrides={1.0: ('lift', 'lower')})
    tc, modes = tr.control['t_s'], tr.control['modes']
    manual = tc[modes[:, 0] == 'manual']
    assert manual.min() == pytest.approx(1.0) and manual.max() == pytest.approx(10.99)
    assert set(modes[tc >= 11.0, 0]) == {'control'}
    assert tr.plant['nozzle_m'].min() > 0.8
    health = full.health(int(12e9))
    assert 'lift: operator override lower timed out after 10 s: automatic' in health.message
    assert full.health(int(12e9)).values['lift_override_events'] == ''   # a new window


def test_a_refused_override_is_on_the_diagnostics():
    sup = FullBoomSupervisor()
    with pytest.raises(ValueError, match='direction'):
        sup.on_override({'left': 2.0})
    sup.refuse_override('boom/override: 2 names, 1 velocity')
    sup.control(TS_NS)
    health = sup.health(TS_NS)
    assert health.values['refused_overrides'] == 2 and health.level >= WARN
    assert 'override refused: boom/override: 2 names, 1 velocity' in health.message
    assert 'override refused' not in sup.health(2 * TS_NS).message


def test_a_target_step_settles_every_nozzle():
    """Level boom, flat field, 3 default sensors (5 mm noise): the target steps from 1.0 to
    1.2 m at 2 s; from 4 s after the step every one of the 48 nozzles stays within ±2 cm of
    it."""
    _, tr = _run(12.0, targets={0.0: 1.0, 2.0: 1.2})
    t, z = tr.plant['t_s'], tr.plant['nozzle_m']
    assert np.abs(z[(t > 6.0)] - 1.2).max() < 0.02
    assert np.abs(z[(t > 1.0) & (t < 2.0)] - 1.0).max() < 0.02
    assert z.shape[1] == 48


def test_a_sensitivity_change_is_bumpless():
    """Two controllers fed the same readings; one goes from sensitivity 5 to 9 (outer
    gains x 2) at step 100: the command at the switch moves by far less than the gains'
    change makes of it later on."""
    a, b = FullBoomController(), FullBoomController()
    t = np.arange(300) * 0.01
    heights = 1.0 + np.outer(0.05 * np.sin(2.0 * t), [1.0, 0.3, -0.5])
    cyl = np.outer(0.005 * np.cos(1.5 * t), [1.0, 0.2, 1.0, -1.0])
    va = _drive(a, heights[:100], cyl[:100])
    vb = _drive(b, heights[:100], cyl[:100])
    b.reconfigure({'sensitivity': 9})
    assert b.loops[2].tuning.kp == pytest.approx(2.0 * SEED_PID[0])
    va = np.vstack([va, _drive(a, heights[100:], cyl[100:])])
    vb = np.vstack([vb, _drive(b, heights[100:], cyl[100:])])
    jump = np.abs(vb[100] - va[100])
    later = np.abs(vb[150:] - va[150:]).max(axis=0)
    assert np.all(jump[[0, 2, 3]] < 0.1 * later[[0, 2, 3]])


def test_three_sensors_a_flat_step_and_a_symmetric_fold_are_todays_loops():
    """The default three sensors: all of them moving together is the lift's, through its
    slow band (0.02 of the deviation within ±5 cm), and each wing's, its tip whole (the
    seed loop with the seed tuning, as a per-wing loop); the roll sees nothing. Both tips
    moving together (both wing cylinders alike) is each wing's alone."""
    t = np.arange(300) * 0.01
    mode = 0.1 * np.sin(1.3 * t)
    x = 0.01 * np.cos(0.7 * t)
    cyl = np.zeros((t.size, 4))
    cyl[:, 0] = x
    volts = _drive(FullBoomController(), 1.0 + np.outer(mode, [1.0, 1.0, 1.0]), cyl)
    inner = np.clip(mode, -0.05, 0.05)
    np.testing.assert_allclose(volts[:, 0], _today(loop_configs({})[0],
                                                   1.0 + 0.02 * inner + mode - inner, x),
                               atol=1e-12)
    assert np.abs(volts[:, 1]).max() < 1e-12
    for k in (2, 3):
        np.testing.assert_allclose(volts[:, k], _today({}, 1.0 + mode, 0.0 * x), atol=1e-12)
    cyl = np.zeros((t.size, 4))
    cyl[:, 2] = cyl[:, 3] = x
    volts = _drive(FullBoomController(), 1.0 + np.outer(mode, [1.0, 0.0, 1.0]), cyl)
    for k in (2, 3):
        np.testing.assert_allclose(volts[:, k], _today({}, 1.0 + mode, x), atol=1e-12)
    assert np.abs(volts[:, :2]).max() < 1e-12


def test_implausible_readings_are_a_lost_sensor():
    """The right tip sends garbage (NaN, ±Inf, 1e30, -5, 0) from 2 s to 3.5 s: every one
    refused by its conditioner and counted; the right wing holds, then raises (a -Inf among
    them is not believed: the boom was on target); it controls again when the readings are
    good."""
    full, tr = _run(5.0, sensor_faults={2: [(2.0, 3.5, 'garbage')]})
    modes, tc = tr.control['modes'], tr.control['t_s']
    during = set(modes[(tc > 2.1) & (tc < 3.5), 3])
    assert during == {'hold_no_height', 'fault_raise'}
    assert set(modes[(tc > 2.1) & (tc < 3.5), 2]) == {'control'}
    assert modes[-1].tolist() == ['control'] * 4
    assert full.sensors[2].rejected_total() == 75                # 1.5 s at 50 Hz
    assert full.health(int(5e9)).values['sensor2_rejected'] == 75


def test_the_default_kinematics_are_the_plants():
    """The controller's static gains against the plant's defaults: the roll per metre of
    roll cylinder (the suspension's static transmission over the lever), the tips, the
    lift ratio and seed 001's Gb(0) at the 7 m point."""
    c = defaults(FULL_BOOM_PARAMS)
    boom = FullBoom()
    assert c['roll_gain_rad_m'] == pytest.approx(
        boom.suspension.static_transmission / boom.roll_lever_m, rel=1e-12)
    assert c['centre_width_m'] / 2 + c['wing_length_m'] == boom.half_width_m
    assert c['lift_ratio'] == boom.lift_ratio
    assert c['reference_lever_m'] == boom.reference_lever_m
    assert tuple(c['sensor_y_m']) == tuple(boom.sensor_y_m)
    # A slow roll-cylinder ramp on the plant: the frame's roll follows at the static gain.
    plant = FullBoom(dt_s=0.01)
    for _ in range(3000):
        plant.step([0.0, 0.02 if plant.cylinders_m[1] < 0.01 else 0.0, 0.0, 0.0])
    static = c['roll_gain_rad_m'] * plant.cylinders_m[1]
    assert plant.roll_rad == pytest.approx(static, rel=0.02)


def test_a_lost_centre_sensor_holds_then_raises_the_lift_while_the_tips_stay():
    """Centre sensor stale from 2 s: the lift holds, then raises its cylinder by the
    seed's 0.5 m (scaled to the centre) at 0.1 m/s; the wings, on the tips' sensors, fold
    down to keep the tips near target (within 8 cm while the centre rises 0.5 m)."""
    _, tr = _run(9.0, sensor_faults={1: [(2.0, 9.0, 'stale')]})
    modes, tc = tr.control['modes'], tr.control['t_s']
    assert set(modes[(tc > 2.6) & (tc < 9.0), 0]) == {'fault_raise'}
    assert set(modes[(tc > 2.1) & (tc < 9.0), 2]) == {'control'}
    assert set(modes[(tc > 2.1) & (tc < 9.0), 3]) == {'control'}
    refs = tr.control['refs_m'][:, 0]
    first = np.flatnonzero((modes[:, 0] == 'fault_raise') & (tc > 1.0))[0]
    start = refs[first] - 0.01 * LIFT_GAIN * 0.01         # the ramp's first step: 0.1 m/s
    # The ramp stops 0.5 m up; the reference then follows the cylinder's overshoot up
    # (never below the cylinder: today's hold).
    plateau = refs[1:][(np.diff(refs) == 0.0) & (tc[1:] > tc[first])]
    assert plateau.size > 10
    np.testing.assert_allclose(plateau, start + 0.05 * LIFT_GAIN, atol=1e-4)
    assert refs.max() < start + 0.05 * LIFT_GAIN + 0.03
    z, t = tr.plant['nozzle_m'], tr.plant['t_s']
    assert z[-1, 24] > 1.4                                   # the centre raised
    # The tips follow the lift's 0.1 m/s raise with the wing loops' ramp lag only.
    assert np.abs(z[t > 2.0][:, [0, -1]] - 1.0).max() < 0.08
    assert np.abs(z[t > 8.0][:, [0, -1]] - 1.0).max() < 0.05


def test_the_split_keeps_the_coupled_loops_margins():
    """The coupled linear loop (sprayer_control.boom.coupled_tuning, three sensors, the
    frame's roll reaching the wings; linear: outside the slow bands) with the split: the
    wings see the lift and the roll (their own sensors' heights) but the roll and the lift
    see nothing of the wings, so the loop is block-triangular and its poles are the loops'
    own. Stable at the defaults; the shared outer gains (the roll's kept) have a 14 dB
    margin (unstable x 5.2, stable x 5): the 17.2 dB the wings had at their 7 m point less
    20 log10(10/7) = 3.1 dB, their sensor at the tip as a per-wing loop's; the roll scale
    a 10 dB one (0.16: the roll loop's own, test above)."""
    from sprayer_control.boom.coupled_tuning import CoupledEvaluator
    ev = CoupledEvaluator(t_end_s=1.0, n_points=11)
    kp, ki, kd, tf = SEED_PID

    def stable(f, roll):
        a = ev.closed_loop(kp * f, ki * f, kd * f, roll / f, 1.0, tf)[0][0]
        return np.linalg.eigvals(a).real.max() < 0
    assert stable(1.0, 0.05) and stable(5.0, 0.05) and not stable(5.2, 0.05)
    assert stable(1.0, 0.15) and not stable(1.0, 0.17)


def test_a_target_set_where_the_boom_stands_is_no_step_for_the_lift():
    """The boom at 0.7 m on its sensors (a ripple within the lift's 5 cm slow band): a
    controller told 0.7 m after starting at 1.0 m commands what one configured at 0.7 m
    does, every valve at every instant. The change needs no move; taken as a step, the lift
    was linear for its settle time and answered the ripple (on the random field at 0.7 m a
    lift offset held on the slow band for the rest of the crossing)."""
    t = np.arange(400) * 0.01
    ripple = 0.02 * np.sin(2 * np.pi * 1.3 * t)[:, None] * np.array([1.0, -0.7, 0.4])
    heights = 0.7 + ripple
    cylinders = np.zeros((t.size, 4))
    reference = _drive(FullBoomController({'height_setpoint_m': 0.7}), heights, cylinders)
    told = FullBoomController()
    assert told.set_target(0.7) == 0.7
    np.testing.assert_array_equal(_drive(told, heights, cylinders), reference)
    # A step the boom has to make (0.2 m up) is still the lift's, linear: its commands are
    # those of a linear lift (lift_band_m 0), and so are a controller's started at 0.9 m
    # with the boom 0.2 m below (a start beyond the band is a step too; banded from the
    # start, its valve was off the linear lift's by more than 0.1 V).
    stepped = FullBoomController({'height_setpoint_m': 0.7})
    stepped.set_target(0.9)
    linear = _drive(FullBoomController({'height_setpoint_m': 0.9, 'lift_band_m': 0.0}),
                    heights, cylinders)
    started = _drive(FullBoomController({'height_setpoint_m': 0.9}), heights, cylinders)
    np.testing.assert_allclose(_drive(stepped, heights, cylinders)[:, 0], linear[:, 0],
                               rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(started[:, 0], linear[:, 0], rtol=0.0, atol=1e-12)


@pytest.mark.parametrize('how', ['set_target', 'reconfigure'])
def test_a_small_change_once_the_lift_regulates_is_the_lifts(how):
    """Three sensors' settings (no gain within the slow bands): once the lift has regulated
    at 0.7 m, the operator's 2.5 cm raise (a console's height step), set or reconfigured,
    is a step for the lift: with the boom still at 0.7 m its valve opens to raise (more
    than half the inner P's answer, kph 3.25 V/m, to a 2.5 cm cylinder error) and never
    lowers. Taken as a target where the boom stands, the banded lift saw the 2.5 cm jump
    of its fed height as a derivative kick and lowered (-0.46 V)."""
    config = dict(layout_settings('three'), height_setpoint_m=0.7)
    full = FullBoomController(config)
    steps = 200
    heights = np.full((2 * steps, 3), 0.7)
    cylinders = np.zeros((2 * steps, 4))
    before = _drive(full, heights[:steps], cylinders[:steps])
    assert np.abs(before[-1]).max() < 1e-9          # at its target: every valve shut
    if how == 'set_target':
        full.set_target(0.725)
    else:
        full.apply(FullBoomController.prepare(dict(config, height_setpoint_m=0.725)))
    assert full.target_m == 0.725
    after = _drive(full, heights[steps:], cylinders[steps:])
    assert after[0, 0] > 0.5 * 3.25 * 0.025
    assert after[:, 0].min() >= 0.0


def _drive_from(full, start, heights, steps):
    """:func:`_drive` from control instant ``start`` on, the sensors at ``heights`` (n,)
    and the cylinders at 0 for ``steps`` instants; the commands (steps, 4) [V]."""
    out = []
    for k in range(start + 1, start + steps + 1):
        t = k * TS_NS
        for i, h in enumerate(heights):
            full.on_echoes(i, t - 1, t - 1, float(h))
        full.on_cylinders(t - 1, t - 1, [0.0] * 4)
        out.append(full.control(t).voltages_v)
    return np.array(out)


def test_a_target_change_kicks_no_loop_it_does_not_move():
    """Three sensors' settings, every loop at rest at 0.7 m (every valve shut); a 2.5 cm
    raise is the lift's: the roll (its deviation a tilt, banded) and the wings (regulating
    to the target less what the lift has still to make) are fed heights that move with
    the target and their deviations that do not, so their valves stay shut. Their
    derivative on the fed height saw the change as a step of the boom (a kick: the
    wings' valves at -0.046 V)."""
    full = FullBoomController(dict(layout_settings('three'), height_setpoint_m=0.7))
    before = _drive_from(full, 0, [0.7] * 3, 200)
    assert np.abs(before[-1]).max() < 1e-9
    full.set_target(0.725)
    after = _drive_from(full, 200, [0.7] * 3, 200)
    assert after[0, 0] > 0.5 * 3.25 * 0.025                # the lift raises
    np.testing.assert_allclose(after[:, 1:], 0.0, rtol=0.0, atol=1e-9)


@pytest.mark.parametrize('change', [{'lift_band_m': 0.0}, {'band_gain': 1.0}])
def test_a_band_reconfigured_is_bumpless(change):
    """The centre 2.5 cm above its target, within the lift's band at no gain (the lift at
    rest on it, its valve shut): a band reconfigured away (no band, or its gain 1) makes
    the lift linear without a jump of its valve (the integrator takes the proportional
    term's jump, the derivative's memory the fed height's), then the integrator brings it
    down. Before, the valve jumped to 0.76 V (the P answer to 2.5 cm and a derivative
    kick)."""
    config = dict(layout_settings('three'), height_setpoint_m=0.7)
    full = FullBoomController(config)
    before = _drive_from(full, 0, [0.7, 0.725, 0.7], 200)
    assert np.abs(before[-1, 0]) < 1e-9
    full.reconfigure(change)
    after = _drive_from(full, 200, [0.7, 0.725, 0.7], 300)
    assert abs(after[0, 0]) < 1e-9
    # Then the integrator's ramp: kph 3.25 V/m x ki 2.5 /s (the seed's 0.25 x Gb(0), the
    # lift's scaling) x 2.5 cm: 2 mV per 10 ms instant.
    assert np.abs(np.diff(after[:, 0])).max() == pytest.approx(3.25 * 2.5 * 0.01 * 0.025,
                                                               rel=0.01)
    assert after[-1, 0] < -0.01                             # then it lowers
