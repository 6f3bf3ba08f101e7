"""The courses that separate the controllers (docs/boom-field-courses.md): each against its
definition, and the vehicle model valid on every one (every tyre loaded)."""

import json
import math

import numpy as np
import pytest
from scipy.signal import welch

from sprayer_sim.demos import boom_field as demo
from sprayer_sim.field.surface import (IsoRoughness, SideSlope, Terraces, transect_psd,
                                       UNDULATION_N_MAX, UNDULATION_N_MIN, undulations)
from sprayer_sim.field.vehicle import simulate, StraightPath
from sprayer_sim.loops.boom_field import (COURSE_LENGTH_M, default_duration_s, field_surface,
                                          SPEEDS_KMH, summarise_runs, TERRAINS)


def test_undulations_waves_lie_in_the_band_and_slope_as_defined():
    """Every wave 20-200 m long; the level from the RMS gradient: Gd(n0) by hand, the
    gradient measured on the surface over 5 seeds within 10 % of 3 %, and the point
    variance the spectrum's integral."""
    u = undulations(0)
    lam = u.wavelengths_m()
    assert lam.min() >= 20.0 - 1e-9 and lam.max() <= 200.0 + 1e-9
    # rms_gradient^2 = 4 pi^2 (pi/2) Gd n0^2 (n_max - n_min), n0 = 0.1 cycles/m.
    gd = 0.03 ** 2 / (4 * math.pi ** 2 * math.pi / 2 * 0.01 * (0.05 - 0.005))
    assert u.gd_n0_m3 == pytest.approx(gd, rel=1e-12)
    assert u.rms_gradient == pytest.approx(0.03, rel=1e-12)
    assert u.rms_m == pytest.approx(math.sqrt(math.pi / 2 * gd * 0.01 * 180.0), rel=1e-12)
    x = np.arange(0.0, 1000.0, 5.0)
    grid_x, grid_y = np.meshgrid(x, x)
    g2 = []
    for seed in range(5):
        s = undulations(seed)
        h = 0.01
        gx = (s.elevation(grid_x + h, grid_y) - s.elevation(grid_x - h, grid_y)) / (2 * h)
        gy = (s.elevation(grid_x, grid_y + h) - s.elevation(grid_x, grid_y - h)) / (2 * h)
        g2.append(np.mean(gx ** 2 + gy ** 2))
    assert math.sqrt(np.mean(g2)) == pytest.approx(0.03, rel=0.10)


def test_undulations_transect_psd_has_its_energy_in_the_long_waves():
    """Welch's PSD of 4 km transects: under 1 % of the variance at wavelengths below 20 m
    (none is defined there), and the band's share as transect_psd gives it."""
    band, short = [], []
    for seed in range(3):
        s = undulations(seed)
        x = np.arange(0.0, 4000.0, 1.0)
        z = s.elevation(x, 0.0)
        f, psd = welch(z, fs=1.0, nperseg=2000)
        total = psd.sum()
        short.append(psd[f > UNDULATION_N_MAX * 1.1].sum() / total)
        band.append(psd[(f >= UNDULATION_N_MIN) & (f <= UNDULATION_N_MAX)].sum() / total)
    assert max(short) < 0.01
    n = np.linspace(1e-5, UNDULATION_N_MAX, 200001)
    exact = transect_psd(n, n_min=UNDULATION_N_MIN, n_max=UNDULATION_N_MAX,
                         gd_n0_m3=undulations().gd_n0_m3)
    share = np.trapezoid(np.where(n >= UNDULATION_N_MIN, exact, 0.0), n) / np.trapezoid(exact, n)
    assert np.mean(band) == pytest.approx(share, abs=0.15)


def test_undulations_tips_differ_far_more_than_on_the_random_field():
    """The two tips of the 24 m boom (y = +-12 m): ground difference at least 0.15 m RMS
    on each seed (the class D field gives 16-32 mm, issue 22)."""
    x = np.arange(0.0, 2000.0, 1.0)
    for seed in range(3):
        s = undulations(seed)
        assert np.std(s.elevation(x, 12.0) - s.elevation(x, -12.0)) > 0.15
    rough = IsoRoughness('D')
    assert np.std(rough.elevation(x, 12.0) - rough.elevation(x, -12.0)) < 0.05


def test_terraces_geometry_as_defined():
    """Benches flat at k rise for bench_m, risers rise_m over riser_m, steepest
    pi rise / (2 riser), met at the angle: along the path the riser is riser / cos(angle)
    long and the tips meet it 24 tan(angle) m apart."""
    t = Terraces(rise_m=0.5, bench_m=25.0, riser_m=6.0, steps=3, angle_deg=30.0, x_m=15.0)
    n = np.linspace(-10.0, 3 * t.period_m + 20.0, 20001)
    phi = math.radians(30.0)
    # along n through (x_m, 0): x = x_m + n cos(phi), y = -n sin(phi)
    z = t.elevation(15.0 + n * math.cos(phi), -n * math.sin(phi))
    assert np.all(z[n < 0] == 0.0)
    for k in range(1, 4):
        bench = (n >= (k - 1) * t.period_m + 6.0) & (n <= k * t.period_m)
        np.testing.assert_allclose(z[bench], 0.5 * k, atol=1e-12)
        assert np.ptp(n[bench]) == pytest.approx(25.0, abs=0.01)
    assert np.all(z[n > 3 * t.period_m] == pytest.approx(1.5))
    slope = np.gradient(z, n)
    assert slope.max() == pytest.approx(math.pi * 0.5 / 12.0, rel=1e-3)
    assert np.all(np.diff(z) >= -1e-12)
    # the left tip (y = -12) meets the first riser 24 tan 30 deg = 13.86 m of x before the right
    x = np.linspace(0.0, 60.0, 60001)
    first = [x[np.argmax(t.elevation(x, y) > 0.0)] for y in (-12.0, 12.0)]
    assert first[1] - first[0] == pytest.approx(24.0 * math.tan(phi), abs=0.01)


