"""The full controller's width fit (ground_fit 'width') and the field-cost tuning
(docs/boom-field-courses.md, docs/boom-field-tuning.md)."""

import numpy as np
import pytest
import yaml

from sprayer_control.boom.full_controller import (FullBoomController, ModeDecomposition,
                                                  WIDTH_FIT_MAX_DEPARTURE_M)
from sprayer_sim.demos import boom_field as cli
from sprayer_sim.loops.boom_field import run_field
from sprayer_sim.loops.boom_field_tuning import FieldCost, layout_start, tune_field, TUNED
from sprayer_control.boom.tuning import PsoSettings

FIVE = (-12.0, -6.0, 0.0, 6.0, 12.0)


def boom_shape(dec, ground_at_sensors):
    """The modes (4,) at which every loop's measured deviation is zero over a ground
    (heights at the sensors [m]): ``D (H m - g) + P m = 0``."""
    d, p = dec.matrices(np.ones(dec.sensor_y_m.size, bool))
    return np.linalg.solve(d @ dec.effect + p, d @ ground_at_sensors)


def test_width_fit_of_a_parabola_is_the_least_squares_boom():
    """Ground 0.3 m (y/12)² across the boom: the boom the width fit settles at leaves
    within 2 % of the least-squares optimum over the width (the boom's four shapes fitted
    to the true ground, lstsq), the fit at the sensors 33 % more."""
    grid = np.linspace(-12.0, 12.0, 97)

    def ground(y):
        return 0.3 * (np.asarray(y) / 12.0) ** 2

    shapes = ModeDecomposition(FIVE).shapes(grid)
    best = np.linalg.lstsq(shapes, ground(grid), rcond=None)[0]
    optimum = np.sqrt(np.mean((shapes @ best - ground(grid)) ** 2))
    rms = {}
    for fit in ('sensors', 'width'):
        dec = ModeDecomposition(FIVE, ground_fit=fit)
        m = boom_shape(dec, ground(np.array(FIVE)))
        rms[fit] = np.sqrt(np.mean((shapes @ m - ground(grid)) ** 2))
    assert optimum == pytest.approx(0.0172, abs=1e-4)
    assert rms['width'] <= 1.02 * optimum
    assert rms['sensors'] >= 1.3 * optimum


def test_width_fit_keeps_lines_decoupling_and_falls_back():
    """A straight ground (a + b y) is its own width fit; the lift's and the roll's
    measurement of the cylinders' modes is still exactly their own (e = m + D g); with a
    sensor lost the smoother is the identity (the ground at the sensors)."""
    dec = ModeDecomposition(FIVE, ground_fit='width')
    y = np.array(FIVE)
    line = 0.05 + 0.01 * y
    valid = np.ones(5, bool)
    np.testing.assert_allclose(dec.width_smoother(valid) @ line, line, atol=1e-12)
    m = np.array([0.03, -0.02, 0.04, -0.01])
    e = dec.modes(dec.effect @ m, valid, m)
    np.testing.assert_allclose(e[:2], m[:2], atol=1e-12)
    lost = valid.copy()
    lost[1] = False
    np.testing.assert_array_equal(dec.width_smoother(lost), np.eye(5))
    assert ModeDecomposition((-12.0, 0.0, 12.0)).width_smoother(np.ones(3, bool)).tolist() \
        == np.eye(3).tolist()
    ctrl = FullBoomController({'sensor_y_m': FIVE, 'ground_fit': 'width'})
    assert ctrl.tuning.decomposition.ground_fit == 'width'
    with pytest.raises(ValueError):
        FullBoomController({'ground_fit': 'spline'})


