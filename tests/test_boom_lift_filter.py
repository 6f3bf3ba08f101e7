"""The full controller's ground filter on the lift (``lift_ground_filter_s``) and the width
fit's weight on the tips (``width_fit_end_share``): docs/boom-field-courses.md."""

import math

import numpy as np
import pytest

from sprayer_control.boom.full_controller import FullBoomController, ModeDecomposition
from sprayer_sim.loops.boom_field import Crossing, field_surface, make_boom, run_crossing
from sprayer_sim.loops.boom_field_tuning import FieldCost

FIVE = (-12.0, -6.0, 0.0, 6.0, 12.0)
MS = 1_000_000


def _lift_deviations(config, ground, cylinder, targets=None, steps=300):
    """The lift's fed deviation [m] at each 10 ms instant over level ground heaving by
    ``ground(t)`` [m] at every sensor, the lift cylinder at ``cylinder(t)`` [m] (its
    height seen by every sensor too), the target changed at {t_s: m}."""
    ctrl = FullBoomController(dict({'sensor_y_m': FIVE, 'lift_band_m': 0.0}, **config))
    out = []
    for k in range(1, steps + 1):
        t = k * 10 * MS
        for t_s, h in (targets or {}).items():
            if abs(k * 0.01 - t_s) < 1e-9:
                ctrl.set_target(h)
        x = cylinder(k * 0.01)
        for i in range(len(FIVE)):
            ctrl.on_echoes(i, t - 5 * MS, t - 5 * MS, 1.0 + ground(k * 0.01) + x)
        ctrl.on_cylinders(t - 5 * MS, t - 5 * MS, [x, 0.0, 0.0, 0.0])
        step = ctrl.control(t)
        out.append(step.steps[0].height_m - step.steps[0].setpoint_m)
    return np.array(out), ctrl


def test_the_lift_filters_the_ground_not_its_own_cylinder():
    """A 5 cm ground step at 1 s reaches the lift as the first-order lag of 1 s,
    0.05 (1 - exp(-(t - 1)/τ)) at the instants; the lift cylinder's own move, seen by the
    sensors, at once; a target change at once. Without the filter the ground's step is
    whole at once."""
    tau = 1.0
    t = np.arange(1, 301) * 0.01
    ground = lambda s: 0.05 if s > 1.0 + 1e-9 else 0.0          # noqa: E731
    still = lambda s: 0.0                                         # noqa: E731
    e, _ = _lift_deviations({'lift_ground_filter_s': tau}, ground, still)
    # The step's first reading (stamped 1.005 s) is used from 1.01 s on.
    want = np.where(t > 1.005, 0.05 * (1.0 - np.exp(-(t - 1.0) / tau)), 0.0)
    np.testing.assert_allclose(e - e[0], want, atol=1e-9)
    raw, _ = _lift_deviations({}, ground, still)
    assert raw[150] - raw[0] == pytest.approx(0.05, abs=1e-12)
    # The cylinder's own share is not delayed: raised at 0.1 m/s from 1 s to 2 s, the
    # sensors seeing it, the lift's deviation is the cylinder's at every instant.
    lift = lambda s: 0.1 * min(max(s - 1.0, 0.0), 1.0)            # noqa: E731
    e, ctrl = _lift_deviations({'lift_ground_filter_s': tau}, still, lift)
    np.testing.assert_allclose(e - e[0], [lift(s) for s in t], atol=1e-9)
    # A target change passes at once.
    e, ctrl = _lift_deviations({'lift_ground_filter_s': tau}, still, still, {1.5: 1.1})
    assert e[150] - e[148] == pytest.approx(-(ctrl.target_m - 1.0), abs=1e-9) and \
        ctrl.target_m > 1.0


def test_the_lift_filter_switched_off_and_on_starts_from_the_ground_then():
    """On for 1 s over ground 5 cm up, off for 1 s while the ground comes back, on again:
    the first deviation after it is on again is the one measured (the filter starts from
    the ground then), not 5 cm of a ground it last saw long ago."""
    ctrl = FullBoomController({'sensor_y_m': FIVE, 'lift_band_m': 0.0,
                               'lift_ground_filter_s': 1.0})
    on, off = (FullBoomController.prepare(dict(ctrl.config, lift_ground_filter_s=v))
               for v in (1.0, 0.0))
    out = []
    for k in range(1, 301):
        if k in (101, 201):
            ctrl.apply(off if k == 101 else on)
        t = k * 10 * MS
        g = 0.05 if k <= 100 else 0.0
        for i in range(len(FIVE)):
            ctrl.on_echoes(i, t - 5 * MS, t - 5 * MS, 1.0 + g)
        ctrl.on_cylinders(t - 5 * MS, t - 5 * MS, [0.0, 0.0, 0.0, 0.0])
        step = ctrl.control(t)
        out.append(step.steps[0].height_m - step.steps[0].setpoint_m)
    out = np.array(out)
    # Off, the deviation is as measured; on again, the same at once and after.
    assert out[150] == pytest.approx(out[199], abs=1e-12)
    np.testing.assert_allclose(out[201:], out[199], atol=1e-12)


def test_the_lift_filter_band_passes_a_large_fast_ground():
    """With ``lift_ground_band_m`` the filter drops the ground's fast part only within
    the band: a 0.3 m step reaches the lift at once less the 2 cm band, then the rest by
    the lag once what the low-pass has still to make is within the band."""
    t = np.arange(1, 501) * 0.01
    ground = lambda s: 0.3 if s > 1.0 + 1e-9 else 0.0             # noqa: E731
    e, _ = _lift_deviations({'lift_ground_filter_s': 1.0, 'lift_ground_band_m': 0.02},
                            ground, lambda s: 0.0, steps=500)
    # The readings' rate rule (10 m/s) refuses the jump for two instants; from the first
    # one taken, what the low-pass has still to make:
    k = int(np.flatnonzero(e - e[0] > 0.1)[0])
    fast = 0.3 * np.exp(-(t[k:] - t[k] + 0.01) / 1.0)
    np.testing.assert_allclose(e[k:] - e[0], 0.3 - np.minimum(fast, 0.02), atol=1e-9)
    assert k == 102 and np.all(e[:k] == e[0])
    assert fast[-1] < 0.02 < fast[0]


