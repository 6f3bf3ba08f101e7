"""Commissioning end to end: the excitation log, sprayer-commission, its parameter file, and
the commissioned loop on the physical sprayer plant against its exact linearisation."""

import json

import numpy as np
import pytest
import yaml

from sprayer_control.cli import commission, gpc_design
from sprayer_control.commissioning.design_rules import check_design, CheckLimits, design_for
from sprayer_control.commissioning.experiment import read_csv
from sprayer_control.commissioning.identification import plant_ellipsoid, plant_set
from sprayer_control.commissioning.parameter_ellipsoid import check_ellipsoid, ParameterEllipsoid
from sprayer_control.common.params import from_file_value
from sprayer_control.flow.controller import FLOW_CONTROLLER_PARAMS, FlowController
from sprayer_sim.demos import excitation_demo
from sprayer_sim.demos.commissioning_demo import figures, text
from sprayer_sim.loops.commissioning_loop import commission_sprayer

SPECS = {s.name: s for s in FLOW_CONTROLLER_PARAMS}


@pytest.fixture(scope='module')
def seed_rig_run(tmp_path_factory):
    log = tmp_path_factory.mktemp('commissioning') / 'excitation.csv'
    return commission_sprayer('seed_rig', 15.0, str(log), noise_std_lpm=0.1, seed=1), log


def _params(path):
    doc = yaml.safe_load(path.read_text())
    (key, section), = doc.items()
    assert key == '/**/flow_controller'
    return {k: from_file_value(SPECS[k], v) for k, v in section['ros__parameters'].items()}


def test_the_excitation_log_is_what_the_identification_reads(seed_rig_run):
    run, log = seed_rig_run
    assert run.status == 'done'
    data = read_csv(str(log))
    # one period of the 7-bit PRBS held 3 samples, and the stop instant (duty 0)
    assert len(data) == 381 + 1 and data.sample_time_s == pytest.approx(0.3)
    assert data.duty_pct[-1] == 0.0
    assert json.loads(log.with_name(log.name + '.json').read_text())['state'] == 'done'


@pytest.mark.parametrize('step', [0, 1])
def test_the_commissioned_loop_is_within_10_pct_of_the_exact_design(seed_rig_run, step):
    """Issue 13: the design from the identified model closes the loop on the nonlinear
    plant with an IAE within 10 % of the GPC designed (same tuning) from the plant's
    exact linearisation, for a +20 % and a -20 % setpoint step."""
    run, _ = seed_rig_run
    mine, reference = run.steps['same tuning'][step]
    assert mine.iae == pytest.approx(reference.iae, rel=0.10)
    assert run.commissioning.check.passed


@pytest.fixture(scope='module')
def field_24m_run(tmp_path_factory):
    log = tmp_path_factory.mktemp('commissioning') / 'excitation.csv'
    return commission_sprayer('field_24m', 100.0, str(log), noise_std_lpm=0.1, seed=1)


def test_the_24m_sprayer_is_commissioned_within_10_pct(field_24m_run):
    for mine, reference in field_24m_run.steps['same tuning']:
        assert mine.iae == pytest.approx(reference.iae, rel=0.10)


def test_the_documented_validation_table_is_what_the_runs_give(repo, seed_rig_run,
                                                               field_24m_run):
    result = {'seed_rig': {'flow_lpm': 15.0, **figures(seed_rig_run[0])},
              'field_24m': {'flow_lpm': 100.0, **figures(field_24m_run)}}
    doc = (repo / 'docs' / 'commissioning.md').read_text()
    for line in text(result).splitlines():
        assert line in doc, line


def test_the_documented_commissioning_run_is_what_the_commands_print(repo, tmp_path, capsys):
    log, out = tmp_path / 'excitation.csv', tmp_path / 'flow.yaml'
    assert excitation_demo.main(['--plant', 'seed_rig', '--out', str(log)]) == 0
    capsys.readouterr()
    assert commission.main([str(log), '--out', str(out)]) == 0
    printed = capsys.readouterr().out.replace(str(out), 'out/flow_commissioned.yaml')
    doc = (repo / 'docs' / 'commissioning.md').read_text()
    assert printed in doc


def test_one_command_writes_what_the_node_and_the_design_tool_load(seed_rig_run, tmp_path,
                                                                   capsys):
    run, log = seed_rig_run
    out = tmp_path / 'flow.yaml'
    assert commission.main([str(log), '--out', str(out), '--json']) == 0
    printed = json.loads(capsys.readouterr().out)
    params = _params(out)
    # the file is the design made from the identification of the same log
    ident, made = run.identification, run.commissioning
    assert params['model_a'] == pytest.approx(list(ident.model.a))
    assert params['n2'] == made.tuning.n2 and list(params['t_filter']) == list(made.tuning.t)
    assert params['lambda'] == pytest.approx(made.tuning.lam)
    assert printed['check']['passed'] and printed['params']['n2'] == made.tuning.n2
    # the node's controller takes it, and sprayer-gpc-design reads the same design
    controller = FlowController(params)
    assert np.allclose(controller.parts.design.S, made.design.S)
    assert gpc_design.main(['--params', str(out), '--json']) == 0
    design = json.loads(capsys.readouterr().out)
    assert np.allclose(design['S'], made.design.S)


def test_a_design_that_fails_its_check_is_not_written(seed_rig_run, tmp_path, capsys):
    _, log = seed_rig_run
    out = tmp_path / 'flow.yaml'
    assert commission.main([str(log), '--out', str(out), '--min-phase-margin', '89',
                            '--na-max', '2', '--nb-max', '2', '--delay-max', '3']) == 1
    assert not out.exists()
    assert 'check FAILED' in capsys.readouterr().out


