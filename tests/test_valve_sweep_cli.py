"""sprayer-valve-sweep end to end: the valve sweep on the simulated seed rig, the rate
controller's parameter file, and the standard pass on it against the pass on the circuit's
exact map; records that do not tell refused in one line."""

import csv
import dataclasses
import json
import re
from pathlib import Path

import pytest
import yaml

from doc_tables import one, pipe_table
from sprayer_control.cli import valve_sweep
from sprayer_control.flow.schedule import open_widths
from sprayer_sim.demos import field_pass
from sprayer_sim.demos.valve_sweep_demo import sweep_record, write_record
from sprayer_sim.plants.sprayer import load_sprayer

FIGURES = ('within_5_pct', 'within_10_pct', 'dose_cv_pct', 'volume_error_pct')


@pytest.fixture(scope='module')
def seed_rig_sweep(tmp_path_factory):
    spec = load_sprayer('seed_rig')
    path = tmp_path_factory.mktemp('sweep') / 'sweep.csv'
    write_record(path, sweep_record(spec, widths=open_widths(spec.layout.sections)))
    return spec, path


def run(argv, capsys):
    code = valve_sweep.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_the_commissioned_map_runs_the_pass_as_the_exact_one(seed_rig_sweep, tmp_path, capsys):
    spec, record = seed_rig_sweep
    out = tmp_path / 'valve.yaml'
    code, _, err = run([record, '--out', out, '--meter-lag-s', spec.meter_lag_s,
                        '--meter-delay-s', spec.meter_delay_s], capsys)
    assert code == 0, err
    params = yaml.safe_load(out.read_text())['/**/rate_controller']['ros__parameters']
    assert params['valve_map_open_nozzles'] == [float(n) for n in
                                                open_widths(spec.layout.sections)]
    # The plant: 7 s full travel, no dead zone (within the motor's 0.1 s lag and one 0.3 s
    # sample of the sweep times).
    assert params['valve_full_travel_s'] == pytest.approx(spec.valve_full_travel_s, rel=0.03)
    assert params['valve_dead_band_pct'] == pytest.approx(0.0, abs=0.5)
    figures = {}
    for name, extra in (('exact', []), ('sweep', ['--params', str(out)])):
        assert field_pass.main(['--json', '--seed', '0'] + extra) == 0
        figures[name] = json.loads(capsys.readouterr().out)
    # Seed 0 (docs/commissioning.md): 98.0 / 98.7 % within ±5 / ±10 % on the exact map,
    # 98.0 / 98.5 % on the swept one; the tolerance: 1 point, CV 0.3, volume 0.2.
    for key, tol in zip(FIGURES, (1.0, 1.0, 0.3, 0.2)):
        assert figures['sweep'][key] == pytest.approx(figures['exact'][key], abs=tol), key


def test_the_dead_band_of_the_drive_is_commissioned(tmp_path, capsys):
    spec = dataclasses.replace(load_sprayer('seed_rig'), valve_dead_zone_pct=5.0)
    record, out = tmp_path / 'sweep.csv', tmp_path / 'valve.yaml'
    write_record(record, sweep_record(spec))
    code, text, err = run([record, '--out', out], capsys)
    assert code == 0, err
    params = yaml.safe_load(out.read_text())['/**/rate_controller']['ros__parameters']
    assert params['valve_dead_band_pct'] == pytest.approx(5.0, abs=0.6)
    assert params['valve_map_open_nozzles'] == [float(spec.layout.nozzles)]
    assert 'dead band' in text


def rewrite(source, target, keep_row=None, drop_columns=(), change=None):
    with open(source, newline='') as f:
        rows = list(csv.reader(f))
    header = rows[0]
    keep = [i for i, h in enumerate(header) if h not in drop_columns]
    body = [r for r in rows[1:] if keep_row is None or keep_row(dict(zip(header, r)))]
    if change:
        body = [change(dict(zip(header, r))) for r in body]
        body = [[r[h] for h in header] for r in body]
    with open(target, 'w', newline='') as f:
        w = csv.writer(f)
        for r in [header] + body:
            w.writerow([r[i] for i in keep])
    return target


def first_width_only(row):
    return row['open_nozzles'] == '3'


