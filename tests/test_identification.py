"""sprayer-identify: the ARMAX model of a recorded test, against models known beforehand."""

import contextlib
import importlib
import io
import json
import os
import subprocess
import sys
import tempfile
import time
import warnings

import numpy as np
import pytest
from scipy.signal import lfilter
import yaml

import msg_defs
from sprayer_control.cli import gpc_design
from sprayer_control.cli.identify import main as identify_main, read_record
from sprayer_control.cli.output import write_atomically
from sprayer_control.commissioning.experiment import (check_experiment, ExperimentData,
                                                      ExperimentError, MAX_ROWS, read_csv,
                                                      write_csv)
from sprayer_control.commissioning.identification import (alternatives, candidate_structures,
                                                          FIT_MARGIN_PCT, identify,
                                                          Structure)
from sprayer_control.flow.controller import design_from_config, FLOW_CONTROLLER_PARAMS
from sprayer_control.common.params import defaults
from sprayer_control.flow.gpc import GpcDesign, GpcTuning
from sprayer_control.flow.model import LOOP_DELAY, PolyModel, SEED_FLOW_MODEL
from sprayer_sim.demos.identify_demo import (closed_loop_test, prbs, relay_prbs_test,
                                             SEED_STRUCTURE)
from sprayer_sim.harness.bag import BagWriter

TS = 0.1
#: A well-damped test plant, y(k) = 1.2 y(k-1) - 0.5 y(k-2) + 0.8 u(k-3) + 0.4 u(k-4):
#: poles 0.6 +- 0.37j, two samples of delay beyond the sampling one.
PLANT = PolyModel((1.0, -1.2, 0.5), (0.0, 0.8, 0.4), delay=2, sample_time_s=TS)
NOISE_C = (1.0, 0.5)


def open_loop(model, n, noise_std=0.0, c=NOISE_C, seed=0, hold=2):
    """An open-loop PRBS record of ``model`` with ARMAX noise C e / A (std of e)."""
    u = 10.0 * prbs(n, hold)
    e = noise_std * np.random.default_rng(seed).standard_normal(n)
    y = lfilter(model.numerator, model.a, u) + lfilter(c, model.a, e)
    return ExperimentData(np.arange(n) * model.sample_time_s, u, y, model.sample_time_s, 'sim')


def small_grid(nc=None):
    return candidate_structures(na_max=3, nb_max=2, delay_max=3, nc=nc)


def test_noise_free_arx_is_recovered_exactly():
    model = PolyModel((1.0, -1.5, 0.7), (0.0, 1.0, 0.5), 0, TS)
    ident = identify(open_loop(model, 600), structures=small_grid(nc=0))
    assert ident.structure == Structure(2, 2, 1, 0)
    np.testing.assert_allclose(ident.model.a, model.a, atol=1e-9)
    np.testing.assert_allclose(ident.model.b, model.b, atol=1e-9)
    assert ident.model.delay == 0
    assert ident.fit_pct == pytest.approx(100.0, abs=1e-6)


def test_noise_free_model_with_delay_is_recovered_exactly():
    ident = identify(open_loop(PLANT, 600), structures=small_grid(nc=0))
    assert (ident.structure.na, ident.structure.nb, ident.model.delay) == (2, 2, 2)
    np.testing.assert_allclose(ident.model.a, PLANT.a, atol=1e-7)
    np.testing.assert_allclose(ident.model.b, PLANT.b, atol=1e-7)


@pytest.mark.parametrize('seed', [1, 2])
def test_orders_and_delay_are_chosen_right_on_noisy_data(seed):
    data = open_loop(PLANT, 1500, noise_std=0.5, seed=seed)
    ident = identify(data, structures=candidate_structures(3, 3, 3, nc=1))
    assert (ident.structure.na, ident.structure.nb, ident.model.delay) == (2, 2, 2)
    # Uncertainty: the true coefficients within 3 standard deviations of the estimates.
    for est, std, true in ((ident.model.a, ident.std_a, PLANT.a),
                           (ident.model.b, ident.std_b, PLANT.b), (ident.c, ident.std_c,
                                                                   NOISE_C)):
        assert np.all(np.abs(np.subtract(est, true)) <= 3.0 * np.asarray(std) + 1e-12)
    assert ident.whiteness.ok
    assert ident.noise_std_lpm == pytest.approx(0.5, rel=0.1)


