"""The whole field simulated: a small field sprayed with automatic and manual sections, and
``sprayer-field-run`` on it in local metres and in WGS 84."""

import dataclasses
import json
import os

import numpy as np
import pytest
from shapely.geometry import Polygon

from sprayer_control.field.geodesy import LocalFrame
from sprayer_control.rate.application import flow_lpm
from sprayer_control.rate.circuit import operating_position
from sprayer_sim.demos import field_run as cli
from sprayer_sim.loops.field_run import (ideal_coverage, run_field, section_coverage,
                                         spray_latencies_s)
from sprayer_sim.plants.sprayer import load_sprayer

#: A small field with a point-row edge (the east side slanted to the passes along x).
SMALL = Polygon([(0, 0), (50, 0), (62, 30), (0, 30)])
RATE_LHA = 200.0


@pytest.fixture(scope='module')
def runs():
    return {mode: run_field(SMALL, 'seed_rig', mode, 12.0, rate_lha=RATE_LHA, ideal=True)
            for mode in ('auto', 'manual')}


def test_area_and_volume_against_the_geometry(runs):
    for run in runs.values():
        f = run.figures
        # The raster's field area against the polygon's (0.5 m cells on a 0.165 ha field).
        assert f['area_ha'] == pytest.approx(SMALL.area / 1e4, rel=0.01)
        # What the nozzles passed against the rate over every cell sprayed, counted as often
        # as it was sprayed (inside and outside the field).
        cell = run.coverage.grid.resolution_m ** 2
        painted_ha = float(np.sum(run.coverage.counts)) * cell / 1e4
        assert f['volume_l'] == pytest.approx(RATE_LHA * painted_ha, rel=0.05)


def test_automatic_sections_overlap_less_than_the_operator(runs):
    auto, manual = runs['auto'].figures, runs['manual'].figures
    # The operator sprays the point row's extensions twice: the automatic sections do not.
    assert auto['overlap_pct'] < 0.5 * manual['overlap_pct']
    assert auto['volume_l'] < manual['volume_l']
    assert auto['section_switches'] > manual['section_switches']


def test_the_sections_coverage_without_the_plant_is_the_runs(runs):
    """section_coverage (the core's valve model on the sprayer's control instants, no
    plant) paints the very cells run_field does, in both modes."""
    for mode, run in runs.items():
        alone = section_coverage(SMALL, 'seed_rig', mode, 12.0, RATE_LHA)
        assert np.array_equal(alone.counts, run.coverage.counts), mode


def test_the_ideal_is_the_floor_of_the_automatic_sections(runs):
    """The ideal section control (the drive's own path, here 0.05 s steps) on the same field,
    plan and sections overlaps no more than the automatic one, and skips at most a little
    more (the automatic sections' period puts each switch on the sprayed side); the automatic
    sections' open is looked ahead by the valve's latency plus the line's refill (10 ml per
    nozzle at 2 l/min: 0.3 s)."""
    ideal = ideal_coverage(SMALL, 'seed_rig', 12.0, RATE_LHA, step_s=0.05).summary()
    auto = runs['auto'].figures
    assert ideal['overlap_pct'] <= auto['overlap_pct']
    assert ideal['skip_pct'] <= auto['skip_pct'] + 0.05
    spec = load_sprayer('seed_rig')
    # 200 l/ha at 12 km/h on 0.5 m: 2 l/min a nozzle fills its 10 ml in 0.3 s.
    assert spray_latencies_s(spec, RATE_LHA, 12.0) == pytest.approx(
        (spec.section_open_latency_s + 0.01 / (2.0 / 60.0), spec.section_close_latency_s))


