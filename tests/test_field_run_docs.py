"""docs/field-run.md: the goals' sentences checked against the page's tables."""

import math
import os
import re

import pytest

from sprayer_control.rate.farm_files import read_boundary
from sprayer_sim.demos.field_cover import triangle_floor_m2
from sprayer_sim.plants.sprayer import load_sprayer
from sprayer_sim.scenarios.field_plan import DEMO_FIELD, obstacle_offset, pass_angle_for
from sprayer_sim.scenarios.random_fields import random_fields

from tests.doc_tables import pipe_table

PAGE = os.path.join(os.path.dirname(__file__), '..', 'docs', 'field-run.md')
CHECK_FIELD = os.path.join(os.path.dirname(__file__), '..', 'sprayer_sim', 'scenarios',
                           'fields', 'check_field.geojson')
SPRAYERS = ('seed_rig', 'field_24m')


def page_text():
    with open(PAGE, encoding='utf-8') as f:
        return f.read()


@pytest.fixture(scope='module')
def page():
    text = page_text()
    rows = pipe_table(text, 'Measured: the demo field')
    check = pipe_table(text, 'A field no test runs')
    return (text, {(r['sprayer'], r['sections'], r['plan']): r for r in rows},
            {r['sprayer']: r for r in check})


def test_the_tables_hold_every_run(page):
    _, rows, check = page
    assert len(rows) == 6 and set(check) == set(SPRAYERS)
    for sprayer in SPRAYERS:
        auto, manual = rows[(sprayer, 'auto', 'yes')], rows[(sprayer, 'manual', 'yes')]
        # saved l is the manual run's volume minus the automatic one's (to the rounding).
        assert auto['saved l'] == pytest.approx(manual['volume l'] - auto['volume l'],
                                                abs=0.15)
        # The plan changes the dose, not the sections: the same coverage with and without.
        no = rows[(sprayer, 'auto', 'no')]
        for key in ('overlap %', 'skip %', 'ideal overlap %', 'ideal skip %', 'switches'):
            assert auto[key] == no[key]
        # On the guidance line the automatic sections come within 0.04 points of the ideal's
        # overlap and skip on both fields.
        for r in (auto, check[sprayer]):
            for key in ('overlap %', 'skip %'):
                assert abs(r[key] - r[f'ideal {key}']) <= 0.04, (sprayer, key)
    # ... on the demo field under its overlap on the seed rig (over it on field_24m).
    over = {s: rows[(s, 'auto', 'yes')]['overlap %'] < rows[(s, 'auto', 'yes')]['ideal overlap %']
            for s in SPRAYERS}
    assert over == {'seed_rig': True, 'field_24m': False}
    flat = ' '.join(page[0].split())
    assert ('they come within 0.04 points of the ideal\'s overlap and skip on both fields (the '
            'tables below), on the demo field under its overlap on the seed rig') in flat


def _meets(r):
    return r['overlap %'] <= 2.0 and r['skip %'] <= 0.5