def test_width_fit_takes_the_sensors_where_the_ground_is_not_smooth_between_them():
    """A ground the spline overshoots (a bump at one middle sensor, as the ridge puts
    under a wing) is regulated at the sensors: the modes are the sensor fit's; a smooth
    one just below the departure bound (a parabola) keeps the width fit. On the ridge at
    8 km/h (1 m target, seed 0) the five-sensor defaults stay off the ground, as the
    three-sensor full controller does (docs/boom-field-runs.md); through the spline the
    boom touched (-0.004 m)."""
    width = ModeDecomposition(FIVE, ground_fit='width')
    sensors = ModeDecomposition(FIVE, ground_fit='sensors')
    valid = np.ones(5, bool)
    m = np.array([0.02, -0.01, 0.03, 0.0])
    bump = np.array([0.0, 0.0, 0.0, 0.5, 0.0])
    departure = bump - width.width_smoother(valid) @ bump
    assert np.max(np.abs(departure)) > WIDTH_FIT_MAX_DEPARTURE_M
    np.testing.assert_allclose(width.modes(width.effect @ m + bump, valid, m),
                               sensors.modes(sensors.effect @ m + bump, valid, m), atol=1e-12)
    y = np.array(FIVE)
    smooth = 0.3 * (y / 12.0) ** 2
    assert np.max(np.abs(smooth - width.width_smoother(valid) @ smooth)) \
        < WIDTH_FIT_MAX_DEPARTURE_M
    d, p = width.matrices(valid)
    np.testing.assert_allclose(width.modes(width.effect @ m + smooth, valid, m),
                               d @ (width.effect @ m + smooth) + p @ m, atol=1e-12)
    assert not np.allclose(d @ (width.effect @ m + smooth) + p @ m,
                           sensors.modes(sensors.effect @ m + smooth, valid, m))
    run = run_field('ridge', 8.0, 'full', seed=0, layout='five')
    assert run.as_dict()['ground_contacts'] == 0 and run.as_dict()['min_height_m'] > 0.1


def test_field_cost_is_the_runs_rmsd_and_the_pso_never_worse(tmp_path, capsys):
    """The field cost of a gain set is the mean of the RMSDs run_field reports for the same
    crossings (the CLI's scoring, dose included there); the PSO's best is no worse than
    its start, reproducible for a seed; --tune writes a YAML that --controller-params
    loads back into the same figures."""
    cost = FieldCost(('undulating',), (26.0,), (10,), 0.7, 'five', duration_s=2.0)
    start = layout_start('five')
    want = run_field('undulating', 26.0, 'full', 10, duration_s=2.0, target_m=0.7,
                     layout='five', controller_config=start).as_dict()['rmsd_m']
    assert cost(start) == pytest.approx(want, rel=1e-12)
    pso = PsoSettings(particles=3, iterations=2)
    a = tune_field(cost, pso, seed=1)
    b = tune_field(FieldCost(('undulating',), (26.0,), (10,), 0.7, 'five', duration_s=2.0),
                   pso, seed=1)
    assert a.params == b.params and a.cost <= a.start_cost
    assert a.start == start and a.start_cost == pytest.approx(want, rel=1e-12)
    out = tmp_path / 'five.yaml'
    args = ['--terrain', 'undulating', '--sensors', 'five', '--target-m', '0.7',
            '--speeds', '26', '--seed', '10', '--duration-s', '2', '--particles', '3',
            '--iterations', '2', '--pso-seed', '1']
    assert cli.main(['--tune', str(out)] + args) == 0
    doc = yaml.safe_load(out.read_text())['/**/full_boom_controller']['ros__parameters']
    assert {k: doc[k] for k in TUNED} == pytest.approx(a.params)
    assert doc['ground_fit'] == 'width' and doc['sensor_y_m'] == list(FIVE)
    assert f'field cost {a.start_cost:.5f} -> {a.cost:.5f}' in out.read_text()
    assert start == dict(kp=0.37, ki=0.25, kd=0.101, roll_gain_scale=0.02,
                         wing_gain_scale=2.5)       # the hand-set gains, not the shipped
    capsys.readouterr()
    assert cli.main(['--terrain', 'undulating', '--sensors', 'five', '--target-m', '0.7',
                     '--speed-kmh', '26', '--seed', '10', '--duration-s', '2', '--json',
                     '--controller-params', str(out)]) == 0
    import json
    assert json.loads(capsys.readouterr().out)['rmsd_m'] == pytest.approx(a.cost, rel=1e-12)