def test_whiteness_fails_on_an_under_modelled_structure():
    data = open_loop(PLANT, 1500, noise_std=0.5, seed=1)
    true = identify(data, structures=[Structure(2, 2, 3, 1)])
    under = identify(data, structures=[Structure(1, 1, 3, 0)])
    assert true.whiteness.white and true.whiteness.independent
    assert not under.whiteness.white
    assert not under.whiteness.independent
    assert under.fit_pct < true.fit_pct - 5.0


#: Seed 000's flowmeter noise (docs/flow.md, seed §6.1) [l/min].
SEED_NOISE_LPM = 0.5
#: Seed 000's tuning (Fig. 5): N2 20, Nu 3, λ 1, δ 15.
SEED_TUNING = GpcTuning(n2=20, nu=3, lam=1.0, delta=15.0)


def relative(m, ref):
    """Relative Frobenius distance ||m - ref|| / ||ref||."""
    return float(np.linalg.norm(m - ref) / np.linalg.norm(ref))


@pytest.fixture(scope='module')
def seed_run():
    """Seed 000's plant in a 10 min relay + PRBS test (CSV convention), identified on a grid
    around it."""
    data, true = relay_prbs_test(noise_std_lpm=SEED_NOISE_LPM, seed=0)
    grid = candidate_structures(na_max=3, nb_max=2, delay_max=4, na_min=2)
    return data, true, identify(data, structures=[s for s in grid if s.nk >= 3])


def test_the_seed_test_stays_physical(seed_run):
    data, true, _ = seed_run
    assert np.all(np.abs(data.duty_pct) <= 100.0)
    assert 5.0 <= true.min() and true.max() <= 25.0     # the flowmeter's range, near 15 l/min


def test_seed_plant_identified_with_its_delay_gain_and_dominant_poles(seed_run):
    _, _, ident = seed_run
    seed = SEED_FLOW_MODEL.with_delay(LOOP_DELAY)
    # The dead time from command to record: the plant's 3 samples and the loop's one.
    assert np.flatnonzero(ident.model.numerator)[0] == np.flatnonzero(seed.numerator)[0] == 4
    poles = np.sort(np.abs(ident.model.poles()))[::-1]
    assert poles[0] == pytest.approx(0.9987, abs=0.002)     # the valve's near-integrator
    assert poles[1] == pytest.approx(0.7608, abs=0.03)
    assert ident.noise_std_lpm == pytest.approx(SEED_NOISE_LPM, rel=0.1)
    assert ident.whiteness.ok


def test_seed_design_from_the_identified_model(seed_run):
    """At the seed's noise the test resolves the delay, the near-integrator and the 0.76 pole
    but not the -0.29 one: the model chosen is of order 2 (docs/commissioning-identify.md).
    Measured over noise seeds 0-2: S within 0.6-4.1 %, the step response over N2 within
    0.4-2.7 % (relative Frobenius / 2-norm; seed 0 the worst, na 2 nb 1 chosen); X has
    other columns (order 2)."""
    _, _, ident = seed_run
    plant = SEED_FLOW_MODEL.with_delay(LOOP_DELAY)
    seed = GpcDesign(plant, SEED_TUNING)
    design = GpcDesign(ident.model, SEED_TUNING)
    assert relative(design.S, seed.S) < 0.05      # S is Nu x Nu whatever the structure
    steps = [lfilter(m.numerator, m.a, np.ones(SEED_TUNING.n2 + 1)) for m in (ident.model, plant)]
    assert relative(*steps) < 0.03
    # Its closed loop on the seed's true plant is stable, as the seed's.
    assert np.max(np.abs(design.closed_loop_poles(plant))) < 1.0


def _seed_structure_fit(noise_std_lpm, duration_s, seed=0):
    """Seed 000's plant identified in its own structure from a relay + PRBS test."""
    data, true = relay_prbs_test(noise_std_lpm=noise_std_lpm, seed=seed, duration_s=duration_s)
    return true, identify(data, structures=[SEED_STRUCTURE])


