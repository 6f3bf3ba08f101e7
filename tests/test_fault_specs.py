"""Fault specifications: parsing, the FaultSchedule and the demos' checks before running."""

import pytest

from sprayer_sim.faults import Fault, FaultSchedule, parse_fault


# --- the fault specification ---------------------------------------------------------

def test_fault_specs_parse_and_reject_with_a_reason():
    f = parse_fault('dead_zone@0-60:5', 'flow_plant')
    assert f == Fault('dead_zone', 0.0, 60.0, 5.0) and str(f) == 'dead_zone@0-60:5'
    assert FaultSchedule(['stale@1-2', 'garbage@1.5-3'], 'flow_plant').active(1.6).keys() == \
        {'stale', 'garbage'}
    for text, reason in (('stale', 'expected'), ('dropout@1-2', 'no fault'),
                         ('stale@3-2', 'start < end'), ('dead_zone@0-1', 'needs a value'),
                         ('stale@1-2-3', 'must be numbers'), ('stale@1e-2', 'must be numbers'),
                         ('stale@0-1:5', 'takes no value'), (None, 'expected')):
        with pytest.raises(ValueError, match=reason):
            parse_fault(text, 'flow_plant')
    assert parse_fault('stale@1e1-2e1', 'flow_plant') == Fault('stale', 10.0, 20.0)
    with pytest.raises(ValueError, match='no node'):
        parse_fault('stale@0-1', 'sprayer')
    with pytest.raises(ValueError, match='a list'):
        FaultSchedule('stale@0-1', 'flow_plant')


@pytest.mark.parametrize('main, args', [
    ('flow', ['--faults', 'stale@1-2-3']), ('boom', ['--sensor-faults', 'stuck_valve@1-2']),
    ('boom', ['--plant-faults', 'dead_zone@1-2'])])
def test_the_demos_refuse_a_bad_fault_before_running(main, args, capsys):
    from sprayer_sim.demos import boom_demo, flow_demo
    with pytest.raises(SystemExit) as exc:
        {'flow': flow_demo, 'boom': boom_demo}[main].main(args)
    assert exc.value.code == 2 and 'fault' in capsys.readouterr().err
