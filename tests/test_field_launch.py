"""bench/field_launch.py, the runs of field_sim.launch.py behind docs/launch.md's table: the
figures it takes from a watched run and the row it prints (the launches themselves need
launch_ros, which CI does not have)."""

import math
import re

import pytest
import shapely

import msg_defs
from bench import field_launch


def _summary():
    """A watched run as the watcher writes it: the last statuses, three held windows (two
    of them in the first 14.1 s), the counters in m^3 and m^2."""
    clock = msg_defs.SIM_CLOCK_DIAGNOSTIC.status_name('/left/sim_clock')
    sections = msg_defs.SECTION_CONTROLLER_DIAGNOSTIC.status_name('/left/section_controller')
    return {
        'clock_last_s': 82.8, 'wall_s': 101.25, 'state_in_order': True,
        'last_status': {
            clock: {'level': 0, 'message': 'done', 'values': {
                'ticks': '276', 'missed': '1', 'real_time_factor_achieved': '1.18124'}},
            sections: {'level': 0, 'message': 'automatic', 'values': {
                'overlap_pct': '2.44565', 'skip_pct': '1.06431', 'held_steps': '0'}}},
        'counters': dict(zip(msg_defs.COUNTER_JOINTS, (math.nan, 0.0234404, 1189.75, math.nan))),
        'held': [[0.5, 1], [14.0, 2], [40.2, 1]]}


def test_the_figures_of_a_watched_run():
    f = field_launch.run_figures(_summary())
    assert (f['sim_s'], f['wall_s'], f['ticks'], f['missed']) == (82.8, 101.25, 276, 1)
    assert f['rtf'] == 1.18124 and (f['overlap_pct'], f['skip_pct']) == (2.44565, 1.06431)
    assert f['volume_l'] == pytest.approx(23.4404) and f['area_ha'] == pytest.approx(0.118975)
    assert (f['held'], f['held_early'], f['in_order']) == (4, 3, True)


def test_a_row_gives_each_figure_as_the_range_over_the_runs():
    a = field_launch.run_figures(_summary())
    b = dict(a, wall_s=116.42, missed=0, skip_pct=0.883152, held=2, held_early=1)
    row = field_launch.table_row(['namespace:=left'], [a, b])
    cells = [c.strip() for c in row.split('|')[1:-1]]
    assert cells[0] == '`namespace:=left` (2 runs)'
    assert cells[1].startswith('82.8 s, 101.2 .. 116.4 s (start-up included)')
    assert '1.18' in cells[1] and '..' not in cells[1].split('factor')[1]
    assert cells[2] == ('276 ticks, 0 .. 1 missed; overlap 2.446 %, skip 0.883 .. 1.064 %; '
                        'last counters 23.44 l, 0.1190 ha; held steps 4 (3 in the first '
                        '14.1 s), 2 (1 in the first 14.1 s)')
    line = field_launch.checks([dict(a, launch_rc=0, clean=5, tracebacks=0, load=9.04),
                                dict(b, launch_rc=0, clean=5, tracebacks=0, load=14.2)])
    assert line == ('exit codes [0, 0], nodes finished cleanly [5, 5], tracebacks 0, '
                    'sections/state in stamp order in 2 of 2, load average 9.0 .. 14.2')


def test_the_small_field_is_the_52_by_24_m_field_with_a_slanted_edge():
    """40 m x 24 m and a triangle of 12 m x 24 m: 960 + 144 m^2."""
    field = shapely.geometry.shape(field_launch.SMALL_FIELD)
    assert field.is_valid and field.bounds == (0.0, 0.0, 52.0, 24.0)
    assert field.area == pytest.approx(960.0 + 144.0)
    assert set(field_launch.ROWS) == {'small', 'small_rtf4', 'demo'}


def _numbers(text):
    return [float(x) for x in re.findall(r'\d+(?:\.\d+)?', text)]


def test_the_launch_pages_comparisons_hold_against_its_tables(repo):
    """docs/launch.md: the demo field's launched runs (the table's field_24m row) came
    within the overlap, skip and volume the sentence says of the in-process graph's figures
    it quotes (of the same state of the graph), and ran the number of times slower it says
    than that wall time."""
    text = (repo / 'docs' / 'launch.md').read_text()
    row = next(line for line in text.splitlines()
               if line.startswith('| `sprayer:=field_24m namespace:=left`'))
    cells = row.split('|')
    overlap, skip, volume = (_numbers(re.search(pattern, cells[3]).group(1)) for pattern in (
        r'overlap ([\d. ]+)%', r'skip ([\d. ]+)%', r'counters ([\d. ]+) l'))
    walls = _numbers(re.search(r'889\.2 s, ([\d. ]+) s', cells[2]).group(1))

    ref_overlap, ref_skip, ref_volume, ref_wall = (float(x) for x in re.search(
        r'the graph in one process gave overlap ([\d.]+) %, skip ([\d.]+) %, ([\d.]+) l '
        r'counted in ([\d.]+) s of wall time', ' '.join(text.split())).groups())
    within = re.search(r'came within ([\d.]+) points of overlap, ([\d.]+)\s+of skip and '
                       r'([\d.]+) l of the same graph in one process',
                       ' '.join(text.split()))
    d_overlap, d_skip, d_volume = (float(x) for x in within.groups())
    assert max(abs(v - ref_overlap) for v in overlap) <= d_overlap
    assert max(abs(v - ref_skip) for v in skip) <= d_skip
    assert max(abs(v - ref_volume) for v in volume) <= d_volume
    slower = re.search(r'ran the demo field (\d+) to (\d+) times slower', ' '.join(text.split()))
    lo, hi = (int(x) for x in slower.groups())
    assert (round(min(walls) / ref_wall), round(max(walls) / ref_wall)) == (lo, hi)


def test_the_launch_benchs_domains_meet_neither_the_graph_benchs_nor_the_tests():
    # The tests pick 1-101 and 150-199 (pick_domain_id's default and test_node_processes');
    # both benches stay in 215-232, the ids whose ports Linux keeps out of its ephemeral
    # range, each in a range of its own, so two benches and a test suite can run at once.
    from bench import graph_bench
    launch, graph = set(field_launch.DOMAINS), set(graph_bench.DOMAINS)
    tests = set(range(1, 102)) | set(range(150, 200))
    assert not launch & graph
    assert not (launch | graph) & tests
    assert launch | graph <= set(range(215, 233))
    env_domain = int(graph_bench._env()['ROS_DOMAIN_ID'])
    assert env_domain in graph