def test_the_goals_sentences(page):
    text, rows, check = page
    demo = {s: rows[(s, 'auto', 'yes')] for s in SPRAYERS}
    assert all(_meets(demo[s]) and _meets(check[s]) for s in SPRAYERS)
    assert 'met on both\n  sprayers on both fields' in text
    m = re.search(r'\(field_24m: ([\d.]+) % and ([\d.]+) % on the demo field, ([\d.]+) % and\s+'
                  r'([\d.]+) % on the check field\)', text)
    assert m and tuple(float(v) for v in m.groups()) == (
        demo['field_24m']['overlap %'], demo['field_24m']['skip %'],
        check['field_24m']['overlap %'], check['field_24m']['skip %'])
    # At overlap_pct 50 the ideal and the automatic sections skip more than at 70 (the
    # table's), within the goal; at 65 a made-up field with a pond skips beyond it, more than
    # at 70 (the field_24m table's row).
    flat = ' '.join(text.split())
    i50 = _numbers(r"At 50 field_24m's ideal skips ([\d.]+) % of the demo field", flat)[0]
    assert 0.5 > i50 > demo['field_24m']['ideal skip %']
    auto50 = _numbers(r'sections switched every 0.1 s skip ([\d.]+) %', flat)[0]
    assert 0.5 > auto50 > demo['field_24m']['skip %']
    at65, at70 = _numbers(r'at 65 field_24m skips ([\d.]+) % of random 0-5, .*?, against '
                          r'([\d.]+) % at 70', flat)
    section = text[text.index('## Fields no test has seen'):]
    row = next(r for r in pipe_table(section, 'field_24m:') if r['field'] == 'random 0-5 (pond)')
    assert at65 > 0.5 and at70 == row['skip %'] < 0.5
    assert 'met on both\n  sprayers on both fields' in text and 'at `overlap_pct` 70' in text
    less = {s: 100.0 * (1.0 - demo[s]['overlap %'] / rows[(s, 'manual', 'yes')]['overlap %'])
            for s in SPRAYERS}
    less_check = {s: 100.0 * (1.0 - check[s]['overlap %'] / check[s]['manual overlap %'])
                  for s in SPRAYERS}
    assert all(v >= 60.0 for v in list(less.values()) + list(less_check.values()))
    m = re.search(r'met on both sprayers on both fields\s+\((\d+) % and (\d+) % on the demo '
                  r'field\)', text)
    assert m and (int(m[1]), int(m[2])) == (round(less['seed_rig']), round(less['field_24m']))
    gain = {s: rows[(s, 'auto', 'yes')]['within ±10 %'] - rows[(s, 'auto', 'no')]['within ±10 %']
            for s in SPRAYERS}
    assert all(g < 3.0 for g in gain.values())
    m = re.search(r'not met on\s+either \(([\d.]+) points on seed_rig, ([\d.]+) on field_24m\)',
                  text)
    assert m and (float(m[1]), float(m[2])) == (round(gain['seed_rig'], 2),
                                                round(gain['field_24m'], 2))
    # Automatic sections: fewer points within ±10 % than manual, switching 2 to 4 times as
    # often.
    assert re.search(r'switch\s+two to four times as\s+often as the manual ones, '
                     r'and land\s+fewer points', text)
    for s in SPRAYERS:
        auto, manual = rows[(s, 'auto', 'yes')], rows[(s, 'manual', 'yes')]
        assert auto['within ±10 %'] < manual['within ±10 %']
        assert 2.0 <= auto['switches'] / manual['switches'] <= 4.0
    # The operator's whole-boom switches skip less at the corners, the point rows and the
    # pond on field_24m.
    assert 'The operator\'s whole-boom switches skip less there' in text
    assert rows[('field_24m', 'manual', 'yes')]['skip %'] < demo['field_24m']['skip %']
    assert check['field_24m']['manual skip %'] < check['field_24m']['skip %']


def test_the_plans_gain_on_the_seed_rigs_cv(page):
    text, rows, _ = page
    yes, no = rows[('seed_rig', 'auto', 'yes')], rows[('seed_rig', 'auto', 'no')]
    m = re.search(r'lands\s+([\d.]+)\s+points\s+more\s+within\s+±10\s+%\s+and\s+a\s+dose\s+CV\s+'
                  r'of\s+([\d.]+)\s+%\s+against\s+([\d.]+)\s+%\s+without\s+it', text)
    assert m and float(m[1]) == round(yes['within ±10 %'] - no['within ±10 %'], 2)
    assert (float(m[2]), float(m[3])) == (yes['dose CV %'], no['dose CV %'])
    assert yes['within ±10 %'] > no['within ±10 %']
    assert yes['dose CV %'] < no['dose CV %']


def test_the_triangles_4_m_sections_cannot_avoid(page):
    text = page[0]
    field = read_boundary(DEMO_FIELD).polygon
    spec = load_sprayer('field_24m')
    section_m = spec.layout.section_width_m(0)
    assert (spec.layout.width_m, section_m, obstacle_offset(spec.layout)) == (24.0, 4.0, 4.0)
    # At the direction the run's plan takes (pass_angle_for), the first pass against its side,
    # round the pond lap's band at the plan's offset.
    tri = triangle_floor_m2(field, 24.0, section_m, pass_angle_for(field, spec.layout), 4.0)
    m = re.search(r'that is (\d+) m² each of skip and overlap, ([\d.]+) % of the field', text)
    assert m and (int(m[1]), float(m[2])) == (round(tri), round(100.0 * tri / field.area, 2))
    # At the 50 % rule the plan takes the same direction, the west side's (south, the first
    # pass against it); its ideal skips more than the triangles' floor there, and at 70 less.
    assert math.degrees(pass_angle_for(field, spec.layout)) == pytest.approx(270.0)
    assert math.degrees(pass_angle_for(field, spec.layout, 50.0)) == pytest.approx(270.0)
    flat = ' '.join(text.split())
    assert 'At the 50 % rule `pass_angle_for` runs the passes along the west side too' in flat
    ideal = _numbers(r"along the west side too, and field_24m's ideal skips ([\d.]+) %, more "
                     r"than that floor", flat)[0]
    floor = round(100.0 * tri / field.area, 2)
    assert ideal > floor
    said = _numbers(r"At 50 field_24m's ideal skips ([\d.]+) % of the demo field", flat)
    assert said == (ideal,)
    assert _numbers(r"at the 50 % rule field_24m's ideal overlaps [\d.]+ % and skips ([\d.]+) % "
                    r"of the demo field, above the triangles' ([\d.]+) % each", flat) == (
                        ideal, floor)
    row = page[1][('field_24m', 'auto', 'yes')]
    assert row['ideal skip %'] < ideal
    assert _numbers(r"at 70, the default, field_24m's ideal overlaps ([\d.]+) % and skips "
                    r"([\d.]+) %", flat) == (row['ideal overlap %'], row['ideal skip %'])


