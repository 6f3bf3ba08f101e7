"""The coupled PSO (sprayer_control/boom/coupled_tuning.py): its linear model against the
full-boom plant, the decoupled case against the single-wing evaluator and python-control,
the static decoupling, the PSO's reproducibility and start, and the YAML the controller
loads."""

import dataclasses

import numpy as np
import pytest
from scipy import linalg
import yaml

from sprayer_control.boom.analysis import CascadeEvaluator, figures_from_step
from sprayer_control.boom.coupled_tuning import (CoupledBoomGeometry, CoupledBoomModel,
                                                 CoupledEvaluator, CoupledSettings,
                                                 PENALTY, point_weights, ROLL_REQUIREMENTS,
                                                 seed_requirements, TUNED, tune_coupled)
from sprayer_control.boom.full_controller import (DEFAULT_ROLL_GAIN, FULL_BOOM_PARAMS,
                                                  FullBoomController, LOOPS)
from sprayer_control.boom.full_supervisor import split_config
from sprayer_control.boom.model import (hydraulic_tf, LIFT_GAIN, PendulumSuspension,
                                        reduce_hydraulic, SEED_KPH, SEED_PID,
                                        SEED_REDUCED_HYDRAULICS)
from sprayer_control.boom.tuning import PsoSettings
from sprayer_control.cli.full_boom_tuning import main
from sprayer_control.common.params import merged
from sprayer_sim.plants.full_boom import FullBoom, VALVES
from sprayer_sim.sensors.ultrasonic import UltrasonicSensor

#: Seed 001's Table 4 ITSE tuning (docs/seeds.md), the roll scaled by 0.055, the wings by
#: 0.7: a wing loop on its tip sensor (10 m out) then has the seed's loop gain at its 7 m
#: point.
TABLE4_ITSE = {'kp': 0.26883, 'ki': 0.61123, 'kd': 0.29583, 'roll_gain_scale': 0.055,
               'wing_gain_scale': 0.7}
#: Table 4's ITSE tuning nudged (a random search within ±20 %, the wings' and the lift's
#: overshoot below 12.2 %, kd at the bound 0.3) so that every loop meets its requirements
#: on the split decomposition: there the wings measure their tips, whose flexible mode is
#: 1.18 times the seed's point's, and Table 4's overshoots 12.65 % > 12.5 %.
SPLIT_START = {'kp': 0.2449, 'ki': 0.6235, 'kd': 0.3, 'roll_gain_scale': 0.055,
               'wing_gain_scale': 0.7}
#: A coarse grid for the PSO's tests (5 ms steps over the 30 s horizon).
COARSE = {'t_end_s': 30.0, 'n_points': 6001}


def test_geometry_is_the_plants():
    """The documented geometry is the plant's and the controller's defaults; the heights'
    weights are the plant's at every nozzle and at off-nozzle points."""
    g = CoupledBoomGeometry()
    boom = FullBoom()
    sus = PendulumSuspension()
    for name in ('inertia_kg_m2', 'mass_kg', 'pendulum_length_m', 'spring_nm_rad',
                 'damping_nms_rad', 'gravity_m_s2'):
        assert getattr(g, name) == getattr(sus, name)
    assert (g.centre_width_m, g.wing_length_m, g.reference_lever_m, g.lift_ratio) == \
        (boom.centre_width_m, boom.wing_length_m, boom.reference_lever_m, boom.lift_ratio)
    assert g.roll_lever_m == boom.roll_lever_m
    assert g.roll_gain_rad_m == pytest.approx(DEFAULT_ROLL_GAIN, rel=1e-15)
    c = merged(FULL_BOOM_PARAMS, {})
    assert all(c[k] == pytest.approx(v, rel=1e-15) for k, v in g.controller_config().items())
    y = np.concatenate([boom.nozzle_y_m, [-12.0, -9.0, -2.0, 0.0, 1.3, 2.0, 9.0, 12.0]])
    np.testing.assert_allclose(point_weights(g, y), boom.point_weights(y), rtol=0, atol=1e-12)