def test_the_dose_ideal_runs_the_same_sections_on_the_same_plant(runs):
    """The whole field's dose ideal (the standard pass's, ``sprayer_sim/loops/ideal.py``)
    replays the run's section commands on the same plant: its section states are the run's
    at every instant. With the operator's whole-boom switches at one speed and one rate the
    need never changes while the boom sprays, so the causal ideal's valve stands where the
    circuit has the whole boom pass 200 l/ha at 12 km/h (second method: the circuit's own
    operating position) whenever it sprays, and every strip is on target."""
    spec = load_sprayer('seed_rig')
    on = (True,) * spec.layout.count
    x_on = operating_position(spec, flow_lpm(RATE_LHA, 12.0, spec.layout.width_m), on)
    for mode, run in runs.items():
        for name, ideal in run.result.ideal.items():
            assert np.array_equal(ideal.section_states, run.result.section_states), mode
            assert run.figures[f'{name}_within_10_pct'] == ideal.record.within_pct(10.0)
        f = run.figures
        assert f['gap_10_pts'] == pytest.approx(f['ideal_preview_within_10_pct']
                                                - f['within_10_pct'])
    causal = runs['manual'].result.ideal['ideal']
    spraying = causal.trace.open_sections == spec.layout.count
    assert causal.trace.valve_position[spraying] == pytest.approx(x_on, abs=1e-9)
    f = runs['manual'].figures
    assert f['ideal_within_10_pct'] == 100.0 and f['ideal_dose_cv_pct'] < 0.01
    assert f['ideal_preview_within_10_pct'] == 100.0


def _write_wgs84(path, polygon, frame):
    ring = [list(frame.to_wgs84(x, y)) for x, y in polygon.exterior.coords]
    with open(path, 'w', encoding='utf-8') as f:
        json.dump({'type': 'FeatureCollection', 'features': [
            {'type': 'Feature', 'properties': {},
             'geometry': {'type': 'Polygon', 'coordinates': [ring]}}]}, f)


def test_cli_reads_local_and_wgs84_and_writes_the_files(tmp_path, capsys):
    local = tmp_path / 'local.geojson'
    with open(local, 'w', encoding='utf-8') as f:
        json.dump({'type': 'Polygon', 'coordinates': [list(map(list,
                                                               SMALL.exterior.coords))]}, f)
    wgs = tmp_path / 'wgs84.geojson'
    _write_wgs84(wgs, SMALL, LocalFrame(48.1, 11.6))
    out = {}
    for name, path in (('local', local), ('wgs84', wgs)):
        args = ['--field', str(path), '--sections', 'manual', '--json']
        if name == 'local':
            args += ['--out', str(tmp_path / 'out'), '--plan-ideal']
        else:
            args += ['--no-guidance']
        assert cli.main(args) == 0
        out[name] = json.loads(capsys.readouterr().out)
    assert out['wgs84']['area_ha'] == pytest.approx(out['local']['area_ha'], rel=0.01)
    assert out['local']['saved_l'] == 0.0 and out['local']['prescription'] is False
    # With the drive's path as the guidance line by default; --no-guidance without.
    assert out['local']['guidance'] is True and out['wgs84']['guidance'] is False
    for key in ('area_ha', 'overlap_pct', 'skip_pct', 'volume_l', 'within_10_pct',
                'dose_cv_pct', 'saved_l', 'ideal_within_10_pct', 'ideal_dose_cv_pct',
                'ideal_preview_within_10_pct', 'ideal_preview_dose_cv_pct', 'gap_10_pts',
                'ideal_plan_within_10_pct', 'ideal_no_plan_within_10_pct'):
        assert key in out['local']
    names = set(os.listdir(tmp_path / 'out'))
    assert {'coverage.png', 'dose.png', 'as_applied.geojson', 'as_applied.shp',
            'as_applied_taskdata'} <= names


def test_cli_refuses_a_self_intersecting_boundary(tmp_path, capsys):
    bad = tmp_path / 'bow.geojson'
    with open(bad, 'w', encoding='utf-8') as f:
        json.dump({'type': 'Polygon', 'coordinates': [[[0, 0], [50, 30], [50, 0], [0, 30],
                                                       [0, 0]]]}, f)
    assert cli.main(['--field', str(bad), '--json']) == 2
    err = capsys.readouterr().err
    assert 'Self-intersection' in err and 'bow.geojson' in err