def test_the_check_on_the_plant_set_is_on_by_default(seed_rig_run, tmp_path, capsys):
    """On the seed rig's log (flowmeter noise 0.1 l/min) the design meets the set's limits
    on every plant of the 95 % ellipsoid without a retuning, and the file is written;
    --no-check-set checks the identified model alone, with the same design."""
    _, log = seed_rig_run
    out, alone = tmp_path / 'flow.yaml', tmp_path / 'alone.yaml'
    assert commission.main([str(log), '--out', str(out)]) == 0
    assert 'plants the record allows' in capsys.readouterr().out
    assert commission.main([str(log), '--out', str(alone), '--no-check-set']) == 0
    assert 'plants the record allows' not in capsys.readouterr().out
    assert _params(out) == _params(alone)


@pytest.mark.parametrize('text, reason', [
    ('t_s,duty_pct\n0,1\n0.3,2\n', 'flow_lpm'),
    ('t_s,duty_pct,flow_lpm\n' + ''.join(f'{0.3 * min(k, 5)},{k % 7},15\n'
                                         for k in range(300)), 'time'),
])
def test_a_bad_record_writes_nothing(tmp_path, capsys, text, reason):
    path, out = tmp_path / 'bad.csv', tmp_path / 'flow.yaml'
    path.write_text(text)
    assert commission.main([str(path), '--out', str(out)]) == 2
    err = capsys.readouterr().err
    assert 'sprayer-commission: error:' in err and reason in err
    assert not out.exists()


def test_an_out_that_is_a_directory_is_refused_before_the_run(tmp_path, capsys):
    """It was written through <dir>.tmp after the whole run, the temporary file left."""
    assert commission.main([str(tmp_path / 'none.csv'), '--out', str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'a directory, not a file' in err[0]
    assert not (tmp_path.parent / (tmp_path.name + '.tmp')).exists()


def test_the_commissioned_design_is_within_1_2_of_the_exact_designs_by_the_same_rules(
        seed_rig_run, field_24m_run):
    """Issue 23's goal on the records the module runs (seed 1 of each sprayer), the design
    written with the plant set's check on: each step's IAE within 1.2 times that of the
    design the rules make from the exact linearisation."""
    for run in (seed_rig_run[0], field_24m_run):
        assert run.commissioning.check.passed
        for mine, reference in run.steps['own rules']:
            assert mine.iae <= 1.2 * reference.iae


def test_the_documented_ten_records_are_what_the_page_says(repo):
    """docs/commissioning.md's ten-record table: every design written and every ratio of
    both sprayers within 1.2, as its sentences say."""
    doc = (repo / 'docs' / 'commissioning.md').read_text()
    rows = [line.split() for line in doc.splitlines()
            if line.startswith(('seed_rig ', 'field_24m ')) and len(line.split()) == 13
            and line.split()[7] in ('yes', 'no')]
    assert len(rows) == 20
    assert all(r[7] == 'yes' for r in rows)
    assert max(float(v) for r in rows for v in r[11:13]) <= 1.2
    for name in ('seed_rig', 'field_24m'):
        worst = max(float(v) for r in rows if r[0] == name for v in r[11:13])
        assert f'{name}: 10 of 10 written, largest IAE ratio {worst:.3f}' in doc


def test_the_set_retunes_seed_3_on_the_whole_cut_set(tmp_path):
    """Seed 3 of the seed rig's ten records: the estimate has a root at -0.90 (A(-1) =
    0.33), the integrator and 0.685. The rules' design (N2 14, λ 0.188, T 1 - 0.9 z^-1)
    reaches the gain margin on a plant inside the 95 % set, one the record allows (its cost
    on the record puts it at 0.89 of the radius); the retuning's T 1 - 0.95 z^-1 (N2 and λ
    the rules') meets the limits on all of it, cut at the estimate's A(-1) (uncut, the set
    reaches a plant with a root at -1, whose gain margin no tuning meets at Nyquist), and
    on every sampled point; its steps are within issue 23's 1.2 of the exact
    linearisation's design by the same rules."""
    run = commission_sprayer('seed_rig', 15.0, str(tmp_path / 'seed3.csv'),
                             noise_std_lpm=0.1, seed=3)
    ident, made = run.identification, run.commissioning
    assert np.min(np.abs(ident.model.poles() + 0.90)) < 0.01
    ell = plant_ellipsoid(ident)
    rules_own = design_for(ident.model, ident.noise_std_lpm)
    assert rules_own.tuning.n2 == 14 and rules_own.check.passed
    missed = check_ellipsoid(rules_own.design, ell, CheckLimits())
    assert not missed.passed and missed.limit == 'gain margin'
    theta = np.concatenate([missed.plant.a[1:], missed.plant.b[1:]])
    assert np.sqrt(ell.record.radius2(theta)) / ell.radius == pytest.approx(0.89, abs=0.01)
    assert made.check.passed and (made.tuning.n2, made.tuning.nu) == (14, 3)
    assert made.tuning.lam == pytest.approx(0.1876, rel=1e-3)
    assert made.tuning.t == pytest.approx((1.0, -0.95))
    assert check_ellipsoid(made.design, ell, CheckLimits()).passed
    uncut = check_ellipsoid(made.design, ParameterEllipsoid.of(
        ident.model, ident.cov_scale * ident.cov, 0.95, cut=False), CheckLimits())
    assert not uncut.passed
    assert uncut.w_rad_s == pytest.approx(np.pi / 0.3, rel=1e-3)
    assert np.min(np.abs(uncut.plant.poles() + 1.0)) < 0.01
    assert all(check_design(made.design, p, ident.noise_std_lpm).passed
               for _, p in plant_set(ident))
    for mine, reference in run.steps['own rules']:
        assert mine.iae <= 1.2 * reference.iae