def _valve_run(k, dt):
    """(largest nozzle and cylinder mismatch [m], largest nozzle excursion [m]) of valve
    ``k`` driven 1 V for 0.3 s, -0.5 V for 0.3 s, then shut, over 1 s, on FullBoom with the
    reduced hydraulics at ``dt`` against the model's zero-order-hold discretisation."""
    # The coupled model is the plant between its hydraulic limits: compared unbounded.
    boom = FullBoom('reduced', dt_s=dt, sensors=[UltrasonicSensor(seed=i) for i in range(3)],
                    limits=None)
    model = CoupledBoomModel(hydraulics=reduce_hydraulic(*hydraulic_tf()))
    n = model.a.shape[0]
    full = linalg.expm(np.block([[model.a, model.b_voltage],
                                 [np.zeros((4, n + 4))]]) * dt)
    ad, bd = full[:n, :n], full[:n, n:]
    c_noz = model.heights(boom.nozzle_y_m)
    x = np.zeros(n)
    worst_h = worst_x = biggest = 0.0
    for i in range(round(1.0 / dt)):
        v = np.zeros(4)
        v[k] = 1.0 if i * dt < 0.3 - 1e-9 else -0.5 if i * dt < 0.6 - 1e-9 else 0.0
        heights = boom.step(v)
        x = ad @ x + bd @ v
        worst_h = max(worst_h, np.abs(c_noz @ x + boom.height0_m - heights).max())
        worst_x = max(worst_x, np.abs(model.c_cylinder @ x - boom.cylinders_m).max())
        biggest = max(biggest, np.abs(heights - boom.height0_m).max())
    return worst_h, worst_x, biggest


@pytest.mark.parametrize('valve', VALVES)
@pytest.mark.parametrize('dt', [1e-3, 1e-2])
def test_linear_model_against_the_full_boom(valve, dt):
    """Every nozzle's height and every cylinder on the plant are the model's, exactly
    (1e-10 m), at a 1 ms and a 10 ms step: two state spaces built apart (the plant's joined
    from seed 001's blocks, the model's from the geometry), the frame's roll reaching the
    wings inside both."""
    k = VALVES.index(valve)
    worst_h, worst_x, biggest = _valve_run(k, dt)
    assert biggest > 0.05                                # the valve moved the boom
    assert worst_x < 1e-12
    assert worst_h < 1e-10


def test_decoupled_loops_are_the_single_wing_loops():
    """The decomposition perfect and the frame's roll kept from the wings: with the
    controller's gains (seed eq 4.2, roll 0.05) on seed 001's grid, each wing's figures are
    CascadeEvaluator's of the seed's loop, the roll's CascadeEvaluator's with the pendulum as
    its 'boom', the lift's python-control's step response of its loop, and no loop moves
    another's mode."""
    import control
    kp, ki, kd, tf = SEED_PID
    ev = CoupledEvaluator(CoupledBoomModel(measurement='modes', frame_coupling=False),
                          t_end_s=10.0, n_points=10000)
    figs = ev.figures(kp, ki, kd, 0.05, 1.0, tf)
    wing = CascadeEvaluator().figures(kp, ki, kd, tf).row()
    g = CoupledBoomGeometry()
    pendulum = ([g.half_width_m * g.spring_nm_rad / (g.inertia_kg_m2 * g.roll_lever_m)],
                [1.0, g.damping_nms_rad / g.inertia_kg_m2, g.stiffness_nm_rad / g.inertia_kg_m2])
    rs = LIFT_GAIN / (g.roll_gain_rad_m * g.half_width_m) * 0.05
    roll = CascadeEvaluator(boom=pendulum).figures(kp * rs, ki * rs, kd * rs, tf).row()
    s = control.tf('s')
    ls = LIFT_GAIN / g.lift_ratio
    hmf = control.feedback((kp * ls + ki * ls / s + kd * ls * s / (tf * s + 1)) * g.lift_ratio *
                           control.feedback(SEED_KPH * control.tf(*SEED_REDUCED_HYDRAULICS), 1),
                           1)
    y = np.asarray(control.step_response(hmf, T=ev.t).outputs, float)
    lift = figures_from_step(ev.t, y[None].copy(), np.array([True])).row()
    for k, ref in ((0, lift), (1, roll), (2, wing), (3, wing)):
        ours = figs.loops[k].row()
        for name, value in ref.items():
            assert ours[name] == pytest.approx(value, rel=1e-8, abs=1e-9, nan_ok=True), \
                (LOOPS[k], name)
    for c in figs.coupling.values():           # the modal form's floor; 'sensors': 1e-2
        assert np.abs(c).max() < 1e-8
    assert wing['ITSE'] == pytest.approx(0.0461, abs=1e-4)      # docs/boom.md, eq 4.2


