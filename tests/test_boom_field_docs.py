"""The sentences of the boom-field pages that compare controllers, each checked against the
table it cites (tests/doc_tables.py reads the tables)."""

import math

import pytest

from doc_tables import command_table, fenced_blocks, one, pipe_table, rows_where

TABLE = ('terrain', 'kmh', 'controller', 'run_s', 'rmsd', 'near', 'f10', 'f25', 'min',
         'contacts', 'contact_s', 'heave', 'tilt', 'bend', 'dose_cv', 'min_tyre')


@pytest.fixture(scope='module')
def runs(repo):
    return (repo / 'docs' / 'boom-field-runs.md').read_text()


@pytest.fixture(scope='module')
def table(runs):
    return command_table(runs, 'sprayer-boom-field --table', TABLE)


def test_random_field_full_as_per_wing(runs, table):
    """'RMSD 0.022/0.025/0.028 m at 8/15/26 km/h, as per_wing's to the millimetre ...,
    every nozzle within ±10 cm all the time'."""
    assert 'RMSD\n0.022/0.025/0.028 m at 8/15/26 km/h, as `per_wing`\'s to the millimetre' in runs
    for v, rmsd in zip((8, 15, 26), (0.022, 0.025, 0.028)):
        full = one(table, terrain='random', kmh=v, controller='full')
        wing = one(table, terrain='random', kmh=v, controller='per_wing')
        assert full['rmsd'] == rmsd and abs(full['rmsd'] - wing['rmsd']) < 1e-3
        assert full['f10'] == wing['f10'] == 1.0


def test_seeds_within_0_2_mm_and_not_below(runs, repo):
    """'The full controller is within 0.2 mm of per_wing everywhere, not below it' (seeds 1
    and 2), and boom-field-controller.md's 'within 0.2 mm RMSD on seeds 0-2' (seed 0 from
    the printed table, to its 1 mm rounding)."""
    assert 'The full controller is within 0.2 mm of `per_wing` everywhere, not below it' in runs
    rows = pipe_table(runs, 'field_table(seed=s')
    assert {r['seed'] for r in rows} == {1.0, 2.0} and len(rows) == 6
    for r in rows:
        assert abs(r['full'] - r['per_wing']) <= 0.0002 + 1e-9
        assert r['full'] >= r['per_wing']
    controller = (repo / 'docs' / 'boom-field-controller.md').read_text()
    assert 'within 0.2 mm RMSD on\n  seeds 0-2 at 8/15/26 km/h' in controller


def test_ridge_sentences(runs, table):
    """8 and 15 km/h: neither controlled boom touches, the figures quoted; passive_roll
    touches for 2.7 s at 8 km/h (-0.33 m), reaches 0.022 m at 15 km/h; 26 km/h: full is
    the only one without a contact."""
    assert '8 and 15 km/h: neither controlled boom touches' in runs
    r = {(row['kmh'], row['controller']): row for row in rows_where(table, terrain='ridge')}
    for v in (8, 15):
        assert r[v, 'full']['contacts'] == r[v, 'per_wing']['contacts'] == 0
    assert (r[8, 'full']['min'], r[15, 'full']['min']) == (0.083, 0.091)
    assert (r[8, 'per_wing']['min'], r[15, 'per_wing']['min']) == (0.029, 0.094)
    assert (r[8, 'full']['rmsd'], r[8, 'per_wing']['rmsd']) == (0.228, 0.237)
    assert (r[15, 'full']['rmsd'], r[15, 'per_wing']['rmsd']) == (0.225, 0.231)
    assert r[8, 'passive_roll']['contacts'] > 0 and r[8, 'passive_roll']['contact_s'] == 2.74
    assert r[8, 'passive_roll']['min'] == -0.327
    assert r[15, 'passive_roll']['contacts'] == 0 and r[15, 'passive_roll']['min'] == 0.022
    assert '26 km/h: `full` is the only one without a contact' in runs
    assert [name for name in ('full', 'per_wing', 'passive_roll')
            if r[26, name]['contacts'] == 0] == ['full']
    # 'the three RMSDs are within 1 cm'
    rmsd = [r[26, name]['rmsd'] for name in ('full', 'per_wing', 'passive_roll')]
    assert max(rmsd) - min(rmsd) <= 0.01


def test_limits_halved_and_doubled_sentences(runs):
    """The bullets under the ridge's RMSD / lowest nozzle / contacts table."""
    rows = pipe_table(runs, 'nozzle [m] / ground contacts')
    t = {(r['km/h'], r['flows']): r for r in rows}
    names = ('full', 'per_wing', 'passive_roll')
    # Halved: both controlled booms touch at 8 km/h, deeper than the passive boom; full
    # has the lower RMSD there; at 26 km/h all three touch.
    half8 = t[8.0, 0.5]
    assert half8['full'][2] > 0 and half8['per_wing'][2] > 0
    assert half8['full'][1] < half8['passive_roll'][1] and \
        half8['per_wing'][1] < half8['passive_roll'][1]
    assert half8['full'][0] < half8['per_wing'][0]
    assert all(t[26.0, 0.5][n][2] > 0 for n in names)
    # Doubled: per_wing touches at 8 and 26 km/h, full nowhere; full has the lower RMSD of
    # the two at every speed, but at 26 km/h passive_roll's is lower still.
    assert [v for v in (8.0, 15.0, 26.0) if t[v, 2.0]['per_wing'][2] > 0] == [8.0, 26.0]
    assert all(t[v, 2.0]['full'][2] == 0 for v in (8.0, 15.0, 26.0))
    assert all(t[v, 2.0]['full'][0] < t[v, 2.0]['per_wing'][0] for v in (8.0, 15.0, 26.0))
    assert t[26.0, 2.0]['passive_roll'][0] < t[26.0, 2.0]['full'][0]
    # full is the only one never touching at x 1 and x 2; at x 0.5 no controller keeps off
    # the ground at 8 and 26 km/h.
    never = [n for n in names if all(t[v, f][n][2] == 0 for v in (8.0, 15.0, 26.0)
                                     for f in (1.0, 2.0))]
    assert never == ['full']
    assert all(t[v, 0.5][n][2] > 0 for v in (8.0, 26.0) for n in names)


