"""Integrating plants and records about an operating point: the identification's answers
against the plant that made the record."""

import json

import numpy as np
from scipy.signal import lfilter

from sprayer_control.cli.identify import main as identify_main

from sprayer_control.commissioning.design_rules import check_design, design_for
from sprayer_control.commissioning.experiment import ExperimentData, write_csv
from sprayer_control.commissioning.identification import alternatives, candidate_structures, \
    identify, plant_ellipsoid
from sprayer_control.flow.model import PolyModel
from sprayer_sim.demos.identify_demo import closed_loop_test, prbs
from sprayer_sim.loops.commissioning_loop import exact_model

GRID = {'na_max': 3, 'nb_max': 3, 'delay_max': 4}


def integrating_record():
    """The seed rig's exact linearisation (the plunger's integrator, its root at 1 + 9e-16)
    under a P controller at 15 l/min with a PRBS: 10 min, flowmeter noise 0.1 l/min."""
    plant = exact_model('seed_rig', 15.0)
    data, _ = closed_loop_test(model=plant, noise_std_lpm=0.1, setpoint_lpm=15.0, kp=3.0,
                               duration_s=600.0, seed=2)
    return plant, data


def test_an_integrating_plant_is_identified_and_commissioned_with_its_integrator():
    """Before, every candidate whose integrator root landed at 1 + 1e-6 or above was scored
    -inf (13 of the 45 of this grid, 20 of the 72 of the default grid on this record)."""
    plant, data = integrating_record()
    for integrator in (False, True):
        ident = identify(data, integrator=integrator, **GRID)
        assert all(np.isfinite(c.fit_pct) for c in ident.candidates), integrator
        roots = ident.model.poles()
        assert np.min(np.abs(roots - 1.0)) < 1e-3
        if integrator:
            assert abs(sum(ident.model.a)) < 1e-12          # A(1) = 0: the root is 1
        # as sprayer-commission does: checked (and retuned) on the plants the record allows
        made = design_for(ident.model, ident.noise_std_lpm, alternatives=alternatives(ident),
                          ellipsoid=plant_ellipsoid(ident))
        assert made.check.passed, made.check.failures
        assert check_design(made.design, plant).passed          # and on the plant itself
        assert ident.duty0_pct == 0.0       # the plunger holds any flow at duty 0


def test_a_known_integrator_is_the_root_at_1_of_every_candidate():
    grid = candidate_structures(2, 1, 1, integrator=True)
    assert all(s.integrator and 'integrator' in s.label() for s in grid)
    assert {s.free_parameters for s in grid} == {s.parameters - 1 for s in grid}


#: A well-damped plant (poles 0.6 ± 0.37j) and its operating point: 15 l/min at 20 % duty.
PLANT = PolyModel((1.0, -1.2, 0.5), (0.0, 0.8, 0.4), delay=2, sample_time_s=0.1)
FLOW0, DUTY0 = 15.0, 20.0


def offset_records(n=1500, seed=3):
    """The same open-loop PRBS test as deviations (around 0) and as the meter and the
    valve see it (around 15 l/min and 20 %): y - 15 = G (u - 20)."""
    rng = np.random.default_rng(seed)
    du = 5.0 * prbs(n, 2)
    dy = lfilter(PLANT.numerator, PLANT.a, du) + 0.2 * rng.standard_normal(n)
    t = np.arange(n) * PLANT.sample_time_s
    return (ExperimentData(t, du, dy, PLANT.sample_time_s, 'deviations'),
            ExperimentData(t, du + DUTY0, dy + FLOW0, PLANT.sample_time_s, 'absolute'))


def test_a_record_about_15_lpm_identifies_what_the_same_record_about_0_does():
    """The constant A(1) 15 - B(1) 20 of the absolute record is estimated, as the duty at
    which the model's flow is 0; before, it was forced into A and B (a1 off by many std)."""
    grid = {'na_max': 2, 'nb_max': 2, 'delay_max': 3}
    deviations, absolute = (identify(r, nc=0, **grid) for r in offset_records())
    assert deviations.structure == absolute.structure
    assert deviations.duty0_pct == 0.0
    # the duty that gives flow 0 by the model: 20 % - 15 l/min / static gain
    gain = PLANT.dc_gain()
    assert abs(absolute.duty0_pct - (DUTY0 - FLOW0 / gain)) < 0.5
    coef = [np.concatenate([i.model.a[1:], i.model.b[1:]]) for i in (deviations, absolute)]
    std = np.concatenate([deviations.std_a[1:], deviations.std_b[1:]])
    assert np.all(np.abs(coef[0] - coef[1]) < 0.5 * std)
    truth = np.concatenate([PLANT.a[1:], PLANT.numerator[absolute.structure.nk:]])
    assert np.all(np.abs(coef[1] - truth) < 3.0 * std)


def test_the_command_line_takes_the_known_integrator(tmp_path, capsys):
    _, data = integrating_record()
    write_csv(tmp_path / 'int.csv', data)
    assert identify_main([str(tmp_path / 'int.csv'), '--integrator', '--json', '--na-max', '2',
                          '--nb-max', '2', '--delay-max', '3']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['structure']['integrator'] is True
    assert abs(sum(out['a'])) < 1e-12