@pytest.mark.parametrize('layout', [(-12.0, 0.0, 12.0), (-12.0, -5.0, 0.0, 5.0, 12.0),
                                    (-11.0, -1.0, 3.0, 10.0)])
def test_sensors_decomposition_decouples_at_rest(layout):
    """With the inner loops closed, the lift's and the roll's measured modes per metre of
    each cylinder reference are, at steady state, their own cylinder's static gain and
    nothing from the others (the decomposition's e = m + D g), whatever the sensors. A wing
    measures its own sensors over their ground (the split: it takes the fast tilt and
    heave at its tip), so its row is the steady-state height change at its sensors, the
    model's, fitted by its fold's shape at its outermost sensor: its own cylinder by
    Gb(0) x lever / 7 m, the other wing's by nothing, the lift by 1 m per m at a one-sensor
    wing, the roll cylinder down on the left and up on the right by about its tilt at the
    tip (exactly that with the default three sensors). The frame's pendulum and the booms'
    flexing only couple while they move."""
    model = CoupledBoomModel(sensor_y_m=layout)
    a, b = model.with_inner_loops()
    dc = model.c_modes @ np.linalg.solve(-a, b)
    g = model.cylinder_gains
    np.testing.assert_allclose(dc[:2], np.diag(g)[:2], rtol=0, atol=1e-9)
    heights = model.heights(model.sensor_y_m) @ np.linalg.solve(-a, b)
    y = np.asarray(layout)
    for k, side in ((2, -1.0), (3, 1.0)):
        on = side * y > 2.0
        shape = side * y[on] - 2.0
        expected = shape @ heights[on] / (shape @ shape) * shape.max()
        np.testing.assert_allclose(dc[k], expected, rtol=0, atol=1e-9)
        assert dc[k, k] == pytest.approx(g[k] * shape.max() / 7.0, rel=1e-9)
        assert dc[k, 5 - k] == pytest.approx(0.0, abs=1e-9)
        if on.sum() == 1:
            assert dc[k, 0] == pytest.approx(1.0, rel=1e-9)
    assert dc[2, 1] < 0 < dc[3, 1]
    if layout == (-12.0, 0.0, 12.0):
        np.testing.assert_allclose(dc[2:, 1], [-g[1], g[1]], rtol=1e-9)
    assert model.cylinder_gains[1] == pytest.approx(DEFAULT_ROLL_GAIN * 12.0)


def test_every_step_settles_on_its_own_mode():
    """On the coupled loop (three sensors, the frame's roll reaching the wings) from Table
    4's ITSE tuning: 30 s after each loop's step its own mode is at the step and the others
    back at rest, within the 2 % band every loop settles into (the integral action of
    each loop on a decoupled steady state)."""
    ev = CoupledEvaluator(**COARSE)
    y, stable = ev.step(*(TABLE4_ITSE[n] for n in TUNED), SEED_PID[3])
    assert stable[0]
    np.testing.assert_allclose(y[0, :, :, -1], np.eye(4), rtol=0, atol=0.02)
    assert np.abs(y[0, 1, 2]).max() > 0.01         # a wing's step moves the roll's mode


def test_pso_is_reproducible_and_never_worse_than_its_start():
    """Seed 001's update from the controller's defaults (eq 4.2, roll 0.05, which miss the
    seed's settling time: J = 4 x PENALTY + 4): the same seed gives the same run, another
    seed another, the best is better than the start and its cost the evaluator's at its
    parameters."""
    ev = CoupledEvaluator(**COARSE)
    settings = CoupledSettings(pso=PsoSettings(particles=12, iterations=4))
    runs = [tune_coupled('itse', settings, seed=s, evaluator=ev) for s in (3, 3, 4)]
    assert runs[0].params == runs[1].params and runs[0].history == runs[1].history
    assert runs[0].history != runs[2].history
    for r in runs:
        assert r.start == pytest.approx({'kp': 0.37, 'ki': 0.25, 'kd': 0.101,
                                         'roll_gain_scale': 0.05, 'wing_gain_scale': 1.0})
        # Four missed, each own step 1 relative to itself, and the coupling (the wings
        # taking the lift's and the roll's steps at their tips, 1.9 and 0.85 of their own
        # step's criterion each: the split's hand-off).
        assert r.start_cost == pytest.approx(4 * PENALTY + 4.0 + _coupling(r), abs=1e-6)
        assert 4.0 < _coupling(r) < 7.0
        assert r.cost < r.start_cost
        assert all(a >= b for a, b in zip(r.history, r.history[1:]))
        again = ev.figures(*(r.params[n] for n in TUNED), r.tf)
        assert again.cost('itse', settings.requirements, r.reference)[0] == \
            pytest.approx(r.cost, rel=1e-12)