def test_the_width_fit_end_share_brings_the_tips_to_the_ground():
    """Ground 0.3 m (y/12)² across the boom: the width fit alone leaves the tips 33 mm
    off (the straight wings' least-squares line over the width is farthest off at its
    ends: 39 mm with the ground known everywhere); with a fifth of the weight on the tip
    sensors 16 mm, the width's RMS within 25 % of its least-squares optimum (17.2 mm)."""
    grid = np.linspace(-12.0, 12.0, 97)
    y = np.array(FIVE)

    def ground(v):
        return 0.3 * (np.asarray(v) / 12.0) ** 2

    shapes = ModeDecomposition(FIVE).shapes(grid)
    best = np.linalg.lstsq(shapes, ground(grid), rcond=None)[0]
    optimum = np.sqrt(np.mean((shapes @ best - ground(grid)) ** 2))
    tips, width = {}, {}
    for share in (0.0, 0.2):
        dec = ModeDecomposition(FIVE, ground_fit='width', end_share=share)
        d, p = dec.matrices(np.ones(5, bool))
        m = np.linalg.solve(d @ dec.effect + p, d @ ground(y))
        tips[share] = np.max(np.abs(shapes[[0, -1]] @ m - ground(grid[[0, -1]])))
        width[share] = np.sqrt(np.mean((shapes @ m - ground(grid)) ** 2))
    assert np.max(np.abs(shapes[[0, -1]] @ best - ground(grid[[0, -1]]))) == \
        pytest.approx(0.0394, abs=5e-4)
    assert tips[0.0] == pytest.approx(0.0333, abs=5e-4)
    assert tips[0.2] == pytest.approx(0.0164, abs=5e-4) and tips[0.2] < 0.5 * tips[0.0]
    assert width[0.0] <= 1.02 * optimum
    assert width[0.2] / optimum == pytest.approx(1.20, abs=0.005)
    with pytest.raises(ValueError):
        ModeDecomposition(FIVE, ground_fit='width', end_share=1.0)


def test_five_sensors_on_the_random_field_below_per_wing():
    """Class D, seed 1 (neither the tables' seeds 0-2 nor the tuning's 10-12), 26 km/h,
    8 s, one crossing: the five-sensor full controller's RMS deviation below per_wing's
    (4 % below); with the field PSO's stiffer wings (1.25) it was above (2.4 %); without
    the lift's ground filter its linear lift amplifies the roughness the chassis already
    follows, 17 % above (docs/boom-field-courses.md)."""
    surface = field_surface('random', 1)
    crossing = Crossing(surface, 26.0, 8.0, make_boom(1, 0.7, layout='five'))
    rmsd = {name: run_crossing(surface, 26.0, c, 8.0, 1, 0.7, crossing=crossing,
                               layout='five', controller_config=cfg,
                               dose=False).scores.rmsd_m
            for name, c, cfg in (('full', 'full', None), ('per_wing', 'per_wing', None),
                                 ('stiff', 'full', {'wing_gain_scale': 1.2464907486207804}),
                                 ('unfiltered', 'full', {'lift_ground_filter_s': 0.0}))}
    assert rmsd['full'] <= 0.97 * rmsd['per_wing']
    assert rmsd['stiff'] >= 1.02 * rmsd['per_wing']
    assert rmsd['unfiltered'] >= 1.15 * rmsd['per_wing']


def test_relative_field_cost_is_the_ratio_to_per_wing():
    """The relative field cost of one crossing is full's RMSD over per_wing's on it."""
    absolute = FieldCost(('random',), (15.0,), (10,), 0.7, 'five', duration_s=2.0)
    relative = FieldCost(('random',), (15.0,), (10,), 0.7, 'five', duration_s=2.0,
                         relative=True)
    gains = dict(kp=0.37, ki=0.25, kd=0.101, roll_gain_scale=0.02, wing_gain_scale=2.5)
    surface = field_surface('random', 10)
    per_wing = run_crossing(surface, 15.0, 'per_wing', 2.0, 10, 0.7, layout='five',
                            dose=False).scores.rmsd_m
    assert relative(gains) == pytest.approx(absolute(gains) / per_wing, rel=1e-12)
    assert math.isfinite(per_wing) and per_wing > 0.0


def test_field_cost_settings_under_the_gain_set():
    """FieldCost's ``settings`` (--tune's --controller-params) are the controller's under
    the gain set: the cost is run_crossing's RMSD with both."""
    cost = FieldCost(('random',), (15.0,), (10,), 0.7, 'five', duration_s=2.0,
                     settings={'lift_ground_filter_s': 0.0})
    gains = dict(kp=0.37, ki=0.25, kd=0.101, roll_gain_scale=0.02, wing_gain_scale=2.5)
    surface = field_surface('random', 10)
    want = run_crossing(surface, 15.0, 'full', 2.0, 10, 0.7, layout='five',
                        controller_config=dict(gains, lift_ground_filter_s=0.0),
                        dose=False).scores.rmsd_m
    assert cost(gains) == pytest.approx(want, rel=1e-12)
    assert FieldCost(('random',), (15.0,), (10,), 0.7, 'five', duration_s=2.0)(gains) != \
        pytest.approx(want, rel=1e-6)