def test_the_check_fields_directions():
    """The sides the check field's passes run along, as the page names them."""
    field = read_boundary(CHECK_FIELD).polygon
    ring = list(field.exterior.coords)
    sides = {name: math.atan2(q[1] - p[1], q[0] - p[0]) % math.tau
             for name, (p, q) in zip(('south', 'east', 'north', 'west'),
                                     zip(ring[:-1], ring[1:]))}
    for sprayer, side in (('field_24m', 'south'), ('seed_rig', 'east')):
        angle = pass_angle_for(field, load_sprayer(sprayer).layout)
        assert math.remainder(angle - sides[side], math.pi) == pytest.approx(0.0, abs=1e-9)
    text = ' '.join(page_text().split())
    assert ("`pass_angle_for` runs field_24m's passes along the south side, the seed rig's "
            "along the east one") in text


def test_the_places_sum_to_the_tables(page):
    text, rows, _ = page
    places = pipe_table(text, 'Where the overlap and skip lie')
    for column, row in (('field_24m auto', ('field_24m', 'auto', 'yes')),
                        ('seed_rig auto', ('seed_rig', 'auto', 'yes')),
                        ('field_24m manual', ('field_24m', 'manual', 'yes'))):
        cells = [r[column] for r in places]
        for j, key in enumerate(('overlap %', 'skip %')):
            total = sum(c[j] for c in cells)
            assert total == pytest.approx(rows[row][key], abs=0.006), (column, key)
    # The operator's overlap at the corners and round the pond, of its total.
    manual = {r['place']: r['field_24m manual'][0] for r in places}
    said = _numbers(r"twice: ([\d.]+) % and ([\d.]+) % of field_24m's ([\d.]+) % overlap are at "
                    r"the corners and round the pond", ' '.join(text.split()))
    assert said == (manual['corners'], manual['obstacle'],
                    rows[('field_24m', 'manual', 'yes')]['overlap %'])
    ideal = [r['field_24m ideal'] for r in places]
    for j, key in enumerate(('ideal overlap %', 'ideal skip %')):
        total = sum(c[j] for c in ideal)
        assert total == pytest.approx(rows[('field_24m', 'auto', 'yes')][key], abs=0.006)


@pytest.fixture(scope='module')
def dose(page):
    rows = pipe_table(page[0], 'The dose against its ideal')
    return {(r['sprayer'], r['sections'], r['plan']): r for r in rows}


def _numbers(pattern, text):
    m = re.search(pattern, text)
    assert m, pattern
    return tuple(float(g) for g in m.groups())


