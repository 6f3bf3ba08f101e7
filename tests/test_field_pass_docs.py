"""docs/field-pass.md: the goals' table and the sentences that compare, each checked
against the command's table it cites (read from the page, not re-run)."""

import os

import pytest

from tests.doc_tables import pipe_table

PAGE = os.path.join(os.path.dirname(__file__), '..', 'docs', 'field-pass.md')
CMD = 'python -m sprayer_sim.demos.field_pass'
TABLE = ('sprayer', 'controller', 'w5', 'w10', 'cv', 'vol', 'out', 'rec_mean', 'rec_max',
         'not_rec', 'alarms', 'gap')
SENSITIVITY = ('variant', 'sprayer', 'controller', 'w5', 'w10', 'cv', 'vol', 'd5', 'd10')
VARIANTS = ('shipped', 'refill_5ml', 'refill_20ml', 'valve_x0.5', 'valve_x1.5')


def _value(cell):
    try:
        return float(cell)
    except ValueError:
        return cell


def indented_table(text, command, columns):
    """The rows of the indented block whose first line is ``$ command``: its header and a
    dashed line skipped, each row a dict from ``columns`` to values."""
    lines = text.splitlines()
    start = lines.index(f'    $ {command}')
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith('    '):
            break
        if set(line.strip()) == {'-'}:
            continue
        fields = line.split()
        assert len(fields) == len(columns), line
        rows.append(dict(zip(columns, (_value(f) for f in fields))))
    return rows


@pytest.fixture(scope='module')
def page():
    with open(PAGE, encoding='utf-8') as f:
        return f.read()


@pytest.fixture(scope='module')
def table(page):
    rows = indented_table(page, f'{CMD} --table --seeds 0 1 2 3 4', TABLE)
    return {(r['sprayer'], r['controller']): r for r in rows}


@pytest.fixture(scope='module')
def sensitivity(page):
    rows = indented_table(page, f'{CMD} --sensitivity --seeds 0 1 2 3 4', SENSITIVITY)
    return {(r['variant'], r['sprayer'], r['controller']): r for r in rows}


def test_the_goals_table_is_the_pass_table(page, table):
    goals = {r['goal']: r for r in pipe_table(page, '### The goals')}
    seed, field = table['seed_rig', 'gpc_preview'], table['field_24m', 'gpc_preview']
    ideal = table['field_24m', 'ideal_preview']
    row = goals['within ±10 % ≥ 95 %']
    assert row['seed_rig'] == seed['w10'] and seed['w10'] >= 95.0
    assert row['field_24m'] == f'{field["w10"]:.1f} (ideal_preview {ideal["w10"]:.1f})'
    assert field['w10'] < 95.0 and ideal['w10'] < 95.0
    assert row['met'] == 'seed_rig; not field_24m, where the ideal misses it too'
    checks = {
        'within ±5 % ≥ 90 %': ('w5', lambda v: v >= 90.0),
        'dose CV ≤ 5 %': ('cv', lambda v: v <= 5.0),
        'volume error within ±1 %': ('vol', lambda v: abs(v) <= 1.0),
        'within 3 points of the ideal on ±10 % (gap)': ('gap', lambda v: v <= 3.0),
    }
    for goal, (column, ok) in checks.items():
        assert goals[goal]['seed_rig'] == seed[column]
        assert goals[goal]['field_24m'] == field[column]
        assert ok(seed[column]) and ok(field[column]) and goals[goal]['met'] == 'both'
    above = goals['≥ 10 points above baseline_pi on ±10 %']
    for sprayer, r in (('seed_rig', seed), ('field_24m', field)):
        margin = r['w10'] - table[sprayer, 'baseline_pi']['w10']
        assert above[sprayer] == pytest.approx(margin, abs=0.051) and margin >= 10.0
    assert above['met'] == 'both'
    assert 'the ideal with the known future stops at 92.8 %' in page
    assert ideal['w10'] == 92.8


def test_the_ideals_cv_range(page, table):
    eqp = indented_table(page, f'{CMD} --table --seeds 0 1 2 3 4 --valve-characteristic '
                         'equal_percentage', TABLE)
    cvs = [r['cv'] for r in list(table.values()) + eqp if r['controller'].startswith('ideal')]
    assert (min(cvs), max(cvs)) == (1.5, 4.9)
    assert "The ideal's dose CV (1.5-4.9 % in both tables)" in page


def test_the_sensitivity_sentences(page, sensitivity):
    assert {k[0] for k in sensitivity} == set(VARIANTS) and len(sensitivity) == 50
    gp = [(k, r) for k, r in sensitivity.items() if k[2] == 'gpc_preview']

    def peer(key, controller):
        return sensitivity[key[0], key[1], controller]
    assert min(r['w5'] for _, r in gp) == 91.1
    assert max(r['cv'] for _, r in gp) == 4.8
    assert max(abs(r['vol']) for _, r in gp) == 0.50
    assert max(peer(k, 'ideal_preview')['w10'] - r['w10'] for k, r in gp) == pytest.approx(2.5)
    assert min(r['w10'] - peer(k, 'baseline_pi')['w10'] for k, r in gp) == pytest.approx(19.2)
    assert min(r['w10'] for k, r in gp if k[1] == 'seed_rig') == 95.6
    assert max(r['w10'] for k, r in gp if k[1] == 'field_24m') < 95.0
    assert max(peer(k, 'ideal_preview')['w10'] for k, _ in gp if k[1] == 'field_24m') == 92.8
    assert ('within ±5 % at least\n  91.1 % (field_24m with the valve at half speed), a '
            'dose CV of at most 4.8 %, a volume\n  error of at most 0.50 %, at most 2.5 points '
            'under `ideal_preview` on ±10 % and at least\n  19.2 above `baseline_pi`; within '
            '±10 % at least 95.6 % on every seed_rig row, on no\n  field_24m row, where '
            '`ideal_preview` itself is at most 92.8 %') in page
    assert sensitivity['valve_x0.5', 'field_24m', 'gpc_preview']['w5'] == 91.1


def test_preview_and_the_gpc_never_lose_on_any_seed_of_any_row(page, sensitivity):
    margins = {c: [r for k, r in sensitivity.items() if k[2] == c]
               for c in ('gpc_preview', 'gpc')}
    assert (min(r['d5'] for r in margins['gpc_preview']),
            min(r['d10'] for r in margins['gpc_preview'])) == (8.1, 3.4)
    assert (min(r['d5'] for r in margins['gpc']), min(r['d10'] for r in margins['gpc'])) == \
        (17.3, 10.0)
    assert ('On no seed of any row does preview lose to no preview (by at least 8.1 points '
            'on ±5 %\n  and 3.4 on ±10 %) or the GPC to the baseline PI (by at least 17.3 and '
            '10.0).') in page


def test_the_refill_volume_moves_the_controller_little(page, sensitivity):
    for sprayer in ('seed_rig', 'field_24m'):
        base = sensitivity['shipped', sprayer, 'gpc_preview']
        for variant in ('refill_5ml', 'refill_20ml'):
            moved = sensitivity[variant, sprayer, 'gpc_preview']
            assert abs(moved['w5'] - base['w5']) <= 0.2 + 1e-9
            assert abs(moved['w10'] - base['w10']) <= 0.2 + 1e-9
    assert 'The refill volume moves `gpc_preview` by at most 0.2 points' in page