COURSES = ('terrain', 'kmh', 'controller', 'runs', 'rmsd', 'rmsd_spread', 'tip', 'tip_spread',
           'f10', 'f10_spread', 'lowest', 'contact_runs', 'min_tyre')
COURSES_COMMAND = 'sprayer-boom-field --table --terrains undulating,terraces,side_slope ' \
    '--runs 3 --target-m 0.7'
VARIANTS = {('three', 'heights'): '', ('three', 'imu'): ' --roll-sensing imu',
            ('five', 'heights'): ' --sensors five',
            ('five', 'imu'): ' --sensors five --roll-sensing imu'}


@pytest.fixture(scope='module')
def courses(repo):
    text = (repo / 'docs' / 'boom-field-courses.md').read_text()
    tables = {k: command_table(text, COURSES_COMMAND + opt, COURSES)
              for k, opt in VARIANTS.items()}
    return text, tables


def rmsd(tables, variant, terrain, v, name):
    return one(tables[variant], terrain=terrain, kmh=v, controller=name)['rmsd']


def test_courses_goal_table_is_the_tables_and_its_reading(courses):
    """The goal table is computed from the four printed tables; 'met with five sensors at
    both speeds' (23 % and 17 %; 77 % and 75 % below passive_roll; with the IMUs 16 % and
    13 %, short at 26 km/h), three sensors 4-9 % above per_wing, every variant 40 % below
    passive_roll, no contact in any row."""
    text, tables = courses
    goal = pipe_table(text, 'controllers are 0 in every row')
    assert len(goal) == 8
    met = []
    for g in goal:
        variant, v = (g['sensors'], g['roll sensing']), g['km/h']
        full, wing, passive = (rmsd(tables, variant, 'undulating', v, n)
                               for n in ('full', 'per_wing', 'passive_roll'))
        assert (g['full RMSD m'], g['per_wing RMSD m'], g['passive_roll RMSD m']) == \
            (full, wing, passive)
        assert g['full below per_wing %'] == round(100 * (1 - full / wing))
        assert g['full below passive_roll %'] == round(100 * (1 - full / passive))
        assert g['full below passive_roll %'] >= 40
        if full <= 0.85 * wing:          # the goal's 15 %, unrounded
            met.append((variant, v))
        if variant == ('three', 'heights'):          # at per_wing
            assert g['full below per_wing %'] == 0 and abs(full - wing) <= 1e-4 + 1e-9
        elif variant[0] == 'three':                     # the IMUs' roll above it
            assert -4 <= g['full below per_wing %'] <= -3
    assert met == [(('five', 'heights'), 15.0), (('five', 'heights'), 26.0),
                   (('five', 'imu'), 15.0)]
    pct = {(g['roll sensing'], g['km/h']): (g['full below per_wing %'],
                                            g['full below passive_roll %'])
           for g in goal if g['sensors'] == 'five'}
    assert pct == {('heights', 15.0): (23, 77), ('heights', 26.0): (17, 75),
                   ('imu', 15.0): (16, 75), ('imu', 26.0): (13, 74)}
    assert all(r['contact_runs'] == 0 for t in tables.values() for r in t)
    assert '**The goal is met with five sensors at both speeds**' in text
    assert "23 % and 17 % below\n  `per_wing`" in text and "IMUs' roll 16 % and 13 %" in text
    # 'The wings at 0.6 in place of the field PSO's 1.25 ... cost 0.8 and 0.1 mm here'
    for v, cost in ((15.0, 0.0008), (26.0, 0.0001)):
        pso = one(variants(text), terrain='undulating', kmh=v)['field_pso']
        assert rmsd(tables, ('five', 'heights'), 'undulating', v, 'full') - pso == \
            pytest.approx(cost, abs=1e-9)
    assert 'cost 0.8 and 0.1 mm here\n  (0.0236 and 0.0262 m against the PSO\'s 0.0228 and ' \
        '0.0261 m' in text
    # 'Before the width fit and the field tuning (...) it was 20 % and 11 %'
    before = [round(100 * (1 - one(variants(text), terrain='undulating', kmh=v)['before'] /
                           rmsd(tables, ('five', 'heights'), 'undulating', v, 'per_wing')))
              for v in (15.0, 26.0)]
    assert before == [20, 11] and 'below) it was 20 % and 11 %' in text