def test_side_slope_cross_slope_as_defined():
    """Level before x_m, the cross slope (right side down) after the ramp, none along x."""
    s = SideSlope(slope=0.07, x_m=10.0, ramp_m=30.0)
    y = np.linspace(-12.0, 12.0, 25)
    np.testing.assert_array_equal(s.elevation(5.0, y), 0.0)
    for x in (40.0, 55.0, 70.0):
        fit = np.polyfit(y, s.elevation(x, y), 1)
        assert fit[0] == pytest.approx(-0.07, rel=1e-12)
        assert fit[1] == pytest.approx(0.0, abs=1e-12)
    assert s.elevation(25.0, 12.0) == pytest.approx(-0.07 * 12.0 * 0.5)


def test_shipped_courses_keep_every_tyre_loaded():
    """The vehicle model is valid on the new courses at every comparison speed (seeds 0-2
    of the undulating one): the lowest tyre load over each course stays positive."""
    for terrain in ('undulating', 'terraces', 'side_slope'):
        for v in SPEEDS_KMH:
            t = np.arange(0.0, default_duration_s(terrain, v), 0.01)
            for seed in (range(3) if terrain == 'undulating' else (0,)):
                motion = simulate(field_surface(terrain, seed), StraightPath(v), t)
                assert motion.tyre_load_n.min() > 0.0, (terrain, v, seed)


def test_courses_on_the_cli_and_their_durations():
    assert {'random', 'ridge', 'undulating', 'terraces', 'side_slope'} <= set(TERRAINS)
    assert default_duration_s('side_slope', 25.2) == pytest.approx(COURSE_LENGTH_M[
        'side_slope'] / 7.0)
    assert field_surface('undulating', 1).seed == 1


def test_summarise_runs_mean_and_spread():
    base = {'terrain': 'undulating', 'speed_kmh': 15.0, 'controller': 'full',
            'target_m': 0.7, 'path': 'straight', 'roll_sensing': 'heights', 'sensors': 'three',
            'ground_contacts': 0, 'f10': 1.0,
            'tip_f10': 1.0, 'tilt_rms_m': 0.0, 'min_tyre_load_kn': 20.0}
    rows = [dict(base, seed=k, rmsd_m=r, tip_rmsd_m=r, min_height_m=m,
                 ground_contacts=c) for k, (r, m, c) in
            enumerate([(0.02, 0.5, 0), (0.04, 0.4, 0), (0.03, -0.1, 3)])]
    (s,) = summarise_runs(rows)
    assert s['runs'] == 3 and s['seeds'] == [0, 1, 2]
    assert s['rmsd_m_mean'] == pytest.approx(0.03)
    assert s['rmsd_m_spread'] == pytest.approx(0.01)
    assert s['min_height_m_min'] == -0.1
    assert s['runs_with_contact'] == 1 and s['ground_contacts'] == 3


def test_cli_runs_a_course(capsys):
    assert demo.main(['--terrain', 'side_slope', '--duration-s', '0.5', '--json',
                      '--target-m', '0.7']) == 0
    row = json.loads(capsys.readouterr().out)
    assert row['terrain'] == 'side_slope' and row['target_m'] == 0.7
    with pytest.raises(SystemExit):
        demo.main(['--table', '--terrains', 'random,moon'])


def test_five_sensor_layout():
    """'five': a sensor at each wing's middle too, the full controller on the width fit and
    the field PSO's gains (docs/boom-field-tuning.md: kp 0.59867, ki 0.98906, kd 0.23773,
    roll 0.01725) with the wings at 0.6, not its 1.2465 (docs/boom-field-courses.md: the
    wings on short waves), its lift linear on its 3 s ground filter, a fifth of the
    width fit's weight on the tips; 'three' is today's boom."""
    from sprayer_sim.loops.boom_field import make_boom, make_controller
    boom = make_boom(0, 0.7, layout='five')
    np.testing.assert_array_equal(boom.sensor_y_m, [-12.0, -6.0, 0.0, 6.0, 12.0])
    assert len(boom.sensors) == 5
    c = make_controller('full', boom.sensor_y_m, layout='five').config
    assert (c['lift_band_m'], c['ground_fit']) == (0.0, 'width')
    assert (c['lift_ground_filter_s'], c['width_fit_end_share']) == (3.0, 0.2)
    tuned = (c['kp'], c['ki'], c['kd'], c['roll_gain_scale'], c['wing_gain_scale'])
    np.testing.assert_allclose(tuned, (0.59867, 0.98906, 0.23773, 0.01725, 0.6), rtol=1e-4)
    assert make_controller('full', (-12.0, 0.0, 12.0)).config['ground_fit'] == 'sensors'
    np.testing.assert_array_equal(make_boom(0).sensor_y_m, [-12.0, 0.0, 12.0])
    assert make_controller('full', (-12.0, 0.0, 12.0)).config['wing_gain_scale'] == 1.0