def _coupling(run):
    """The coupling's share of a run's start cost: each mode's response to the other
    loops' steps relative to its own-step criterion."""
    start = run.start_figures['loops']
    return sum(sum(start[LOOPS[k]]['coupling'][LOOPS[j]] for k in range(4) if k != j) /
               run.reference[j] for j in range(4))


def test_cost_is_relative_to_the_start():
    """From a tuning with every loop within its requirements (:data:`SPLIT_START`) J is 4
    plus the coupling, each mode's part relative to its own-step criterion there; the
    roll's requirements are seed 001's with the times x 6."""
    settings = CoupledSettings(pso=PsoSettings(particles=2, iterations=1))
    r = tune_coupled('itse', settings, seed=0, start=SPLIT_START,
                     evaluator=CoupledEvaluator(**COARSE))
    start = r.start_figures['loops']
    assert all(row['meets_requirements'] for row in start.values())
    coupling = _coupling(r)
    # All of it is the wings' answer to the lift's and the roll's steps (a wing measures
    # its tip over its ground, whatever moved it); the rest, a wing's step reaching the
    # other wing and the roll (which measures the wings' fold from their cylinders, exact
    # at rest) while the boom flexes, is 1e-4 of its own criterion at most.
    wings = sum(start[k]['coupling'][w] / r.reference[LOOPS.index(w)]
                for k in ('lift', 'roll') for w in ('left', 'right'))
    assert coupling > 1.0 and wings == pytest.approx(coupling, rel=1e-4)
    for k in LOOPS:
        for j in ('lift', 'roll'):
            assert j == k or start[k]['coupling'][j] < 1e-4 * r.reference[LOOPS.index(j)]
    assert r.start_cost == pytest.approx(4.0 + coupling, rel=1e-12)
    assert r.reference[2] == pytest.approx(start['left']['ITSE'])
    assert seed_requirements()[1] == ROLL_REQUIREMENTS
    assert ROLL_REQUIREMENTS.settling_time_s == pytest.approx(6 * 3.6)


def _start_yaml(path):
    """A tuning as sprayer-tune-boom writes it, with a roll scale."""
    with open(path, 'w') as fh:
        yaml.safe_dump({'/**/boom_controller': {'ros__parameters': {
            'kp': SPLIT_START['kp'], 'ki': SPLIT_START['ki'], 'kd': SPLIT_START['kd'],
            'tf_s': 0.174313, 'roll_gain_scale': SPLIT_START['roll_gain_scale'],
            'wing_gain_scale': SPLIT_START['wing_gain_scale']}}}, fh)