def bad_records(tmp):
    def scaled_position(row):
        return dict(row, valve_position=repr(float(row['valve_position']) * 94.2))

    def no_closing(row):
        return dict(row, duty_pct='0.0' if row['duty_pct'] == '-100.0' else row['duty_pct'])

    def until(stop):
        # The record ends at the first row ``stop`` holds for (no gap in its time).
        ended = []

        def keep(row):
            ended.append(bool(ended and ended[-1]) or stop(row))
            return first_width_only(row) and not ended[-1]
        return keep

    return {
        # The record ends before the 20 % sweep.
        'two sweeps': lambda s: rewrite(s, tmp / 'one.csv', until(
            lambda r: r['duty_pct'] == '20.0')),
        'open_nozzles column': lambda s: rewrite(s, tmp / 'n.csv', first_width_only,
                                                 ('open_nozzles',)),
        'closed stop': lambda s: rewrite(s, tmp / 'c.csv', first_width_only, change=no_closing),
        # The 20 % sweep stopped after a third of the travel: never at the open stop.
        'open stop': lambda s: rewrite(s, tmp / 'o.csv', until(
            lambda r: r['duty_pct'] == '20.0' and float(r['valve_position']) > 0.3)),
        'valve_position': lambda s: rewrite(s, tmp / 'p.csv', first_width_only,
                                            change=scaled_position),
    }


@pytest.mark.parametrize('what', ['two sweeps', 'open_nozzles column', 'closed stop',
                                  'open stop', 'valve_position'])
def test_a_sweep_that_does_not_tell_is_refused_in_one_line(seed_rig_sweep, tmp_path, capsys,
                                                           what):
    _, record = seed_rig_sweep
    bad = bad_records(tmp_path)[what](record)
    out = tmp_path / 'valve.yaml'
    code, _, err = run([bad, '--out', out], capsys)
    assert code == 2
    assert err.startswith('sprayer-valve-sweep: error: ') and err.count('\n') == 1
    assert what in err
    assert not out.exists()


def test_the_width_without_its_column_is_given_on_the_command_line(seed_rig_sweep, tmp_path,
                                                                   capsys):
    _, record = seed_rig_sweep
    bad = rewrite(record, tmp_path / 'n.csv', first_width_only, ('open_nozzles',))
    code, text, err = run([bad, '--open-nozzles', 3], capsys)
    assert code == 0, err
    assert text.startswith('3 nozzles open')


def test_a_file_the_rate_controller_refuses_is_not_written():
    text = valve_sweep.parameter_file(
        valve_sweep.ValveMap((0.0, 1.0), (14,), (0.0, 10.0)), 7.0, 60.0, 'rate_controller', 'x')
    with pytest.raises(ValueError, match='valve_dead_band_pct'):
        valve_sweep.check_rate_parameters(text, 'rate_controller')


def test_the_pages_sentences_hold_on_its_table():
    text = (Path(__file__).parents[1] / 'docs' / 'commissioning.md').read_text()
    rows = pipe_table(text, 'the swept one; `dead band`')

    def row(zone, map_, band, position):
        return one(rows, **{'plant dead zone': zone, 'map': map_, 'dead band': band,
                            'position': position})
    for position in ('sensor', 'estimate'):
        exact, swept = row(0.0, 'exact', 0.0, position), row(0.0, 'swept', 0.0, position)
        for band in ('±5 %', '±10 %'):
            assert abs(exact[band] - swept[band]) <= 0.1 + 1e-9
    clean, lost = row(0.0, 'exact', 0.0, 'estimate'), row(5.0, 'exact', 0.0, 'estimate')
    said = re.search(r'does not compensate costs ([\d.]+) points on ±5 %', ' '.join(text.split()))
    assert said and float(said[1]) == round(clean['±5 %'] - lost['±5 %'], 1) > 0.0
    for band in (5.0, 4.94):
        assert row(5.0, 'exact' if band == 5.0 else 'swept', band, 'estimate')['±5 %'] >= \
            clean['±5 %']
    clean, lost = row(0.0, 'exact', 0.0, 'sensor'), row(5.0, 'exact', 0.0, 'sensor')
    swept = row(5.0, 'swept', 4.94, 'sensor')
    said = re.search(r'points on ±5 % with the position estimated .*? and ([\d.]+) with '
                     r'the sensor', ' '.join(text.split()))
    assert said and float(said[1]) == round(clean['±5 %'] - lost['±5 %'], 1) <= 0.1 + 1e-9
    for band in ('±5 %', '±10 %'):
        assert abs(swept[band] - clean[band]) <= 0.1 + 1e-9
