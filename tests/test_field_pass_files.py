"""Users' own passes and designs in ``sprayer-field-pass``: ``--pass FILE`` (a YAML pass) and
``--params FILE`` (a commissioned flow_controller design), round trips against the built-in
pass and design, and bad files (exit 2, one line naming what is wrong)."""

import contextlib
import io
import json

import pytest
import yaml

from sprayer_sim.demos import field_pass as cli
from sprayer_sim.loops.rate_loop import make_supervisor, pass_setup, sprayer_config
from sprayer_sim.plants.sprayer import load_sprayer
from sprayer_sim.scenarios.field_pass import load_pass, write_pass

#: The keys sprayer-commission writes (sprayer_control/cli/commission.py parameter_file).
DESIGN_KEYS = ('sample_time_s', 'model_a', 'model_b', 'model_delay', 'n1', 'n2', 'nu',
               'lambda', 'delta', 't_filter')


def run_json(capsys, *args):
    assert cli.main(['--sprayer', 'seed_rig', '--controller', 'gpc', '--json', *args]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.fixture(scope='module')
def standard_figures():
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert cli.main(['--sprayer', 'seed_rig', '--controller', 'gpc', '--json']) == 0
    return json.loads(buf.getvalue())


def test_the_standard_pass_as_a_file_gives_the_same_figures(tmp_path, capsys,
                                                            standard_figures):
    _, fp, _ = pass_setup('seed_rig')
    path = tmp_path / 'standard.yaml'
    write_pass(fp, path)
    assert load_pass(path, 4).to_dict() == fp.to_dict()
    assert run_json(capsys, '--pass', str(path)) == standard_figures


def test_a_hand_written_pass_runs(tmp_path, capsys):
    # The format as a user writes it: integers, 0/1 states, a zone and a turn; events
    # default to each section entry and each change of speed.
    path = tmp_path / 'mine.yaml'
    path.write_text('rate_lha: 180\n'
                    'speed_knots: [[0, 0], [3, 9], [40, 9]]\n'
                    'sections: [[2, [1, 1, 1, 1]], [30, [1, 1, 0, 0]]]\n'
                    'zones: [[40, -20, 60, 20, 120]]\n'
                    'turns: [[32, 36, 20]]\n')
    fp = load_pass(path, 4)
    assert fp.rate_lha == 180.0 and fp.initial_states == (False,) * 4
    assert [(e.t_s, e.kind) for e in fp.events] == [(0.0, 'speed'), (2.0, 'sections'),
                                                    (30.0, 'sections')]
    out = run_json(capsys, '--pass', str(path))
    assert 0.0 < out['within_10_pct'] <= out['ideal_within_10_pct'] <= 100.0
    assert [r['t_s'] for r in out['recovery']] == [0.0, 2.0, 30.0]


GOOD = ('rate_lha: 200\nspeed_knots: [[0, 0], [3, 8], [20, 8]]\n'
        'sections: [[3, [1, 1, 1, 1]]]\n')


@pytest.mark.parametrize('text, reason', [
    ('rate_lha: [200\n', 'not valid YAML'),
    ('- 1\n- 2\n', 'holds a mapping'),
    (GOOD + 'speed: 3\n', "unknown key(s) ['speed']"),
    ('speed_knots: [[0, 0], [3, 8]]\nsections: []\n', "missing key(s) ['rate_lha']"),
    (GOOD.replace('rate_lha: 200', 'rate_lha: -5'), 'rate_lha must be > 0'),
    (GOOD.replace('[3, 8], [20, 8]', '[20, 8], [3, 8]'), 'speed_knots[2]: time 3 s is before'),
    (GOOD.replace('[[0, 0], ', '[[1, 0], '), 'speed_knots[0] must be at t = 0 s'),
    (GOOD.replace('[3, 8], [20, 8]]', '[3, fast]]'), 'speed_knots[1] speed must be a finite'),
    (GOOD.replace('[1, 1, 1, 1]', '[1, 1, 1]'), 'sections[0]: one state per section of the '
     'sprayer (4)'),
    (GOOD.replace('[1, 1, 1, 1]', '[1, 2, 1, 1]'), 'sections[0]: states must be 0 or 1'),
    (GOOD + 'zones: [[10, 5, 0, 9, 150]]\n', 'zones[0]: need x0 < x1 and y0 < y1'),
    (GOOD + 'zones: [[0, 0, 9, 9]]\n', 'zones[0] must be [x0_m, y0_m, x1_m, y1_m, rate_lha]'),
    (GOOD + 'turns: [[5, 4, 10]]\n', 'turns[0]: t_start_s must be before t_end_s'),
    (GOOD + 'turns: [[5, 9, 0]]\n', 'turns[0]: radius_m must not be 0'),
    (GOOD + 'events: [[3, bump, x]]\n', 'events[0]: kind must be one of'),
])
def test_a_bad_pass_file_is_one_line_naming_what_is_wrong(tmp_path, capsys, text, reason):
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    assert cli.main(['--sprayer', 'seed_rig', '--pass', str(path), '--json']) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and str(path) in err and reason in err, err


def test_a_missing_pass_file_is_exit_2(tmp_path, capsys):
    assert cli.main(['--pass', str(tmp_path / 'none.yaml')]) == 2
    assert 'no such file' in capsys.readouterr().err


def commissioned_file(path, **changes):
    """The pass's own design written as sprayer-commission writes a design."""
    config = make_supervisor(sprayer_config(load_sprayer('seed_rig')), 'gpc').config
    params = {k: config[k] for k in DESIGN_KEYS}
    params = {k: list(v) if isinstance(v, tuple) else v for k, v in params.items()}
    params.update(changes)
    path.write_text('# flow_controller commissioned by sprayer-commission\n' + yaml.safe_dump(
        {'/**/flow_controller': {'ros__parameters': params}}, default_flow_style=None,
        sort_keys=False))
    return path


def test_a_commissioned_design_runs_and_its_own_design_round_trips(tmp_path, capsys,
                                                                   standard_figures):
    same = commissioned_file(tmp_path / 'same.yaml')
    assert run_json(capsys, '--params', str(same)) == standard_figures
    # Another design is the one that runs (with the feedforward carrying the valve, λ moves
    # the GPC's correction only: the figures differ in the third decimal).
    other = commissioned_file(tmp_path / 'other.yaml', **{'lambda': 5.0})
    assert run_json(capsys, '--params', str(other)) != standard_figures


@pytest.mark.parametrize('text, reason', [
    ('/**/flow_controller:\n  ros__parameters:\n    lamda: 2.0\n',
     "unknown parameter(s) ['lamda']"),
    ('/**/flow_controller:\n  ros__parameters:\n    n2: [1\n', 'not valid YAML'),
    ('flow_controller: {}\n', 'no "<node>: ros__parameters'),
    ('/**/flow_controller:\n  ros__parameters:\n    sample_time_s: 0.2\n',
     'the design is sampled at 0.2 s, the sprayer at 0.3 s'),
    ('/**/flow_controller:\n  ros__parameters:\n    nu: -1\n', 'nu must be >='),
])
def test_a_bad_parameter_file_is_exit_2(tmp_path, capsys, text, reason):
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    assert cli.main(['--sprayer', 'seed_rig', '--params', str(path), '--json']) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and reason in err, err


def test_the_valve_characteristic_option_runs_the_other_ports(capsys):
    out = {}
    for ports in ('linear', 'equal_percentage'):
        assert cli.main(['--sprayer', 'seed_rig', '--controller', 'ideal', '--json',
                         '--valve-characteristic', ports]) == 0
        out[ports] = json.loads(capsys.readouterr().out)
    # Another valve, another dose: the equal-percentage ports are another static map.
    assert out['linear']['dose_error_m2'] != out['equal_percentage']['dose_error_m2']
    with pytest.raises(SystemExit):
        cli.main(['--sprayer', 'seed_rig', '--valve-characteristic', 'quadratic'])


def test_the_table_of_a_pass_file_has_every_controller_the_ideal_and_the_gaps(tmp_path,
                                                                              capsys):
    path = tmp_path / 'short.yaml'
    path.write_text(GOOD)
    assert cli.main(['--sprayer', 'seed_rig', '--pass', str(path), '--table',
                     '--seeds', '0', '1']) == 0
    out = capsys.readouterr().out
    rows = {line.split()[1]: line.split() for line in out.splitlines()
            if line.startswith('seed_rig ')}
    assert set(rows) == {'gpc_preview', 'gpc', 'baseline_pi', 'ideal', 'ideal_preview'}
    # gap = the ideal with the same knowledge minus the controller, on ±10 %
    for c, peer in (('gpc_preview', 'ideal_preview'), ('gpc', 'ideal'),
                    ('baseline_pi', 'ideal')):
        assert float(rows[c][11]) == pytest.approx(float(rows[peer][3]) - float(rows[c][3]),
                                                   abs=0.11)
    assert rows['ideal'][11] == '-' and 'Mean over seeds 0, 1' in out