def _coefficient_errors(ident):
    """|estimate - seed| / reported std over the free coefficients of a and b."""
    seed = SEED_FLOW_MODEL.with_delay(LOOP_DELAY)
    est = np.concatenate([ident.model.a[1:], ident.model.b[1:]])
    true = np.concatenate([seed.a[1:], seed.numerator[SEED_STRUCTURE.nk:]])
    return np.abs(est - true) / np.concatenate([ident.std_a[1:], ident.std_b[1:]])


def _designs(ident):
    plant = SEED_FLOW_MODEL.with_delay(LOOP_DELAY)
    return GpcDesign(ident.model, SEED_TUNING), GpcDesign(plant, SEED_TUNING)


def test_seed_structure_at_the_seed_noise_in_a_10_min_relay_test():
    """0.5 l/min, 10 min relay + PRBS, seed's structure (docs/commissioning-identify.md:
    seeds 0-2 give a, b within 2.9 reported std, S 0.7-1.6 %, X 13-55 %). The -0.29 pole's
    mode is barely seen: std of a1 0.16-0.34 (11-23 % of it), so X (which carries A's
    coefficients) is far from 1 %; S (Nu x Nu, the step response's share) is within 2 %."""
    true, ident = _seed_structure_fit(SEED_NOISE_LPM, 600.0)
    assert 5.0 <= true.min() and true.max() <= 25.0     # the flowmeter's range
    assert np.all(_coefficient_errors(ident) <= 3.0)
    assert 0.1 < ident.std_a[1] < 0.4
    design, seed = _designs(ident)
    assert relative(design.S, seed.S) < 0.02
    assert 0.1 < relative(design.X, seed.X) < 0.6
    # Its closed loop on the seed's true plant is stable, as the seed's.
    assert np.max(np.abs(design.closed_loop_poles(SEED_FLOW_MODEL.with_delay(LOOP_DELAY)))) < 1.0


def test_seed_structure_gives_the_seed_s_and_x_to_1_pct_at_0_01_lpm():
    """0.01 l/min, 30 min relay + PRBS: S and X within 1 % of the seed design's (seeds 0-2:
    X 0.08-0.54 %), the coefficients within 3 reported std (1.6 measured), and that std
    shrinking as 1/sqrt(length) against a 10 min test of the same noise (the estimator is
    consistent: no bias floor)."""
    _, ident = _seed_structure_fit(0.01, 1800.0)
    _, short = _seed_structure_fit(0.01, 600.0)
    assert np.all(_coefficient_errors(ident) <= 3.0)
    assert np.all(_coefficient_errors(short) <= 3.0)
    assert short.std_a[1] / ident.std_a[1] == pytest.approx(np.sqrt(3.0), rel=0.1)
    design, seed = _designs(ident)
    assert relative(design.S, seed.S) < 0.01
    assert relative(design.X, seed.X) < 0.01


def test_json_and_yaml_are_what_sprayer_gpc_design_takes(tmp_path, capsys):
    data, _ = closed_loop_test(noise_std_lpm=SEED_NOISE_LPM, seed=1, duration_s=300.0)
    path, yml = tmp_path / 'seed.csv', tmp_path / 'flow_id.yaml'
    write_csv(path, data)
    assert identify_main([str(path), '--json', '--out', str(yml), '--na-max', '2',
                          '--nb-max', '1', '--delay-max', '3']) == 0
    out = json.loads(capsys.readouterr().out)
    args = ['--json', '--a=' + ','.join(map(repr, out['a'])),
            '--b=' + ','.join(map(repr, out['b'])), '--delay', str(out['delay']),
            '--ts', repr(out['sample_time_s'])]
    assert gpc_design.main(args) == 0
    from_cli = json.loads(capsys.readouterr().out)
    model = PolyModel(out['a'], out['b'], out['delay'], out['sample_time_s'])
    config = dict(defaults(FLOW_CONTROLLER_PARAMS), model_a=model.a, model_b=model.b,
                  model_delay=model.delay, sample_time_s=model.sample_time_s)
    direct = design_from_config(config)
    np.testing.assert_allclose(from_cli['S'], direct.S, rtol=1e-12)
    np.testing.assert_allclose(from_cli['X'], direct.X, rtol=1e-12)
    assert 0.0 < out['fit_pct'] <= 100.0
    # The parameter file: the same model, floats as floats, read by the design tool.
    params = yaml.safe_load(yml.read_text())['/**/flow_controller']['ros__parameters']
    assert params == {'sample_time_s': out['sample_time_s'], 'model_a': out['a'],
                      'model_b': out['b'], 'model_delay': out['delay']}
    assert all(isinstance(v, float) for v in params['model_a'] + params['model_b'])
    assert gpc_design.main(['--params', str(yml), '--json']) == 0
    from_yaml = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(from_yaml['X'], direct.X, rtol=1e-12)