def test_courses_reading_sentences(courses):
    text, t = courses
    # the IMU roll on the side slope
    for v, (imu, heights) in {8.0: (0.0065, 0.0120), 15.0: (0.0092, 0.0122),
                              26.0: (0.0144, 0.0139)}.items():
        assert rmsd(t, ('three', 'imu'), 'side_slope', v, 'full') == imu
        assert rmsd(t, ('three', 'heights'), 'side_slope', v, 'full') == heights
    # 'on the undulating course it changes full's RMSD by at most 3 mm either way; with
    # five sensors the IMUs raise it by 0.9-2.0 mm'
    for v in (8.0, 15.0, 26.0):
        assert abs(rmsd(t, ('three', 'imu'), 'undulating', v, 'full') -
                   rmsd(t, ('three', 'heights'), 'undulating', v, 'full')) <= 0.003 + 1e-9
        d = rmsd(t, ('five', 'imu'), 'undulating', v, 'full') - \
            rmsd(t, ('five', 'heights'), 'undulating', v, 'full')
        assert 0.0009 - 1e-9 <= d <= 0.0020 + 1e-9
    # the terraces: five sensors below per_wing, three within 0.1 mm of it
    for v, (five, wing) in {8.0: (0.0354, 0.0428), 15.0: (0.0353, 0.0414),
                            26.0: (0.0540, 0.0548)}.items():
        assert rmsd(t, ('five', 'heights'), 'terraces', v, 'full') == five
        assert rmsd(t, ('five', 'heights'), 'terraces', v, 'per_wing') == wing
        d = rmsd(t, ('three', 'heights'), 'terraces', v, 'full') - \
            rmsd(t, ('three', 'heights'), 'terraces', v, 'per_wing')
        assert abs(d) <= 0.0001 + 1e-9
    # 'with the field PSO's 1.25 (its column below) they were 0.0347, 0.0348 and 0.0414 m'
    pso = [r['field_pso'] for r in variants(text) if r['terrain'] == 'terraces']
    assert pso == [0.0347, 0.0348, 0.0414]
    assert all(p < rmsd(t, ('five', 'heights'), 'terraces', v, 'full')
               for p, v in zip(pso, (8.0, 15.0, 26.0)))
    assert 'they were 0.0347, 0.0348 and 0.0414 m' in text
    # passive_roll the worst everywhere, by a factor 1.9 to 10
    for table in t.values():
        for r in rows_where(table, controller='passive_roll'):
            others = [one(table, terrain=r['terrain'], kmh=r['kmh'], controller=n)['rmsd']
                      for n in ('full', 'per_wing')]
            assert 1.9 * max(others) <= r['rmsd'] <= 10.0 * min(others)


VARIANT_COLUMNS = ('terrain', 'kmh', 'before', 'hand_width', 'field_pso')


def variants(text):
    """The five-sensor variants' table: the printed rows after the snippet's 'PY'."""
    for lines in fenced_blocks(text):
        if lines and 'FIVE_FIELD_TUNED' in '\n'.join(lines) and 'variants' in '\n'.join(lines):
            body = lines[lines.index('PY', 1) + 2:]
            return [dict(zip(VARIANT_COLUMNS, (f if i == 0 else float(f)
                                               for i, f in enumerate(line.split()))))
                    for line in body]
    raise LookupError('no variants block')


def test_courses_tuned_sentences(courses):
    """The field PSO's column (its wings at 1.25, not --sensors five's 0.6): below the
    hand-set gains with the width fit but on the terraces at 26 km/h, below the fit at the
    sensors but on the terraces at 8 and 15 km/h; --sensors five's tips against
    per_wing's (the figures quoted); the coupled PSO's table: worse than the hand-set at
    both speeds, at 26 km/h worse than per_wing, --sensors five's below both; five sensors
    better than three on the undulating course and the terraces."""
    text, t = courses
    rows = variants(text)
    assert len(rows) == 9
    for r in rows:
        where = (r['terrain'], r['kmh'])
        if where == ('terraces', 26.0):
            assert r['field_pso'] - r['hand_width'] == pytest.approx(0.0002, abs=1e-9)
        else:
            assert r['field_pso'] < r['hand_width']
        if where in (('terraces', 8.0), ('terraces', 15.0)):
            assert r['field_pso'] > r['before'] and r['hand_width'] > r['before']
        elif r['terrain'] == 'side_slope':
            assert r['field_pso'] < r['before']
            assert abs(r['hand_width'] - r['before']) <= 0.0001 + 1e-9
        else:
            assert r['field_pso'] < r['before'] and r['hand_width'] < r['before']
    assert [(r['field_pso'], r['before']) for r in rows if r['terrain'] == 'terraces'][:2] \
        == [(0.0347, 0.0317), (0.0348, 0.0335)]
    tips = {(n, v): one(t['five', 'heights'], terrain='undulating', kmh=v, controller=n)['tip']
            for n in ('full', 'per_wing') for v in (8.0, 15.0, 26.0)}
    assert tips == {('full', 8.0): 0.0219, ('full', 15.0): 0.0288, ('full', 26.0): 0.0385,
                    ('per_wing', 8.0): 0.0219, ('per_wing', 15.0): 0.0325,
                    ('per_wing', 26.0): 0.0362}
    assert 'are `per_wing`\'s at 8 km/h (0.0219 m), below them at 15 km/h (0.0288 against ' \
        '0.0325 m) and\nabove at 26 km/h (0.0385 against 0.0362 m)' in text
    table = pipe_table(text, 'with that tuning in place of')
    assert 'The coupled PSO\'s tuning is worse on the field than the hand-set gains' in text
    for r in table:
        assert r['five, PSO (ITSE)'] > r['five, hand-set, fit at the sensors']
        assert r['five, hand-set, fit at the sensors'] == one(
            rows, terrain='undulating', kmh=r['km/h'])['before']
        assert r['five, --sensors five'] == rmsd(t, ('five', 'heights'), 'undulating',
                                                 r['km/h'], 'full')
        assert r['per_wing'] == rmsd(t, ('five', 'heights'), 'undulating', r['km/h'],
                                     'per_wing')
        assert (r['five, PSO (ITSE)'] > r['per_wing']) == (r['km/h'] == 26.0)
        assert r['five, --sensors five'] < min(r['five, PSO (ITSE)'],
                                               r['five, hand-set, fit at the sensors'])
    for terrain in ('undulating', 'terraces'):
        for v in (8.0, 15.0, 26.0):
            assert rmsd(t, ('five', 'heights'), terrain, v, 'full') < \
                rmsd(t, ('three', 'heights'), terrain, v, 'full')