def test_cli_writes_the_yaml_the_controller_loads(tmp_path, capsys):
    """sprayer-tune-full-boom from a single-wing YAML: the parameters it writes are the
    controller's ParamSpec names, load into FullBoomController, and give its loops the
    tuned gains with the controller's own scaling."""
    start, out = tmp_path / 'wing.yaml', tmp_path / 'full.yaml'
    _start_yaml(start)
    common = ['--criterion', 'itse', '--particles', '6', '--iterations', '2', '--points',
              str(COARSE['n_points']), '--quiet', '--start', str(start)]
    assert main(common + ['--roll-time-factor', '0.1', '--out', str(out)]) == 1
    assert not out.exists()                           # missed requirements: nothing written
    assert main(common + ['--out', str(out)]) == 0
    text = capsys.readouterr().out
    assert 'coupled ITSE: start' in text and 'wrote' in text
    doc = yaml.safe_load(out.read_text())
    assert out.read_text().startswith('# sprayer-tune-full-boom --criterion itse --seed 0')
    params = doc['/**/full_boom_controller']['ros__parameters']
    assert set(params) == set(TUNED) | {'tf_s'}
    assert set(params) <= {s.name for s in FULL_BOOM_PARAMS}
    split_config(params)                   # the node's parameters take it
    assert params['tf_s'] == 0.174313
    ctrl = FullBoomController(params)
    loops = {name: t for name, t in zip(LOOPS, ctrl.tuning.loops)}
    assert loops['left'].kp == pytest.approx(params['kp'] * params['wing_gain_scale'],
                                             rel=1e-12)
    assert loops['right'].ki == pytest.approx(params['ki'] * params['wing_gain_scale'],
                                              rel=1e-12)
    g = CoupledBoomGeometry()
    assert loops['roll'].kd == pytest.approx(params['kd'] * params['roll_gain_scale'] *
                                             LIFT_GAIN / (g.roll_gain_rad_m * 12.0))
    assert loops['lift'].kp == pytest.approx(params['kp'] * LIFT_GAIN)
    assert dataclasses.replace(ctrl.tuning.loops[2], config=None).tf_s == 0.174313


def test_cli_refuses_a_missing_or_broken_start_file_in_one_line(tmp_path, capsys):
    """--start of a missing file was a FileNotFoundError traceback, of a broken one a
    yaml ScannerError traceback."""
    broken = tmp_path / 'broken.yaml'
    broken.write_text('/**/boom_controller:\n  ros__parameters:\n    kp: [1\n')
    for path, reason in ((tmp_path / 'none.yaml', 'no such file'),
                         (broken, 'not valid YAML')):
        assert main(['--criterion', 'iae', '--quiet', '--start', str(path)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and reason in err[0] and str(path) in err[0]


def test_model_from_a_controller_config_measures_what_the_controller_measures():
    """CoupledBoomModel.from_config of the five-sensor width fit with the tips' share: at
    any small state the loops' measured modes are the controller's decomposition
    (FullBoomController.prepare's, the same object the controller steps) of the heights at
    the sensors and the cylinders' modes; without the share they differ. With the lift's
    ground filter (τ = 3 s) the lift measures its cylinder's share at once and the rest
    through 1 / (τ s + 1): the same at steady state, nothing of it at the first instant,
    and the filter's pole -1/τ in the open loop."""
    five = (-12.0, -6.0, 0.0, 6.0, 12.0)
    cfg = {'sensor_y_m': five, 'ground_fit': 'width', 'width_fit_end_share': 0.2}
    model = CoupledBoomModel.from_config(cfg)
    dec = FullBoomController.prepare(cfg).decomposition
    x = np.random.default_rng(3).standard_normal(model.a.shape[0])
    x *= 0.02 / np.max(np.abs(model.heights(np.array(five)) @ x))    # 2 cm at most
    heights = model.heights(np.array(five)) @ x
    cyl = model.cylinder_gains * (model.c_cylinder @ x)
    np.testing.assert_allclose(model.c_modes @ x, dec.modes(heights, np.ones(5, bool), cyl),
                               rtol=0, atol=1e-12)
    plain = CoupledBoomModel(sensor_y_m=five, ground_fit='width')
    assert np.max(np.abs((plain.c_modes - model.c_modes) @ x)) > 1e-5
    lag = CoupledBoomModel.from_config(dict(cfg, lift_ground_filter_s=3.0))
    n = model.a.shape[0]
    assert lag.a.shape == (n + 1, n + 1) and np.isclose(lag.a[n, n], -1.0 / 3.0)
    xl = np.append(x, 0.0)
    own = model.cylinder_gains[0] * (model.c_cylinder[0] @ x)
    assert lag.c_modes[0] @ xl == pytest.approx(own, abs=1e-15)
    np.testing.assert_allclose(lag.c_modes[1:, :n], model.c_modes[1:], rtol=0, atol=0)
    for m in (model, lag):
        a, b = m.with_inner_loops()
        m.dc = m.c_modes @ np.linalg.solve(-a, b)
    np.testing.assert_allclose(lag.dc, model.dc, rtol=0, atol=1e-9)