def test_cli_reads_a_shapefile_and_an_isoxml_task(tmp_path, capsys):
    from sprayer_control.rate.farm_files import FieldBoundary, write_prescription
    from sprayer_control.rate.prescription import PrescriptionMap
    frame = LocalFrame(48.1, 11.6)
    # The field as one zone at 180 l/ha: its boundary and its prescription.
    pmap = PrescriptionMap.from_zones([(tuple(SMALL.exterior.coords), 180.0)])
    shp = write_prescription(pmap, str(tmp_path / 'field.shp'), frame, 'shapefile')
    iso = write_prescription(pmap, str(tmp_path / 'task'), frame, 'isoxml',
                             boundary=FieldBoundary(SMALL, frame))
    out = {}
    for name, path in (('shapefile', shp), ('isoxml', iso)):
        assert cli.main(['--field', str(path), '--sections', 'manual', '--json']) == 0, name
        out[name] = json.loads(capsys.readouterr().out)
        assert out[name]['area_ha'] == pytest.approx(SMALL.area / 1e4, rel=0.01), name
        assert out[name]['prescription'] is True, name
    # The volume at 180 l/ha, not the 200 l/ha default, on both.
    assert out['isoxml']['volume_l'] == pytest.approx(out['shapefile']['volume_l'], rel=0.02)
    assert out['shapefile']['volume_l'] < 0.95 * 200.0 * SMALL.area / 1e4 * (
        1.0 + out['shapefile']['overlap_pct'] / 100.0 + out['shapefile']['outside_pct'] / 100.0)


def test_the_sections_step_at_the_nodes_period_and_the_rate_loop_at_the_sprayers(
        monkeypatch):
    """The field run steps the section core every 0.1 s, the section_controller node's
    default period, and the rate loop every 0.3 s, the sprayer's; the plant's valves get
    each section command at the instant it was issued (before: the sections stepped with the
    rate loop, every 0.3 s, a metre of travel at 12 km/h between their decisions), and the
    rate loop each command with its own stamp."""
    from sprayer_control.rate.section_control import SECTION_CONTROL_PARAMS, SectionControl
    from sprayer_control.rate.supervisor import RateSupervisor
    from sprayer_sim.loops import field_run
    from sprayer_sim.plants.sprayer import SprayerPlant
    node = next(p.default for p in SECTION_CONTROL_PARAMS if p.name == 'sample_time_s')
    assert node == pytest.approx(0.1)
    steps, controls, commands = [], [], []
    step, control, command = (SectionControl.step, field_run.control_step,
                              SprayerPlant.command_sections)

    def spy_step(self, t_s, *args, **kwargs):
        steps.append(t_s)
        return step(self, t_s, *args, **kwargs)

    def spy_control(sup, t_ns, *args, **kwargs):
        controls.append(t_ns * 1e-9)
        return control(sup, t_ns, *args, **kwargs)

    def spy_command(self, states, t_s=None):
        commands.append(t_s)
        return command(self, states, t_s)

    def spy_sections(self, now_ns, stamp_ns, states):
        stamps.append(stamp_ns * 1e-9)
        return on_sections(self, now_ns, stamp_ns, states)

    stamps, on_sections = [], RateSupervisor.on_sections
    monkeypatch.setattr(SectionControl, 'step', spy_step)
    monkeypatch.setattr(field_run, 'control_step', spy_control)
    monkeypatch.setattr(RateSupervisor, 'on_sections', spy_sections)
    monkeypatch.setattr(SprayerPlant, 'command_sections', spy_command)
    rect = Polygon([(0, 0), (40, 0), (40, 20), (0, 20)])
    run = field_run.run_field(rect, 'seed_rig', 'auto', 12.0, rate_lha=RATE_LHA)
    n = len(controls)
    assert n == len(run.result.section_states) and n > 50
    assert controls == pytest.approx(0.3 * np.arange(1, n + 1))
    assert steps == pytest.approx(0.1 * np.arange(1, 3 * n + 1))
    assert set(np.round(steps, 6)) <= set(np.round([c for c in commands if c is not None], 6))
    # The rate loop is handed each command stamped when it was issued, as the node
    # receives the section controller's messages.
    assert stamps == pytest.approx(steps)


def test_valves_faster_than_the_gap_between_the_periods_are_refused():
    """A command of a section instant reaches the plant at the next rate instant, up to
    0.3 - 0.1 s after it was issued: a valve that has acted by then would switch late."""
    fast = dataclasses.replace(load_sprayer('seed_rig'), section_open_latency_s=0.1)
    with pytest.raises(ValueError, match=r'section valve latencies \(open 0.1 s, close .* '
                                         r'below 0.2 s'):
        run_field(Polygon([(0, 0), (60, 0), (60, 30), (0, 30)]), fast)