def test_courses_five_sensor_settings_sentences(courses):
    """The printed settings sweep: a faster roll worse, a slower better, the hand-set row
    better still, the width fit's best; its last row FIVE_HAND_SET's (the tips' share and
    the lift's filter: 1.4 and 1.0 mm worse than the width fit alone, its tips better), and
    its figures the variants table's; 'the goal's 15 % would need 0.0269 m'; the floors
    quoted."""
    import ast
    import re
    from sprayer_sim.loops.boom_field import FIVE_HAND_SET
    text, t = courses
    rows = [(ast.literal_eval(m[1]), float(m[2]), float(m[3]), float(m[4])) for m in
            re.finditer(r'^    (\{[^\n]*\}) (15|26)\.0 ([\d.]+) ([\d.]+)$', text, re.M)]
    assert len(rows) == 12
    by = {(tuple(sorted(c.items())), v): (r, tip) for c, v, r, tip in rows}
    cfgs = list(dict.fromkeys(tuple(sorted(c.items())) for c, _, _, _ in rows))
    assert dict(cfgs[-1]) == FIVE_HAND_SET
    table = variants(text)
    for v, cost in ((15.0, 0.0014), (26.0, 0.0010)):
        first, fast_roll, slow_roll, hand, width, shipped = (by[c, v][0] for c in cfgs)
        assert fast_roll > first > slow_roll > hand > width
        assert shipped - width == pytest.approx(cost, abs=1e-9)
        assert by[cfgs[-1], v][1] < by[cfgs[-2], v][1]
        assert (hand, shipped) == tuple(one(table, terrain='undulating', kmh=v)[k]
                                        for k in ('before', 'hand_width'))
    wing = rmsd(t, ('five', 'heights'), 'undulating', 26.0, 'per_wing')
    assert f'{0.85 * wing:.4f}' == '0.0269' and 'needs 0.0269 m' in text
    floors = re.findall(r'^    (15|26) km/h: every nozzle ([\d.]+) m, through the sensors '
                        r'([\d.]+) m, width fit of the sensors ([\d.]+) m', text, re.M)
    assert len(floors) == 2
    for _, every, through, width in floors:
        assert float(every) < float(width) < float(through) < 0.85 * wing
    # 'the loops' lag could add at most 0.0139 m ...; at 26 km/h it added 0.0160 m'
    through = float(floors[1][2])
    assert f'{math.sqrt((0.85 * wing) ** 2 - through ** 2):.4f}' == '0.0139'
    before = one(table, terrain='undulating', kmh=26.0)['before']
    assert f'{math.sqrt(before ** 2 - through ** 2):.4f}' == '0.0160'
    assert '= 0.0139 m if the two add in\n    squares; at 26 km/h it added 0.0160 m' in text


ROBUST_COMMAND = 'sprayer-boom-field --table --terrains undulating --speeds 15,26 --runs 3 ' \
    '--target-m 0.7 --sensors five '


def test_courses_assumptions_moved(courses):
    """The table under 'When the assumptions move' is its five printed runs; the flows
    halved or 20 % off move full by at most 0.2 mm and per_wing not at all, and the goal
    holds at every flow scale; at 10 mm of noise 23 % and 17 %, at 20 mm 22 % and 16 %, the
    goal held; from 5 to 20 mm full rises by 0.1 and 0.3 mm, per_wing by at most 0.1 mm."""
    text, t = courses
    table = pipe_table(text, 'noise doubled and quadrupled')
    changes = ('--flow-scale 0.5', '--flow-scale 0.8', '--flow-scale 1.2',
               '--sensor-noise-m 0.01', '--sensor-noise-m 0.02')
    runs = {c: command_table(text, ROBUST_COMMAND + c, COURSES) for c in changes}
    assert len(table) == 10
    for r in table:
        rows = runs[r['change'].strip('`')]
        full, wing, passive = (one(rows, kmh=r['km/h'], controller=n)['rmsd']
                               for n in ('full', 'per_wing', 'passive_roll'))
        assert (r['full RMSD m'], r['per_wing RMSD m'], r['passive_roll RMSD m']) == \
            (full, wing, passive)
        assert r['full below per_wing %'] == round(100 * (1 - full / wing))
        assert r['full below passive_roll %'] == round(100 * (1 - full / passive))
        assert r['contact runs'] == 0
    base = {(v, n): rmsd(t, ('five', 'heights'), 'undulating', v, n)
            for v in (15.0, 26.0) for n in ('full', 'per_wing')}
    for c in changes[:3]:
        for v in (15.0, 26.0):
            full = one(runs[c], kmh=v, controller='full')['rmsd']
            wing = one(runs[c], kmh=v, controller='per_wing')['rmsd']
            assert abs(full - base[v, 'full']) <= 0.0002 + 1e-9 and wing == base[v, 'per_wing']
            assert full <= 0.85 * wing
    pct = {(r['change'].strip('`'), r['km/h']): r['full below per_wing %'] for r in table}
    assert [pct['--sensor-noise-m 0.01', v] for v in (15.0, 26.0)] == [23, 17]
    assert [pct['--sensor-noise-m 0.02', v] for v in (15.0, 26.0)] == [22, 16]
    assert all(r['full below per_wing %'] >= 15 for r in table)
    for v, rise in ((15.0, 0.0001), (26.0, 0.0003)):
        noisy = runs['--sensor-noise-m 0.02']
        assert one(noisy, kmh=v, controller='full')['rmsd'] - base[v, 'full'] == \
            pytest.approx(rise, abs=1e-9)
        assert abs(one(noisy, kmh=v, controller='per_wing')['rmsd'] - base[v, 'per_wing']) \
            <= 0.0001 + 1e-9