def test_the_dose_sentences_are_the_dose_table(page, dose):
    text, rows, _ = page
    assert len(dose) == 6
    for key, r in dose.items():
        # The same runs as the first table, and the gap is the known future's minus the
        # controller's.
        assert r['within ±10 %'] == rows[key]['within ±10 %']
        assert r['known-future ideal ±10 %'] == rows[key]['dose ideal ±10 %']
        assert r['dose CV %'] == rows[key]['dose CV %']
        assert r['known-future ideal CV %'] == rows[key]['dose ideal CV %']
        assert r['gap'] == pytest.approx(r['known-future ideal ±10 %'] - r['within ±10 %'],
                                         abs=0.011)
        if key[1] == 'auto':
            # The sections do not depend on the rate controller: one ideal for both rows.
            other = dose[(key[0], 'auto', 'no' if key[2] == 'yes' else 'yes')]
            for col in ('causal ideal ±10 %', 'known-future ideal ±10 %'):
                assert r[col] == other[col]
    # The goal is above the physical limit: the ideal's own gain from the planned switches
    # is under 3 points on both sprayers.
    gain = {s: dose[(s, 'auto', 'yes')]['ideal, switches planned ±10 %']
            - dose[(s, 'auto', 'yes')]['ideal, switches from their command ±10 %']
            for s in SPRAYERS}
    said = _numbers(r'lands ([\d.]+) points\s+more within ±10 % with every planned switch '
                    r'known than with each switch known only from\s+its command on seed_rig, '
                    r'([\d.]+) on field_24m', text)
    assert said == (round(gain['seed_rig'], 2), round(gain['field_24m'], 2))
    assert all(0.0 <= g < 3.0 for g in gain.values())
    # Automatic against manual: the gap, the ideal's part and the controller's.
    said = _numbers(r'fewer points within ±10 % \(([\d.]+) against ([\d.]+) on\s+seed_rig, '
                    r'([\d.]+) against ([\d.]+) on field_24m\); so does the known-future '
                    r'ideal on the same\s+switches \(([\d.]+) against ([\d.]+), ([\d.]+) '
                    r'against ([\d.]+)\)', text)
    got = []
    for col in ('within ±10 %', 'known-future ideal ±10 %'):
        for s in SPRAYERS:
            got += [dose[(s, 'auto', 'yes')][col], dose[(s, 'manual', 'yes')][col]]
    assert said == (got[0], got[1], got[2], got[3], got[4], got[5], got[6], got[7])
    assert got[4] < got[5] and got[6] < got[7]
    said = _numbers(r"The ideal's own gap is\s+([\d.]+) points on seed_rig \(the controller's "
                    r"([\d.]+)\) and ([\d.]+) on field_24m \(the\s+controller's ([\d.]+)\)",
                    text)
    gaps = [(dose[(s, 'manual', 'yes')][c] - dose[(s, 'auto', 'yes')][c])
            for s in SPRAYERS for c in ('known-future ideal ±10 %', 'within ±10 %')]
    assert said == pytest.approx(gaps, abs=0.011)
    said = _numbers(r'What the controller adds to it \(([-\d.]+) points on seed_rig, '
                    r'([-\d.]+) on\s+field_24m[;)]', text)
    assert said == pytest.approx((gaps[1] - gaps[0], gaps[3] - gaps[2]), abs=0.011)


def test_the_random_fields_tables_and_their_verdict(page):
    """Each made-up field's row: `less %` and `met` from its own figures and the goal; the
    verdict's counts from the `met` columns."""
    text = page[0]
    section = text[text.index('## Fields no test has seen'):]
    met = {}
    for sprayer in SPRAYERS:
        rows = pipe_table(section, f'{sprayer}:')
        assert len(rows) == 8, sprayer
        # The ideal section control beside each field's figures.
        assert all(isinstance(r['ideal overlap %'], float) for r in rows), sprayer
        for r in rows:
            assert r['less %'] == round(100.0 * (1.0 - r['overlap %'] / r['manual overlap %']))
            meets = r['overlap %'] <= 2.0 and r['skip %'] <= 0.5 and r['less %'] >= 60.0
            assert (r['met'] == 'yes') == meets, (sprayer, r['field'])
        met[sprayer] = [(r['field'].endswith('(pond)'), r['met'] == 'yes') for r in rows]
    assert [p for p, _ in met['field_24m']] == [k % 2 == 1 for k in range(8)]
    said = _numbers(r'seed_rig meets the goal on (\d) of the 8 fields; field_24m on (\d) of '
                    r'the 4 without a pond and (\d) of the 4 with one', ' '.join(text.split()))
    assert said == (sum(m for _, m in met['seed_rig']),
                    sum(m for p, m in met['field_24m'] if not p),
                    sum(m for p, m in met['field_24m'] if p))
    missed = [r for r in pipe_table(section, 'field_24m:') if r['met'] == 'no']
    flat = ' '.join(text.split())
    said = _numbers(r'On the (\d) it misses its skip is within the goal \(([\d.]+) to '
                    r'([\d.]+) %\) but its overlap is ([\d.]+) to ([\d.]+) %', flat)
    assert said == (len(missed), min(r['skip %'] for r in missed),
                    max(r['skip %'] for r in missed), min(r['overlap %'] for r in missed),
                    max(r['overlap %'] for r in missed))
    assert all(r['skip %'] <= 0.5 < r['overlap %'] for r in missed)
    seed = pipe_table(section, 'seed_rig:')
    said = _numbers(r'meet it with room \(([\d.]+) to ([\d.]+) % overlap\)', flat)
    assert said == (min(r['overlap %'] for r in seed), max(r['overlap %'] for r in seed))