def test_field_cost_refuses_gains_unstable_on_the_linear_model():
    """A gain set whose coupled linear loop is unstable (the roll: ki 1.5 at a roll scale
    of 0.064, which the swarm found without the check and which diverged on the terraces at
    8 km/h) costs inf without a crossing run; the hand-set five-sensor gains are stable
    with every outer gain doubled, not with every gain times 3."""
    cost = FieldCost(duration_s=1.0)
    bad = dict(kp=0.3845, ki=1.5, kd=0.1396, roll_gain_scale=0.0642, wing_gain_scale=1.7209)
    assert cost(bad) == np.inf and cost.unstable == 1
    hand = dict(kp=0.37, ki=0.25, kd=0.101, roll_gain_scale=0.02, wing_gain_scale=2.5)
    assert cost.linear_stable(hand)
    assert not FieldCost(duration_s=1.0, gain_margin=3.0).linear_stable(hand)


@pytest.mark.parametrize('bad', [['--tune', 'x.yaml', '--table'], ['--speeds', '8,99'],
                                 ['--sensor-noise-m', '-1'], ['--particles', '0'],
                                 ['--controller-params', '/nonexistent.yaml']])
def test_cli_refuses(bad, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(bad)
    assert exc.value.code == 2


def test_field_cost_checks_the_model_of_the_controller_it_scores():
    """The stability check is built from the measurement the crossings run: the five-sensor
    width fit with a fifth of its weight on the tips and the lift's 3 s ground filter. A
    gain set stable on the width fit without the tips' share (the model the check built
    before) is unstable with it, and one stable without the lift's filter is unstable with
    it: both cost inf without a run; without the filter in the controller's settings the
    second is run."""
    share = dict(zip(TUNED, (0.65251, 2.4518, 0.14855, 0.015102, 3.9905)))
    lag = dict(zip(TUNED, (0.36099, 1.9637, 0.077475, 0.0084165, 0.97297)))
    cost = FieldCost(duration_s=0.2, gain_margin=1.0)
    assert not cost.linear_stable(share) and not cost.linear_stable(lag)
    assert cost(share) == np.inf and cost(lag) == np.inf and cost.unstable == 2
    unfiltered = FieldCost(duration_s=0.2, gain_margin=1.0,
                           settings={'lift_ground_filter_s': 0.0})
    assert unfiltered.linear_stable(lag) and not unfiltered.linear_stable(share)
    assert np.isfinite(unfiltered(lag)) and unfiltered.unstable == 0


def test_the_three_sensor_tuning_starts_from_the_roll_the_crossings_run():
    """Three sensors on the heights run the roll off (LAYOUT_ROLL_SETTINGS: 1e-4, below
    FIELD_LOWER's 0.001 floor): the tuning starts there (it started from the default 0.05,
    the settings of no shipped layout), the search box holds it, and the start's cost is
    the shipped controller's crossing; the IMUs' roll keeps its gain."""
    assert layout_start('three')['roll_gain_scale'] == 1e-4
    assert layout_start('three', 'imu')['roll_gain_scale'] == 0.05
    cost = FieldCost(('random',), (15.0,), (10,), 0.7, 'three', duration_s=1.0)
    result = tune_field(cost, PsoSettings(particles=2, iterations=1), seed=0)
    assert result.start['roll_gain_scale'] == 1e-4
    want = run_field('random', 15.0, 'full', 10, duration_s=1.0, target_m=0.7).scores.rmsd_m
    assert result.start_cost == pytest.approx(want, rel=1e-12)