def test_courses_tuning_off_the_long_waves(courses, table):
    """'On the random field the field PSO's gains are at per_wing's 0.022 and 0.025 m at 8
    and 15 km/h and 4 mm above its 0.028 m at 26 km/h, at or below the hand-set ones with
    the width fit, and 1-5 mm below the fit at the sensors without the lift's ground
    filter'; --sensors five 1 mm below per_wing at 8 and 15 km/h, 1 mm above at 26 km/h;
    'on the ridge every five-sensor variant touches at 26 km/h (the field PSO's down to
    -0.096 m, --sensors five's to -0.119 m), where the three-sensor full stays off the
    ground', --sensors five at 15 km/h too (-0.016 m); at 8 km/h none touches, nor at
    15 km/h the others."""
    text, _ = courses
    block = next(lines for lines in fenced_blocks(text)
                 if lines and 'RMSD m / lowest nozzle m' in '\n'.join(lines))
    body = block[block.index('PY', 1) + 2:]
    rows = {}
    for line in body:
        terrain, v, *cells = line.replace('/', ' ').split()
        rows[terrain, float(v)] = [(float(a), float(b)) for a, b in zip(cells[::2], cells[1::2])]
    assert len(rows) == 6 and all(len(r) == 4 for r in rows.values())
    for v, above, five in ((8.0, 0.0, -0.001), (15.0, 0.0, -0.001), (26.0, 0.004, 0.001)):
        before, width, pso, shipped = rows['random', v]
        assert pso[0] <= width[0] and 0.001 - 1e-9 <= before[0] - pso[0] <= 0.005 + 1e-9
        wing = one(table, terrain='random', kmh=v, controller='per_wing')['rmsd']
        assert pso[0] - wing == pytest.approx(above, abs=1e-9)
        assert shipped[0] - wing == pytest.approx(five, abs=1e-9)
    assert all(x[1] < 0 for x in rows['ridge', 26.0])
    assert (rows['ridge', 26.0][2][1], rows['ridge', 26.0][3][1]) == (-0.096, -0.119)
    assert all(x[1] > 0 for x in rows['ridge', 8.0] + rows['ridge', 15.0][:3])
    assert rows['ridge', 15.0][3][1] == -0.016
    for v in (8.0, 26.0):
        assert one(table, terrain='ridge', kmh=v, controller='full')['contacts'] == 0
    assert '`--sensors five` (the wings at 0.6) is 1 mm below `per_wing` at 8 and 15 km/h ' \
        'and 1 mm\nabove it at 26 km/h' in text


def test_controller_lift_filter_sentences(repo):
    """boom-field-controller.md's spectrum of the lift: without the filter the centre's
    deviation at 1-2 Hz is above per_wing's and below 1 Hz below it; with the filter it is
    per_wing's in every band (within 0.3 mm) and the lift barely moves at 1-2 Hz; the
    figures quoted."""
    import re
    text = (repo / 'docs' / 'boom-field-controller.md').read_text()
    rows = {}
    for m in re.finditer(r'^(per_wing|full, no lift filter|full) +centre ([\d. ]+?)  +lift '
                         r'cylinder ([\d. ]+?)  +RMSD ([\d.]+) m$', text, re.M):
        rows[m[1]] = ([float(x) for x in m[2].split()], [float(x) for x in m[3].split()],
                      float(m[4]))
    assert set(rows) == {'per_wing', 'full, no lift filter', 'full'}
    wing, raw, full = rows['per_wing'], rows['full, no lift filter'], rows['full']
    assert raw[0][2] > wing[0][2] and all(raw[0][k] < wing[0][k] for k in (0, 1))
    assert all(abs(a - b) <= 0.3 for a, b in zip(full[0], wing[0]))
    assert full[1][2] <= 0.05 * raw[1][2] and wing[1] == [0.0] * 4
    assert (raw[1][2], raw[0][2], wing[0][2]) == (6.9, 13.2, 8.5)
    assert (raw[0][:2], wing[0][:2]) == ([5.3, 4.8], [7.4, 5.5])
    assert (full[1][2], full[2], wing[2]) == (0.3, 0.0241, 0.0252) and full[2] < raw[2]
    assert 'the RMSD 0.0241 m against 0.0252 m' in text


def test_courses_per_nozzle_sentences(courses):
    """The RMS deviation per nozzle: with five sensors the middles 14-27 mm, the pivot
    10.7 mm, the tips 18.2 and 12.8 mm against per_wing's 20.2 and 20.1 mm."""
    import re
    text, _ = courses
    rows = {m[1]: [float(x) for x in m[2].split()] for m in re.finditer(
        r'^  (per_wing  three|full      three|full      five ) +([\d. ]+)$', text, re.M)}
    five, wing = rows['full      five '], rows['per_wing  three']
    middles = five[1:4] + five[8:11]           # y -9.8 to -5.8 m and 4.2 to 8.2 m
    assert (round(min(middles)), round(max(middles))) == (14, 27) and five[7] == 10.7
    assert (five[0], five[-1], wing[0], wing[-1]) == (18.2, 12.8, 20.2, 20.1)
    assert 'a fifth of its weight on the tips (18.2 mm at -11.8 m, 12.8 mm' in text


