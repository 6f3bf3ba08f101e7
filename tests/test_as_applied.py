"""The as-applied record: strip geometry (REP 103), doses and the metrics against hand
computations, the physical invariants, and the CSV / GeoJSON / PNG exports."""

import csv
import math

import geojson
import numpy as np
import pytest
import shapely
from shapely.geometry import shape

from sprayer_control.rate.application import flow_lpm
from sprayer_control.rate.as_applied import AsAppliedRecord, CSV_COLUMNS
from sprayer_control.rate.sections import BoomLayout

# Two 2 m sections: 4 nozzles at 0.5 m each; centres 1 m left and 1 m right.
TWO = BoomLayout((4, 4), 0.5)


def two_strips():
    """Heading east at 2 m/s (7.2 km/h) for 1 s: each section covers 2 m × 2 m = 4 m².
    Left: 2.4 l/min = 100 l/ha; right: 1.2 l/min = 50 l/ha; target 100 l/ha."""
    rec = AsAppliedRecord(TWO)
    rec.add(0.0, 0.0, 0.0, 0.0, 2.0, 1.0, [2.4, 1.2], 100.0)
    return rec


def test_dose_area_and_strip_geometry():
    rec = two_strips()
    left, right = rec.strips
    assert left.applied_lha == pytest.approx(100.0) and right.applied_lha == pytest.approx(50.0)
    assert left.area_m2 == pytest.approx(4.0) and right.area_m2 == pytest.approx(4.0)
    # Heading east: the left section (index 0) is north, y > 0; strips centred mid-travel.
    assert (left.x_m, left.y_m) == pytest.approx((1.0, 1.0))
    assert (right.x_m, right.y_m) == pytest.approx((1.0, -1.0))
    poly = shape({'type': 'Polygon', 'coordinates': [list(left.corners)]})
    assert poly.bounds == pytest.approx((0.0, 0.0, 2.0, 2.0))
    assert poly.exterior.is_ccw                      # RFC 7946's right-hand rule


def test_heading_north_puts_the_left_section_west():
    rec = AsAppliedRecord(TWO)
    rec.add(0.0, 10.0, 20.0, math.pi / 2, 1.0, 3.0, [1.0, 1.0], 50.0)
    left, right = rec.strips
    assert (left.x_m, left.y_m) == pytest.approx((9.0, 21.5))
    assert (right.x_m, right.y_m) == pytest.approx((11.0, 21.5))


def test_metrics_by_hand():
    rec = two_strips()
    # Half the area (the left strip) is on target, the right at 50 %.
    assert rec.within_pct(10.0) == pytest.approx(50.0)
    assert rec.within_pct(50.0) == pytest.approx(100.0)     # the band's edge is inside
    # Ratios 1.0 and 0.5 on equal areas: mean 0.75, std 0.25, CV 33.3 %.
    assert rec.dose_cv_pct() == pytest.approx(100.0 / 3.0)
    # Applied (2.4 + 1.2) l/min over 1 s = 0.06 l; target 100 l/ha on 8 m² = 0.08 l.
    assert rec.volume_l() == pytest.approx(0.06)
    assert rec.target_volume_l() == pytest.approx(0.08)
    assert rec.volume_error_pct() == pytest.approx(-25.0)


def test_area_weighting_and_per_section_targets():
    rec = AsAppliedRecord(BoomLayout((2, 6), 0.5))      # 1 m and 3 m sections
    v = 3.0
    q = [flow_lpm(200.0, v * 3.6, 1.0), flow_lpm(110.0, v * 3.6, 3.0)]
    rec.add(0.0, 0.0, 0.0, 0.0, v, 2.0, q, [200.0, 100.0])
    # 6 m² on target, 18 m² at +10 %: within ±5 % is 25 %, within ±10 % all of it.
    assert rec.within_pct(5.0) == pytest.approx(25.0)
    assert rec.within_pct(10.0) == pytest.approx(100.0)
    # Ratios 1.0 (weight 1) and 1.1 (weight 3): mean 1.075, var = (1·.075² + 3·.025²)/4.
    mean, var = 1.075, (0.075 ** 2 + 3 * 0.025 ** 2) / 4.0
    assert rec.dose_cv_pct() == pytest.approx(100.0 * math.sqrt(var) / mean)
    assert rec.volume_l() == pytest.approx(sum(q) * 2.0 / 60.0)


