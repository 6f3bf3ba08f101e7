"""Boom-height models: hydraulics from physical parameters, flexible boom, plant, terrain,
ultrasonic sensor."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy import signal

from sprayer_control.boom.model import (dc_gain, FLEX_BOOM, hydraulic_tf, modes_hz,
                                        reduce_hydraulic, SEED_REDUCED_HYDRAULICS)
from sprayer_sim.field.terrain import BaseMotion, ContourLine, Ditch, RoughField, SprayerGeometry
from sprayer_sim.plants.boom import BoomPlant, boom_rig_from_config
from sprayer_sim.sensors.ultrasonic import speed_of_sound, UltrasonicSensor


def test_hydraulics_from_physical_parameters_have_the_published_poles():
    num, den = hydraulic_tf()
    poles = np.sort(np.roots(den).real)
    np.testing.assert_allclose(poles, [-3273.9, -1.882, 0.0], atol=0.05)


def test_reduced_hydraulics():
    n, d = reduce_hydraulic(*hydraulic_tf())
    np.testing.assert_allclose(n, [-2.4313e-4, 0.79554], rtol=2e-4)
    np.testing.assert_allclose(d, [1.0, 1.88209, 0.0], atol=2e-5)
    np.testing.assert_allclose(n, SEED_REDUCED_HYDRAULICS[0], rtol=2e-3)


def test_flexible_boom_modes_and_gain():
    f = modes_hz()
    assert f[0] == pytest.approx(7.8, abs=0.1)       # "near 8 Hz"
    assert f[-1] == pytest.approx(20.1, abs=0.2)     # "near 21 Hz"
    assert dc_gain(FLEX_BOOM) == pytest.approx(10.006, abs=1e-3)


@pytest.mark.parametrize('hydraulics', ['full', 'reduced'])
def test_plant_is_exact_for_held_inputs(hydraulics):
    """Second method: integrate the continuous models with a tight Runge-Kutta."""
    plant = BoomPlant(hydraulics, dt_s=1e-3)
    gh = hydraulic_tf() if hydraulics == 'full' else reduce_hydraulic(*hydraulic_tf())
    gh_ss = signal.StateSpace(*signal.tf2ss(*gh))
    gb_ss = signal.StateSpace(*signal.tf2ss(*FLEX_BOOM))
    nh = gh_ss.A.shape[0]

    def rhs(t, x, v):
        xh, xb = x[:nh], x[nh:]
        cyl = (gh_ss.C @ xh)[0]
        return np.concatenate([gh_ss.A @ xh + gh_ss.B[:, 0] * v,
                               gb_ss.A @ xb + gb_ss.B[:, 0] * cyl])

    x = np.zeros(nh + gb_ss.A.shape[0])
    for k, v in enumerate([2.0] * 300 + [-1.0] * 300):
        cyl, height = plant.step(v)
        x = solve_ivp(rhs, (0, 1e-3), x, args=(v,), method='LSODA', rtol=1e-10,
                      atol=1e-13).y[:, -1]
        if k % 50 == 49:
            assert cyl == pytest.approx((gh_ss.C @ x[:nh])[0], abs=1e-9)
            assert height - 1.0 == pytest.approx((gb_ss.C @ x[nh:])[0], abs=1e-7)


def test_base_motion_enters_as_the_geometry_says():
    plant = BoomPlant('reduced', sensor_lever_m=7.0)
    for _ in range(20000):             # 20 s: the boom modes have died out
        plant.step(0.0, heave_m=0.3, roll_rad=0.02, ground_m=0.1)
    assert plant.height_m == pytest.approx(1.0 + 7.0 * 0.02 + 0.3 - 0.1, abs=1e-6)
    assert plant.step(50.0) and plant.voltage_v == 10.0        # valve saturation


def test_contour_wheels_follow_the_seed_formula():
    v, phi = 15 / 3.6, math.radians(30)
    motion = BaseMotion(ContourLine(1.0, 6.0, 30.0, start_m=0.0), SprayerGeometry())
    t = np.linspace(0, 4, 4001)
    left, right = motion.wheels(t)
    dur = 6 / (v * math.cos(phi))                # the seed prints 1/..., a typo
    seed = np.where(t <= dur, 0.5 + 0.5 * np.sin(2 * np.pi * t * v * math.cos(phi) / 6 -
                                                 np.pi / 2), 0.0)
    np.testing.assert_allclose(left, seed, atol=1e-12)
    delay = 2.7 * math.tan(phi) / v
    np.testing.assert_allclose(right, np.interp(t - delay, t, seed, left=0.0), atol=2e-3)


def test_other_profiles():
    d = Ditch(0.3, 2.0, 0.0, 5.0)
    assert d.elevation(6.0, -1.35) == pytest.approx(-0.3)
    a, b = RoughField(rms_m=0.05, seed=1), RoughField(rms_m=0.05, seed=2)
    x = np.linspace(0, 500, 20001)
    za = a.elevation(x, 3.0)
    assert np.std(za) == pytest.approx(0.05, rel=0.25)
    np.testing.assert_array_equal(za, RoughField(rms_m=0.05, seed=1).elevation(x, 3.0))
    assert not np.allclose(za, b.elevation(x, 3.0))
    heave, roll, ground = boom_rig_from_config()[1].at(np.array([0.0, 2.0]))
    assert roll.tolist() == [0.0, 0.0]           # the pendulum suspension isolates the roll
    assert boom_rig_from_config({'roll_transmission': 1.0})[1].at(1.5)[1] != 0.0


def test_rig_builds_every_profile():
    for terrain in ('contour', 'ditch', 'rough', 'flat'):
        boom_rig_from_config({'terrain': terrain})
    with pytest.raises(ValueError, match='divide'):
        boom_rig_from_config({'internal_step_s': 0.003})


def test_time_of_flight_and_temperature():
    assert speed_of_sound(20.0) == pytest.approx(343.4, abs=0.05)
    s = UltrasonicSensor(noise_std_m=0.0)
    p = s.ping(1.0)
    assert p.tof_s == pytest.approx(5.82e-3, abs=5e-6)
    assert p.range_m == pytest.approx(speed_of_sound(20.0) * p.tof_s / 2)
    assert s.latency_s(1.0) == pytest.approx(p.tof_s + 0.002)
    hot = UltrasonicSensor(noise_std_m=0.0, air_temp_c=35.0, assumed_temp_c=20.0)
    # The sensor assumes a slower sound: it reads short, by c(20)/c(35).
    assert hot.ping(1.0).range_m == pytest.approx(speed_of_sound(20) / speed_of_sound(35))
    assert hot.ping(1.0).range_m < 0.98


def test_rep117_values():
    s = UltrasonicSensor(noise_std_m=0.0, min_range_m=0.2, max_range_m=3.0)
    assert s.ping(0.1).range_m == -math.inf
    assert s.ping(3.5).range_m == math.inf
    assert math.isnan(s.ping(float('nan')).range_m)
    lossy = UltrasonicSensor(missed_echo_prob=0.3, seed=5)
    readings = np.array([lossy.ping(1.0).range_m for _ in range(5000)])
    assert np.mean(np.isinf(readings)) == pytest.approx(0.3, abs=0.03)


def test_canopy_echo_selection():
    kw = dict(noise_std_m=0.0, canopy_height_m=0.4, canopy_density=1.0)
    assert UltrasonicSensor(echo_mode='crop', **kw).ping(1.0).range_m == pytest.approx(0.6)
    assert UltrasonicSensor(echo_mode='soil', **kw).ping(1.0).range_m == math.inf
    assert UltrasonicSensor(echo_mode='hybrid', **kw).ping(1.0).range_m == pytest.approx(0.8)
    sparse = UltrasonicSensor(echo_mode='soil', noise_std_m=0.0, canopy_height_m=0.4,
                              canopy_density=0.25, seed=3)
    r = np.array([sparse.ping(1.0).range_m for _ in range(4000)])
    assert np.mean(r == 1.0) == pytest.approx(0.75, abs=0.03)
    with pytest.raises(ValueError, match='echo_mode'):
        UltrasonicSensor(echo_mode='strongest')