def test_courses_five_sensors_on_the_random_field_at_the_courses_target(courses, repo):
    """'On the random field full is below per_wing at every speed, by 1.6, 0.9 and 0.1 mm
    at 8, 15 and 26 km/h' (and boom-field-controller.md's 'below per_wing on the random
    field at every speed, at 26 km/h by 0.1 mm only'); its tips worse than per_wing's (the
    figures quoted); every controller touches the ridge at 0.7 m."""
    text, _ = courses
    rows = command_table(text, 'sprayer-boom-field --table --terrains random,ridge --runs 3 '
                         '--target-m 0.7 --sensors five', COURSES)
    tips = []
    for v, d in ((8.0, -0.0016), (15.0, -0.0009), (26.0, -0.0001)):
        full = one(rows, terrain='random', kmh=v, controller='full')
        wing = one(rows, terrain='random', kmh=v, controller='per_wing')
        assert full['rmsd'] - wing['rmsd'] == pytest.approx(d, abs=1e-9) and d < 0
        assert full['tip'] > wing['tip']
        tips += [full['tip'], wing['tip']]
    assert tips == [0.0210, 0.0177, 0.0264, 0.0234, 0.0323, 0.0291]
    assert all(r['contact_runs'] == 3 for r in rows_where(rows, terrain='ridge'))
    assert 'On the random field `full` is below `per_wing` at every speed, by 1.6, 0.9 and ' \
        '0.1 mm at\n8, 15 and 26 km/h' in text
    controller = (repo / 'docs' / 'boom-field-controller.md').read_text()
    assert 'sensors `full` is below `per_wing` on the random field at every speed (0.7 m, ' \
        'three\n  runs), at 26 km/h by 0.1 mm only' in controller


@pytest.fixture(scope='module')
def tuning(repo):
    """boom-field-tuning.md and its table of the three-sensor defaults on the random field."""
    text = (repo / 'docs' / 'boom-field-tuning.md').read_text()
    return text, command_table(text, 'sprayer-boom-field --table --terrains random --runs 3 '
                               '--target-m 0.7', COURSES)


def test_tuning_three_sensor_layout_not_adopted(tuning, table, courses):
    """boom-field-tuning.md's three-sensor tuning: below per_wing on the undulating course
    at every speed (the figures quoted) and on the terraces, its tips below per_wing's;
    3.0 mm above --sensors three's full on the random field at 26 km/h; touching the ridge
    at 15 and 26 km/h where --sensors three (boom-field-runs.md's table) does not."""
    text, defaults = tuning
    tuned = command_table(text, 'sprayer-boom-field --table --terrains undulating,terraces,'
                          'side_slope,random --runs 3 --target-m 0.7 --controller-params '
                          'three.yaml', COURSES)
    ridge = command_table(text, 'sprayer-boom-field --table --controller-params three.yaml',
                          TABLE)
    for terrain in ('undulating', 'terraces'):
        for v in (8.0, 15.0, 26.0):
            full = one(tuned, terrain=terrain, kmh=v, controller='full')
            wing = one(tuned, terrain=terrain, kmh=v, controller='per_wing')
            assert full['rmsd'] < wing['rmsd'] and full['tip'] < wing['tip']
            assert wing['rmsd'] == rmsd(courses[1], ('three', 'heights'), terrain, v,
                                        'per_wing')
    assert [one(tuned, terrain='undulating', kmh=v, controller=n)['rmsd']
            for n in ('full', 'per_wing') for v in (8.0, 15.0, 26.0)] == \
        [0.0299, 0.0288, 0.0311, 0.0310, 0.0305, 0.0315]
    d = one(tuned, terrain='random', kmh=26.0, controller='full')['rmsd'] - \
        one(defaults, terrain='random', kmh=26.0, controller='full')['rmsd']
    assert d == pytest.approx(0.0030, abs=1e-9)
    touched = [v for v in (8, 15, 26)
               if one(ridge, terrain='ridge', kmh=v, controller='full')['contacts'] > 0]
    assert touched == [15, 26]
    assert all(one(table, terrain='ridge', kmh=v, controller='full')['contacts'] == 0
               for v in (8, 15, 26))


def test_tuning_three_sensor_relative_not_adopted(tuning, table, courses):
    """The relative three-sensor tuning: below per_wing on the undulating course and below
    --sensors three's full there, within 1 mm above per_wing on the random field; touching
    the ridge at every speed, per_wing not at 8 and 15 km/h."""
    text, defaults = tuning
    tuned = command_table(text, 'sprayer-boom-field --table --terrains undulating,random '
                          '--speeds 15,26 --runs 3 --target-m 0.7 --controller-params '
                          'three_rel.yaml', COURSES)
    ridge = command_table(text, 'sprayer-boom-field --table --terrains ridge '
                          '--controller-params three_rel.yaml', TABLE)
    for v, pct in ((15.0, 7), (26.0, 1)):
        full = one(tuned, terrain='undulating', kmh=v, controller='full')['rmsd']
        wing = one(tuned, terrain='undulating', kmh=v, controller='per_wing')['rmsd']
        assert round(100 * (1 - full / wing)) == pct
        assert full < rmsd(courses[1], ('three', 'heights'), 'undulating', v, 'full')
        rand = one(tuned, terrain='random', kmh=v, controller='full')['rmsd']
        assert 0.0 < rand - one(tuned, terrain='random', kmh=v,
                                controller='per_wing')['rmsd'] <= 0.001 + 1e-9
    for v in (8, 15, 26):
        assert one(ridge, terrain='ridge', kmh=v, controller='full')['contacts'] > 0
    assert [v for v in (8, 15, 26)
            if one(ridge, terrain='ridge', kmh=v, controller='per_wing')['contacts'] > 0] == [26]