def test_off_sections_and_standstill_are_not_area():
    rec = AsAppliedRecord(TWO)
    assert rec.add(0.0, 0, 0, 0, 2.0, 1.0, [0.0, 1.2], 100.0)[0].section == 1
    assert rec.add(1.0, 2, 0, 0, 2.0, 1.0, [2.4, 1.2], 100.0,
                   section_on=[True, False])[0].section == 0
    assert len(rec) == 2 and rec.area_m2() == pytest.approx(8.0)
    rec.add(2.0, 4, 0, 0, 0.0, 1.0, [3.0, 3.0], 100.0)      # standstill: 0.1 l, no area
    assert len(rec) == 2 and rec.standstill_volume_l == pytest.approx(0.1)
    assert rec.volume_l() == pytest.approx((1.2 + 2.4) / 60.0 + 0.1)
    with pytest.raises(ValueError, match='section_flows_lpm must be 2'):
        rec.add(3.0, 0, 0, 0, 1.0, 1.0, [1.0], 100.0)
    with pytest.raises(ValueError, match='target_lha'):
        rec.add(3.0, 0, 0, 0, 1.0, 1.0, [1.0, 1.0], -5.0)
    with pytest.raises(ValueError, match='speed_m_s'):
        rec.add(3.0, 0, 0, 0, -1.0, 1.0, [1.0, 1.0], 5.0)


def test_empty_record():
    rec = AsAppliedRecord(TWO)
    assert math.isnan(rec.within_pct(5.0)) and math.isnan(rec.dose_cv_pct())
    assert rec.volume_l() == 0.0 and math.isnan(rec.volume_error_pct())


def test_total_area_is_width_times_distance():
    layout = BoomLayout((5, 6, 8, 6, 5), 0.5)          # 15 m
    rec = AsAppliedRecord(layout)
    rng = np.random.default_rng(1)
    heading, dt, x, y, distance = 0.7, 0.3, 3.0, -4.0, 0.0
    for k in range(200):
        v = rng.uniform(0.5, 4.0)
        flows = rng.uniform(0.5, 5.0, layout.count)
        rec.add(k * dt, x, y, heading, v, dt, flows, 150.0)
        x, y = x + v * dt * math.cos(heading), y + v * dt * math.sin(heading)
        distance += v * dt
    assert rec.area_m2() == pytest.approx(layout.width_m * distance, rel=1e-12)
    # The strips tile the swath: their union has the same area (no gap, no overlap).
    union = shapely.union_all([shape(f['geometry']) for f in rec.to_geojson()['features']])
    assert union.area == pytest.approx(layout.width_m * distance, rel=1e-7)


def test_csv_round_trip(tmp_path):
    rec = two_strips()
    path = tmp_path / 'as_applied.csv'
    rec.to_csv(path)
    with open(path, newline='') as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == CSV_COLUMNS and len(rows) == 2
    for row, strip in zip(rows, rec.strips):
        assert int(row['section']) == strip.section
        for col in ('t_s', 'x_m', 'y_m', 'applied_lha', 'target_lha', 'area_m2'):
            assert float(row[col]) == getattr(strip, col)


def test_geojson_round_trip(tmp_path):
    rec = two_strips()
    path = tmp_path / 'as_applied.geojson'
    rec.to_geojson(path)
    with open(path) as f:
        fc = geojson.load(f)
    assert fc.is_valid and len(fc['features']) == 2
    for feat, strip in zip(fc['features'], rec.strips):
        props = feat['properties']
        assert props['section'] == strip.section and props['t_s'] == strip.t_s
        assert props['applied_lha'] == strip.applied_lha
        assert props['target_lha'] == strip.target_lha
        assert shape(feat['geometry']).area == pytest.approx(strip.area_m2)


def test_plot_dose_map(tmp_path):
    rec = two_strips()
    for quantity in ('ratio', 'applied'):
        path = tmp_path / f'dose_{quantity}.png'
        rec.plot_dose_map(path, 'two strips', quantity=quantity)
        assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    AsAppliedRecord(TWO).plot_dose_map(tmp_path / 'empty.png')
    with pytest.raises(ValueError, match='quantity'):
        rec.plot_dose_map(tmp_path / 'x.png', quantity='depth')