def _csv(tmp_path, text):
    path = tmp_path / 'bad.csv'
    path.write_text(text)
    return path


def _rows(n, duty=lambda k: 10.0 * (-1) ** (k // 3), skip=()):
    return ''.join(f'{0.3 * k:.1f},{duty(k)},{15.0 + 0.01 * k}\n' for k in range(n)
                   if k not in skip)


@pytest.mark.parametrize('text, reason', [
    ('t_s,duty_pct\n0,1\n', 'no column flow_lpm'),
    ('t_s,duty_pct,flow_lpm\n' + _rows(400).replace('3.0,', '2.7,', 1), 'row 12'),
    ('t_s,duty_pct,flow_lpm\n' + _rows(30), 'too short'),
    ('t_s,duty_pct,flow_lpm\n' + _rows(400, lambda k: 5.0), 'no excitation'),
    ('t_s,duty_pct,flow_lpm\n' + _rows(400).replace('15.05', 'abc', 1), 'not numeric'),
    ('t_s,duty_pct,flow_lpm\n' + _rows(400).replace('15.05', 'nan', 1), 'not a finite'),
    ('t_s,duty_pct,flow_lpm\n' + _rows(400, skip=(10,)), 'row 12: interval 0.6 s'),
])
def test_a_bad_file_exits_2_with_the_reason_and_writes_no_yaml(tmp_path, capsys, text, reason):
    path, yml = _csv(tmp_path, text), tmp_path / 'out.yaml'
    assert identify_main([str(path), '--out', str(yml)]) == 2
    err = capsys.readouterr().err
    assert reason in err and str(path) in err and len(err.strip().splitlines()) == 1
    assert not yml.exists()
    with pytest.raises(ExperimentError, match=reason):
        read_csv(path, min_samples=100)


def test_a_missing_file_is_a_clear_error(tmp_path, capsys):
    assert identify_main([str(tmp_path / 'none.csv')]) == 2
    assert 'no such file' in capsys.readouterr().err


def _bag(path, data):
    """The record as the flow loop publishes it: each command at t_k, each flowmeter sample
    stamped at the instant it was taken (one period before the command that reads it)."""
    offset_ns = 10_000_000_000
    with BagWriter(path) as bag:
        for topic in (msg_defs.FLOW_VALVE_COMMAND, msg_defs.FLOW_MEASURED):
            bag.add_topic('/' + topic.name, topic.msg_type)
        ts_ns = int(round(data.sample_time_s * 1e9))
        for k in range(len(data)):
            t_ns = offset_ns + int(round(data.t_s[k] * 1e9))
            meter = msg_defs.joint_state(msg_defs.FLOW_MEASURED, _stamp(t_ns - ts_ns),
                                         velocity=data.flow_lpm[k] / msg_defs.LPM_PER_M3S)
            bag.write('/' + msg_defs.FLOW_MEASURED.name, t_ns - ts_ns, meter)
            cmd = msg_defs.joint_state(msg_defs.FLOW_VALVE_COMMAND, _stamp(t_ns),
                                       effort=data.duty_pct[k] / 100.0)
            bag.write('/' + msg_defs.FLOW_VALVE_COMMAND.name, t_ns, cmd)


def _stamp(ns):
    from builtin_interfaces.msg import Time
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def test_a_bag_gives_the_identification_of_the_csv_of_the_same_run(tmp_path):
    data, _ = closed_loop_test(noise_std_lpm=SEED_NOISE_LPM, seed=3, duration_s=300.0)
    write_csv(tmp_path / 'run.csv', data)
    _bag(tmp_path / 'run_bag', data)
    from_bag = read_record(tmp_path / 'run_bag')
    from_csv = read_record(tmp_path / 'run.csv')
    np.testing.assert_allclose(from_bag.duty_pct, from_csv.duty_pct, rtol=1e-12)
    np.testing.assert_allclose(from_bag.flow_lpm, from_csv.flow_lpm, rtol=1e-12)
    assert from_bag.sample_time_s == from_csv.sample_time_s
    grid = [Structure(2, 1, 4, 2), Structure(2, 1, 3, 2)]
    a, b = identify(from_bag, structures=grid), identify(from_csv, structures=grid)
    assert a.structure == b.structure
    # The bag carries SI values (m^3/s, duty fractions): the round trip moves the records by
    # 1e-16 and the optimiser's stop by less than 1e-6 of a coefficient.
    np.testing.assert_allclose(a.model.a, b.model.a, rtol=1e-6)
    np.testing.assert_allclose(a.model.b, b.model.b, rtol=1e-6)


def test_text_output_names_the_structure_coefficients_tests_and_candidates(tmp_path, capsys):
    model = PolyModel((1.0, -1.5, 0.7), (0.0, 1.0, 0.5), 0, TS)
    write_csv(tmp_path / 'arx.csv', open_loop(model, 300))
    assert identify_main([str(tmp_path / 'arx.csv'), '--nc', '0', '--na-max', '2',
                          '--nb-max', '2', '--delay-max', '1']) == 0
    out = capsys.readouterr().out
    assert 'identified ARX: na=2 nb=2 delay=0 nc=0' in out
    assert 'A = [1 ± 0, -1.5 ± ' in out and 'B = [0 ± 0, 1 ± ' in out
    assert 'fit (validation, simulated output) 100.00 %' in out
    assert 'Ljung-Box' in out and 'residual vs past input' in out
    assert len([line for line in out.splitlines() if line.endswith('<- chosen')]) == 1
    assert sum(1 for line in out.splitlines() if line.strip()[:1].isdigit()) == 2 * 2 * 2


def test_the_alternatives_are_the_other_structures_that_fit_as_well():
    data, _ = closed_loop_test(noise_std_lpm=SEED_NOISE_LPM, seed=1, duration_s=300.0)
    ident = identify(data, na_max=2, nb_max=2, delay_max=4)
    alts = dict(alternatives(ident))
    assert ident.structure.label() not in alts
    near = [c for c in ident.candidates if c.structure != ident.structure
            and c.fit_pct >= ident.fit_pct - 2 * FIT_MARGIN_PCT and c.residuals_ok]
    assert near and sorted(alts) == sorted(c.structure.label() for c in near)
    for c in near:
        assert alts[c.structure.label()].delay == c.structure.nk - 1


def _cli(*args, module='identify'):
    """``sprayer-identify ARGS`` (``module``: the cli module, e.g. 'commission') run in this
    process, as ``python -m`` runs it (``raise SystemExit(main())``) but without a fresh
    interpreter importing scipy again: (exit code, stdout, stderr lines). A warning counts as
    a line of stderr, as a process would print it there (the overflowing fits warned). For a
    run that may not end, use :func:`_cli_process` (its timeout kills it)."""
    main = importlib.import_module(f'sprayer_control.cli.{module}').main
    out, err = io.StringIO(), io.StringIO()
    with warnings.catch_warnings(record=True) as caught, \
            contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        warnings.simplefilter('always')
        try:
            code = main([*map(str, args)])
        except SystemExit as exc:           # argparse's refusals
            code = exc.code
    lines = err.getvalue().strip().splitlines()
    return code, out.getvalue(), lines + [str(w.message) for w in caught]


def _cli_process(*args, timeout=60, module='identify'):
    """``sprayer-identify ARGS`` as a process: (exit code, stdout, stderr lines)."""
    proc = subprocess.run([sys.executable, '-m', f'sprayer_control.cli.{module}',
                           *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)
    return proc.returncode, proc.stdout, proc.stderr.strip().splitlines()


def _record(tmp_path, rows, header='t_s,duty_pct,flow_lpm,pressure_bar'):
    path = tmp_path / 'rec.csv'
    path.write_text(header + '\n' + ''.join(rows))
    return path


def _good_rows(n=400):
    return [f'{0.3 * k:.1f},{10.0 * (-1) ** (k // 3)},{15.0 + 0.01 * k},1.5\n'
            for k in range(n)]


@pytest.mark.parametrize('edit, reason, cli', [
    # A cell left out: its pressure (1.5) was read as its flow, exit 0, model written.
    (lambda r: r.__setitem__(40, '12.0,10.0,1.5\n'), 'row 42: 3 cells, the header has 4', _cli),
    (lambda r: r.__setitem__(40, '12.0,10.0,15.4,1.5,9\n'), 'row 42: 5 cells', _cli),
    # Finite, but no reading: the fits overflowed (RuntimeWarnings, "SVD did not converge")
    # for minutes, inside LAPACK where no alarm interrupts them: a process, killed at 60 s.
    (lambda r: r.__setitem__(40, '12.0,10.0,1e308,1.5\n'), 'row 42: flow_lpm is 1e+308',
     _cli_process),
    (lambda r: r.__setitem__(40, '12.0,1e308,15.4,1.5\n'), 'row 42: duty_pct is 1e+308',
     _cli_process),
    (lambda r: r.__setitem__(40, '-1.7e308,10.0,15.4,1.5\n'), 'row 42: t_s is -1.7e+308',
     _cli_process),
])
def test_a_corrupt_row_is_one_line_naming_it_and_writes_nothing(tmp_path, edit, reason, cli):
    rows = _good_rows()
    edit(rows)
    yml = tmp_path / 'out.yaml'
    code, out, err = cli(_record(tmp_path, rows), '--out', yml)
    assert code == 2 and out == '' and len(err) == 1 and reason in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ['rec.csv']


def test_an_output_path_it_cannot_write_is_refused_before_the_run(tmp_path):
    """--out naming a directory left out.yaml.tmp beside it after the run; a path under a
    file failed after the run. Both are refused before the record is read (the record is
    missing: the output path is what is named)."""
    folder = tmp_path / 'out'
    folder.mkdir()
    (tmp_path / 'a_file').write_text('x')
    for out, reason in ((folder, 'a directory, not a file'),
                        (tmp_path / 'a_file' / 'params.yaml', 'is a file'),
                        (tmp_path / 'none' / 'params.yaml', 'does not exist')):
        code, _, err = _cli(tmp_path / 'missing.csv', '--out', out)
        assert code == 2 and len(err) == 1 and reason in err[0] and '--out' in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ['a_file', 'out']
    assert list(folder.iterdir()) == []


def test_a_million_rows_are_refused_at_once():
    """10^6 rows gave no answer in 450 s: the read stops at the first row past
    MAX_ROWS (100 000, 2.8 h at 0.1 s) with the reason, whatever the file's length."""
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, 'long.csv')
        n = 10 ** 6
        t = np.arange(n) * 0.1
        u = 10.0 * prbs(n, 3)
        with open(path, 'w') as f:
            f.write('t_s,duty_pct,flow_lpm\n')
            # What np.savetxt(fmt='%.6f') writes, in half its time.
            rows = zip(t.tolist(), u.tolist(), (15.0 + 0.01 * u).tolist())
            f.writelines('%.6f,%.6f,%.6f\n' % row for row in rows)
        start = time.monotonic()
        code, out, err = _cli_process(path)
        elapsed = time.monotonic() - start
    assert code == 2 and len(err) == 1 and f'more than {MAX_ROWS} rows' in err[0], err
    assert elapsed < 30.0
    with pytest.raises(ExperimentError, match='more than 100000 rows'):
        check_experiment(np.arange(MAX_ROWS + 1.0), np.ones(MAX_ROWS + 1),
                         np.ones(MAX_ROWS + 1), 'bag')


def test_the_fit_refuses_more_unknowns_than_residuals_as_the_library_does():
    """leastsq raises a TypeError where least_squares(method='lm') raises a ValueError,
    which the callers catch: the fit raises the library's ValueError."""
    from scipy.optimize import least_squares
    from sprayer_control.commissioning import identification

    def residuals(x):
        return np.array([x[0] - 1.0])

    def jacobian(x):
        return np.array([[1.0, 0.0]])
    with pytest.raises(ValueError):
        least_squares(residuals, [0.0, 0.0], jac=jacobian, method='lm')
    with pytest.raises(ValueError, match='must not exceed'):
        identification._levenberg_marquardt(residuals, [0.0, 0.0], jacobian)


@pytest.mark.parametrize('structure', [Structure(2, 2, 3, 1), Structure(2, 2, 3, 2, nd=1),
                                       Structure(2, 2, 3, 2, output_error=True)])
def test_the_fits_shortcuts_compute_what_the_library_computes(monkeypatch, structure):
    """The prediction-error fit filters its FIR parts with np.convolve and calls MINPACK's
    lmder through leastsq: lfilter(b, [1], x) and least_squares(method='lm',
    x_scale='jac') with the same tolerances give the same estimate (ARMAX, Box-Jenkins
    and output error on a noisy record)."""
    from scipy.optimize import least_squares
    import sprayer_control.commissioning.identification as identification
    data = open_loop(PLANT, 400, noise_std=0.5, seed=4)
    u = data.duty_pct - np.mean(data.duty_pct)
    fast = identification.fit_structure(data.flow_lpm, u, structure)

    def library(residuals, x0, jacobian):
        return least_squares(residuals, x0, jac=jacobian, method='lm', x_scale='jac',
                             ftol=identification.FIT_TOLERANCE,
                             xtol=identification.FIT_TOLERANCE,
                             max_nfev=identification.MAX_EVALUATIONS).x
    monkeypatch.setattr(identification, '_levenberg_marquardt', library)
    monkeypatch.setattr(identification, '_fir', lambda b, x: lfilter(b, [1.0], x))
    slow = identification.fit_structure(data.flow_lpm, u, structure)
    for name in ('a', 'beta', 'c', 'cov', 'zi'):
        np.testing.assert_allclose(getattr(fast, name), getattr(slow, name), rtol=1e-9,
                                   atol=1e-12, err_msg=name)
    assert fast.sigma2 == pytest.approx(slow.sigma2, rel=1e-12)


def test_the_progress_counts_every_structure_fitted():
    grid = small_grid(nc=0)
    seen = []
    identify(open_loop(PLANT, 600), structures=grid, progress=lambda k, n: seen.append((k, n)))
    assert seen == [(k + 1, len(grid)) for k in range(len(grid))]


def test_a_write_that_fails_leaves_no_temporary_file(tmp_path):
    """The parameter file goes through <path>.tmp: a failure (here the path is a directory)
    removes it; a success leaves the file alone."""
    folder = tmp_path / 'params.yaml'
    folder.mkdir()
    with pytest.raises(OSError):
        write_atomically(str(folder), 'a: 1\n')
    assert sorted(p.name for p in tmp_path.iterdir()) == ['params.yaml']
    write_atomically(str(tmp_path / 'ok.yaml'), 'a: 1\n')
    assert sorted(p.name for p in tmp_path.iterdir()) == ['ok.yaml', 'params.yaml']
    assert (tmp_path / 'ok.yaml').read_text() == 'a: 1\n'


def test_a_file_the_node_would_refuse_is_not_written(tmp_path, capsys):
    """A record timed in ms under t_s gives sample_time_s 300, over the flow controller's
    spec (at most 60 s): before, exit 0 and the file written."""
    from sprayer_control.cli.commission import main as commission_main
    data = open_loop(PLANT, 600, noise_std=0.05)
    in_ms = ExperimentData(1000.0 * data.t_s, data.duty_pct, data.flow_lpm,
                           1000.0 * data.sample_time_s, 'ms')
    write_csv(tmp_path / 'ms.csv', in_ms)
    for main in (identify_main, commission_main):
        out = tmp_path / 'flow.yaml'
        assert main([str(tmp_path / 'ms.csv'), '--out', str(out), '--na-max', '2',
                     '--nb-max', '2', '--delay-max', '3']) == 2
        assert not out.exists()
        capsys.readouterr()
    from sprayer_control.cli.identify import check_node_parameters
    text = "/**/flow_controller:\n  ros__parameters:\n    sample_time_s: 300.0\n"
    with pytest.raises(ValueError, match='sample_time_s must be <= 60'):
        check_node_parameters(text, 'flow_controller')
    check_node_parameters(text.replace('300.0', '0.3'), 'flow_controller')


def test_an_output_error_structure_estimates_a_and_b_alone():
    """White noise on the flowmeter: y = B/A u + e is ARMAX with C = A. The output-error
    structure ties C to A: the estimate of the free ARMAX, with na + nb parameters, and the
    reported std the spread over 30 records."""
    s_oe = Structure(2, 2, 3, 2, output_error=True)
    assert s_oe.free_parameters == 4 and 'output-error' in s_oe.label()
    with pytest.raises(ValueError, match='C = A'):
        Structure(2, 2, 3, 1, output_error=True)
    data = open_loop(PLANT, 1500, noise_std=0.5, c=PLANT.a, seed=4)
    oe, armax = (identify(data, structures=[s]) for s in (s_oe, Structure(2, 2, 3, 2)))
    coef = [np.concatenate([i.model.a[1:], i.model.b[1:]]) for i in (oe, armax)]
    std = np.concatenate([oe.std_a[1:], oe.std_b[1:]])
    np.testing.assert_allclose(coef[0], coef[1], atol=0.1 * std.min())
    truth = np.concatenate([PLANT.a[1:], PLANT.numerator[3:]])
    assert np.all(np.abs(coef[0] - truth) < 3.0 * std)
    assert oe.c == pytest.approx(oe.model.a)
    fits = [identify(open_loop(PLANT, 900, noise_std=0.5, c=PLANT.a, seed=100 + k),
                     structures=[s_oe]) for k in range(30)]
    a1 = np.array([f.model.a[1] for f in fits])
    assert 0.6 < np.std(a1, ddof=1) / np.mean([f.std_a[1] for f in fits]) < 1.5
    assert identify(data, na_max=3, nb_max=2, delay_max=3,
                    output_error=True).structure == s_oe


#: A Box-Jenkins plant: y = 0.5 z^-2 / (1 - 0.8 z^-1) u + (1 + 0.5 z^-1) / (1 - 0.9 z^-1) e,
#: the noise's pole (0.9) not the plant's (0.8), which no ARMAX of the plant's order holds.
BJ_F, BJ_B, BJ_C, BJ_D = (1.0, -0.8), (0.0, 0.0, 0.5), (1.0, 0.5), (1.0, -0.9)


def _bj_record(seed, n=1500):
    u = 10.0 * prbs(n, 2)
    e = 0.5 * np.random.default_rng(seed).standard_normal(n)
    y = lfilter(BJ_B, BJ_F, u) + lfilter(BJ_C, BJ_D, e)
    return ExperimentData(TS * np.arange(n), u, y, TS, 'bj')


def test_a_box_jenkins_structure_separates_the_noise_from_the_plant():
    """The plant, C and D within 3 std of the truth and the residuals white, where the ARMAX
    of the plant's orders (C of order 1 over A) fails the residual tests; the reported std
    of a1 the spread over 10 records (1.07 measured)."""
    bj, armax = Structure(1, 1, 2, 1, nd=1), Structure(1, 1, 2, 1)
    a1, std = [], []
    for seed in range(10):
        ident = identify(_bj_record(seed), structures=[bj])
        a1.append(ident.model.a[1])
        std.append(ident.std_a[1])
        if seed == 0:
            assert ident.structure == bj and ident.whiteness.ok
            for value, sd, truth in ((ident.model.a[1], ident.std_a[1], BJ_F[1]),
                                     (ident.model.b[1], ident.std_b[1], BJ_B[2]),
                                     (ident.c[1], ident.std_c[1], BJ_C[1]),
                                     (ident.d[1], ident.std_d[1], BJ_D[1])):
                assert abs(value - truth) < 3 * sd, (value, sd, truth)
            assert not identify(_bj_record(seed), structures=[armax]).whiteness.ok
    assert 0.6 < np.std(a1) / np.mean(std) < 1.5


def test_box_jenkins_from_the_command_line(tmp_path, capsys):
    write_csv(tmp_path / 'bj.csv', _bj_record(0))
    out = tmp_path / 'flow.yaml'
    assert identify_main([str(tmp_path / 'bj.csv'), '--box-jenkins', '--na-max', '2',
                          '--nb-max', '2', '--delay-max', '2', '--quiet', '--out',
                          str(out)]) == 0
    text = capsys.readouterr().out
    assert 'identified BJ: na=1 nb=1 delay=1 nc=1 nd=1 box-jenkins' in text
    assert 'D = [1 ± 0, -0.899' in text        # the truth -0.9 (std 0.014)
    params = yaml.safe_load(out.read_text())['/**/flow_controller']['ros__parameters']
    assert len(params['model_a']) == 2 and params['model_delay'] == 1