def test_courses_ridge_contact_is_not_the_hydraulics_limit(courses):
    """'Not the hydraulics' limit: on the same plant and limits the three-sensor full stays
    12 mm off, and the five-sensor lift is well within its speed limit': the printed run's
    lowest points, both near y 4.25-4.75 m, the lifts' speeds against their limit."""
    import re
    text, _ = courses
    rows = {m[1]: [float(x) for x in m.groups()[1:]] for m in re.finditer(
        r'^  (three|five): lowest ([-\d.]+) m at ([\d.]+) s, y ([\d.]+) m; in the second '
        r'before, the lift cylinder from ([-+\d.]+) to ([-+\d.]+) m \(lowest ([-+\d.]+) m\); '
        r'its limit ([\d.]+) m/s, reached ([\d.]+) m/s$', text, re.M)}
    assert set(rows) == {'three', 'five'}
    three, five = rows['three'], rows['five']
    assert three[0] == 0.012 and five[0] < 0.0
    assert all(4.25 <= r[2] <= 4.75 for r in (three, five))
    assert five[7] < 0.7 * five[6] and three[7] < five[6]
    assert three[3] > three[4] and five[3] > five[4]       # both lifts lowered
    # the three-sensor lift rising again at the contact, the five-sensor one at its lowest
    assert three[4] - three[5] >= 0.04 and five[4] - five[5] <= 0.001 + 1e-9
    assert 'the three-sensor `full` stays 12 mm off' in text


def test_courses_wings_on_short_waves(courses):
    """The bands: with the wings at 1.25 the tip better than per_wing's below 1 Hz, worse at
    1-3 Hz, the RMSD above per_wing's at 15 and 26 km/h (0.5 and 1.9 mm); at 0.6 below it
    (the figures quoted). The linear model: at 1.25 the wing's |S| in 1-3 Hz up to 1.52
    times per_wing's, at 0.6 1.07 times, |S| at 0.1 Hz half per_wing's. The scan on
    seeds 10-12: 0.6-0.85 within 0.005 of the best relative cost, every one below
    per_wing on both courses at both speeds, 0.6 the least of them; and --sensors five
    runs 0.6."""
    import re
    from sprayer_sim.loops.boom_field import FIVE_WING_GAIN_SCALE, SENSOR_LAYOUTS
    text, _ = courses
    bands = {(float(m[1]), m[2].strip()): (float(m[3]), [float(x) for x in m[4].split()])
             for m in re.finditer(r'^(15|26) km/h (per_wing|full, wings [\d.]+) +RMSD '
                                  r'([\d.]+) m; right tip per band [^\]]+\] +([\d. ]+)$',
                                  text, re.M)}
    assert len(bands) == 6
    for v, above in ((15.0, 0.0005), (26.0, 0.0019)):
        wing, stiff, soft = (bands[v, n] for n in ('per_wing', 'full, wings 1.25',
                                                   'full, wings 0.6'))
        assert stiff[0] - wing[0] == pytest.approx(above, abs=1e-9)
        assert stiff[1][0] < wing[1][0] and stiff[1][1] < wing[1][1]
        assert stiff[1][2] > 1.5 * wing[1][2]
        assert soft[0] < wing[0] and soft[1][2] < stiff[1][2]
    assert 'with the field PSO\'s wings at 1.25 0.5 and 1.9 mm above it at 15 and\n26 km/h' \
        in text
    sens = {m[1]: (float(m[2]), float(m[3])) for m in re.finditer(
        r'^five, wings ([\d.]+): \|S\| 0\.1 Hz ([\d.]+), .*at most x ([\d.]+)$', text, re.M)}
    pw = float(re.search(r'^per_wing-like .*\|S\| 0\.1 Hz ([\d.]+),', text, re.M)[1])
    assert sens['1.246'][1] == 1.52 and sens['0.6'][1] == 1.07
    assert sens['0.6'][0] <= 0.6 * pw
    scan = {m[1].strip(): ([float(x) for x in m[2].split()], float(m[3])) for m in re.finditer(
        r'^(per_wing|full, wings [\d.]+) +([\d. ]+?)   relative ([\d.]+)$', text, re.M)}
    assert len(scan) == 6
    best = min(r for _, r in scan.values())
    flat = sorted(float(k.split()[-1]) for k, (_, r) in scan.items()
                  if k != 'per_wing' and r <= best + 0.005)
    assert flat[0] == FIVE_WING_GAIN_SCALE == 0.6 and max(flat) == 0.85
    for k in ('full, wings 0.6', 'full, wings 0.7', 'full, wings 0.85'):
        assert all(a < b for a, b in zip(scan[k][0], scan['per_wing'][0]))
    assert scan['full, wings 1.2465'][0][1] > scan['per_wing'][0][1]
    assert SENSOR_LAYOUTS['five'][1]['wing_gain_scale'] == 0.6