@pytest.mark.parametrize('seed', [1, 2, 3])
def test_the_other_seeds_tables_and_their_verdict(page, seed):
    """Seeds 1 to 3 (seed 2's fields neither the direction's rule nor the obstacle's offset
    was looked at on, seed 3's run once as they stand): each row's `less %` and `met` from
    its own figures, the verdict's counts from the `met` columns, and seed 3's misses from
    its field_24m table."""
    text = page[0]
    section = text[text.index('## Fields no test has seen'):]
    met, tables = {}, {}
    for sprayer in SPRAYERS:
        rows = pipe_table(section, f'{sprayer}, seed {seed}:')
        names = [f'random {seed}-{k}' for k in range(8)]
        assert all(isinstance(r['ideal overlap %'], float) for r in rows), sprayer
        assert [r['field'].split(' (')[0] for r in rows] == names
        for r in rows:
            assert r['less %'] == round(100.0 * (1.0 - r['overlap %'] / r['manual overlap %']))
            meets = r['overlap %'] <= 2.0 and r['skip %'] <= 0.5 and r['less %'] >= 60.0
            assert (r['met'] == 'yes') == meets, (sprayer, r['field'])
        met[sprayer] = sum(r['met'] == 'yes' for r in rows)
        tables[sprayer] = {r['field']: r for r in rows}
    flat = ' '.join(text.split())
    said = _numbers(rf'On the 8 fields of seed {seed} seed_rig meets the goal on (\d) and '
                    r'field_24m on (\d)', flat)
    assert said == (met['seed_rig'], met['field_24m'])
    if seed == 2:
        # The one field_24m misses, its ideal too; the seed rig's on it.
        w, r = tables['field_24m']['random 2-3 (pond)'], tables['seed_rig']['random 2-3 (pond)']
        said = _numbers(r'random 2-3, with a pond, overlaps ([\d.]+) % and skips ([\d.]+) %, '
                        r'and its ideal section control ([\d.]+) % and ([\d.]+) %', flat)
        assert said == (w['overlap %'], w['skip %'], w['ideal overlap %'], w['ideal skip %'])
        assert w['met'] == 'no' and w['ideal overlap %'] > 2.0
        said = _numbers(r"There the seed rig's automatic sections overlap ([\d.]+) % and skip "
                        r'([\d.]+) %, its ideal ([\d.]+) % and ([\d.]+) %', flat)
        assert said == (r['overlap %'], r['skip %'], r['ideal overlap %'], r['ideal skip %'])
    if seed == 3:
        missed = [r for r in tables['field_24m'].values() if r['met'] == 'no']
        assert all('(pond)' in r['field'] and r['skip %'] <= 0.5 for r in missed)
        said = _numbers(r'it skips within the goal there but overlaps ([\d.]+) to ([\d.]+) %; '
                        r'on two of them its ideal section control misses too '
                        r'\(([\d.]+) % and ([\d.]+) %\)', flat)
        ideal_missed = sorted(r['ideal overlap %'] for r in missed if r['ideal overlap %'] > 2.0)
        assert len(ideal_missed) == 2 and said == (
            min(r['overlap %'] for r in missed), max(r['overlap %'] for r in missed),
            *ideal_missed)
        assert 'The three' in flat and len(missed) == 3


def test_the_chosen_direction_is_not_the_least_floor(page):
    """The floor at the chosen direction (the field_24m table's) against the floor along
    the longest side (computed from the field, the pond lap at the plan's 4 m): the
    sentence's figures."""
    text = page[0]
    section = text[text.index('## Fields no test has seen'):]
    row = next(r for r in pipe_table(section, 'field_24m:') if r['field'] == 'random 0-5 (pond)')
    field = random_fields(6, 0)[5][1]
    longest = 100.0 * triangle_floor_m2(field, 24.0, 4.0, obstacle_m=4.0) / field.area
    said = _numbers(r'random 0-5: ([\d.]+) % against\s+([\d.]+) % along the\s+longest side',
                    section)
    assert said == (row['floor %'], round(longest, 3)) and said[0] > said[1]