def test_courses_three_sensors_at_per_wing(courses):
    """'Three sensors at per_wing': the per-loop rows (the roll's cost on the undulating
    course, the lift band's on the random field, the start's fix), full at per_wing on
    every course of the 0.7 m table and below it on the ridge, the bound's figures."""
    import re
    text, tables = courses
    section = text[text.index('### Three sensors at per_wing'):
                   text.index('## The five-sensor layout tuned')]
    rows = {m[1].strip(): [float(x) for x in m[2].split()] for m in re.finditer(
        r'^(per_wing|full(?:, [a-z0-9. ()]+?)?) {2,}(0\.\d{4} 0\.\d{4} 0\.\d{4} 0\.\d{4})$',
        section, re.M)}
    assert set(rows) == {'per_wing', 'full', 'full, roll 0.05', 'full, band gain 0.02',
                         'full, both (before)'}
    assert rows['full'] == rows['per_wing']
    roll = [round(a - b, 4) for a, b in zip(rows['full, roll 0.05'], rows['full'])]
    assert roll == [0.0, 0.0, 0.0023, 0.0014] and 'cost 2.3 and 1.4 mm' in section
    band = [round(a - b, 4) for a, b in zip(rows['full, band gain 0.02'], rows['full'])]
    assert band == [0.0, 0.0001, 0.0, 0.0]
    assert rows['full, both (before)'][:2] == [0.0245, 0.0261]
    assert 'from 0.0261 and 0.0277 m to 0.0245 and 0.0261 m' in section
    for r in rows_where(tables['three', 'heights'], controller='full'):
        wing = one(tables['three', 'heights'], terrain=r['terrain'], kmh=r['kmh'],
                   controller='per_wing')
        assert abs(r['rmsd'] - wing['rmsd']) <= 1e-4 + 1e-9
    ridge = command_table(section, 'sprayer-boom-field --table --terrains ridge --runs 3 '
                          '--target-m 0.7 --sensors three', COURSES)
    full, wing = ([one(ridge, terrain='ridge', kmh=v, controller=n)['rmsd']
                   for v in (8.0, 15.0, 26.0)] for n in ('full', 'per_wing'))
    assert full == [0.2260, 0.2205, 0.2661] and wing == [0.2358, 0.2294, 0.2828]
    floors = {float(m[1]): [float(x) for x in m.groups()[1:]] for m in re.finditer(
        r"^  (15|26) km/h: per_wing ([\d.]+) m, through the sensors, per_wing's frame "
        r"([\d.]+) m, the frame on the tips' line ([\d.]+) m, the best roll \(every nozzle "
        r"known\) ([\d.]+) m$", section, re.M)}
    assert floors == {15.0: [0.0305, 0.0250, 0.0231, 0.0186],
                      26.0: [0.0315, 0.0289, 0.0303, 0.0186]}


def test_courses_random_field_slow_loops_have_nothing_to_take(courses):
    """'On the random field the slow loops have nothing to take either': the lift on the
    centre's deviation at once 0.8, 1.5 and 2.3 mm below per_wing, low-passed over 0.3 s
    +0.2, +0.1 and -0.2 mm, over 1 s 0.1-0.4 mm above; the best lift and roll
    0.0175-0.0198 m."""
    import re
    text, _ = courses
    section = text[text.index('* **On the random field the slow loops have nothing'):
                   text.index('## The five-sensor layout tuned')]
    rows = {float(m[1]): [float(x) for x in m.groups()[1:]] for m in re.finditer(
        r"^  (8|15|26) km/h: per_wing ([\d.]+) m, the lift on the centre's deviation "
        r"([\d.]+) m, low-passed 0\.3 s ([\d.]+) m, 1 s ([\d.]+) m, the best lift and roll "
        r"\(every nozzle known\) ([\d.]+) m$", section, re.M)}
    assert sorted(rows) == [8.0, 15.0, 26.0]

    def mm(k):              # column k less per_wing's [mm], at 8, 15, 26 km/h
        return [round(1e3 * (rows[v][k] - rows[v][0]), 1) for v in (8.0, 15.0, 26.0)]
    assert mm(1) == [-0.8, -1.5, -2.3] and 'take 0.8, 1.5 and 2.3 mm off' in section
    assert mm(2) == [0.2, 0.1, -0.2]
    assert 'adds 0.2 and 0.1 mm at 8 and 15 km/h and takes 0.2 mm at 26 km/h' in section
    assert min(mm(3)) == 0.1 and max(mm(3)) == 0.4 and 'adds 0.1-0.4 mm' in section
    best = [rows[v][4] for v in (8.0, 15.0, 26.0)]
    assert (min(best), max(best)) == (0.0175, 0.0198) and '(0.0175-0.0198 m)' in section


def test_courses_lowering_share_trades_the_terraces_for_the_ridge(courses):
    """'Not done', the ridge with five sensors: at half the flow's lowering speed the ridge
    at 1 m stays 0.037 and 0.161 m off (26, 15 km/h), 0.85 and 0.7 still touch at 26
    km/h; the terraces at 26 km/h 0.1086 against 0.0540 m (0.0769 at 0.85), twice
    per_wing's 0.0548 m (the courses' table); the ridge's RMSD 0.2697 to 0.3379 m; at
    0.7 m every share touches."""
    import re
    text, tables = courses
    rows = {}
    for m in re.finditer(r'^  lowering_share ([\d.]+): (.+)$', text, re.M):
        rows[float(m[1])] = {(t, float(v), float(h)): (float(a), float(b)) for t, v, h, a, b in
                             re.findall(r'(\w+) (\d+) km/h ([\d.]+) m: ([\d.]+) / (-?[\d.]+)',
                                        m[2])}
    assert sorted(rows) == [0.5, 0.7, 0.85, 1.0]
    half = rows[0.5]
    assert half['ridge', 26.0, 1.0][1] == 0.037 and half['ridge', 15.0, 1.0][1] == 0.161
    assert rows[0.85]['ridge', 26.0, 1.0][1] < 0 and rows[0.7]['ridge', 26.0, 1.0][1] < 0
    assert rows[1.0]['ridge', 26.0, 1.0][1] < 0 and rows[1.0]['ridge', 15.0, 1.0][1] < 0
    assert (half['terraces', 26.0, 0.7][0], rows[1.0]['terraces', 26.0, 0.7][0],
            rows[0.85]['terraces', 26.0, 0.7][0]) == (0.1086, 0.0540, 0.0769)
    wing = rmsd(tables, ('five', 'heights'), 'terraces', 26.0, 'per_wing')
    assert wing == 0.0548 and 1.9 < half['terraces', 26.0, 0.7][0] / wing < 2.1
    assert (rows[1.0]['ridge', 26.0, 1.0][0], half['ridge', 26.0, 1.0][0]) == (0.2697, 0.3379)
    assert all(r['ridge', 26.0, 0.7][1] < 0 for r in rows.values())
    assert 'terraces at 26 km/h come to 0.1086 m RMSD against 0.0540 m, twice' in text
