"""Honest scoring of the dose: each strip against the prescription under it, each interval
booked with the section states that held during it, and the rate one regulating valve is
commanded under a zone's edge (the open width's area-weighted target). Hand-computed."""

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import pytest

from sprayer_control.rate.application import flow_lpm, refill_distance_m
from sprayer_control.rate.as_applied import AsAppliedRecord
from sprayer_control.rate.circuit import operating_position
from sprayer_control.rate.prescription import PrescriptionMap
from sprayer_control.rate.sections import BoomLayout
from sprayer_control.rate.supervisor import RateSupervisor
from sprayer_sim.loops.rate_loop import book_interval, run_field_pass, start_plant
from sprayer_sim.plants.sprayer import load_sprayer
from sprayer_sim.scenarios.field_pass import FieldPass, LeadSchedule, standard_pass

# Two 2 m sections: centres 1 m left and 1 m right of the boom's centre.
TWO = BoomLayout((4, 4), 0.5)
# 150 l/ha north of y = 0.5 m, 200 elsewhere.
EDGE = PrescriptionMap.from_zones([([(-50, 0.5), (50, 0.5), (50, 50), (-50, 50)], 150.0)],
                                  default_rate_lha=200.0)


def test_a_strip_across_a_zone_edge_is_scored_on_each_side():
    # East at 2 m/s (7.2 km/h) for 1 s: the left strip (y 0..2 m, 4 m²) has 1 m² at 200
    # and 3 m² at 150 l/ha; the right strip (y -2..0, 4 m²) is all at 200. Both sections
    # lay 150 l/ha (3.6 l/min on 2 m at 7.2 km/h).
    q = flow_lpm(150.0, 7.2, 2.0)
    rec = AsAppliedRecord(TWO, EDGE)
    left, right = rec.add(0.0, 0.0, 0.0, 0.0, 2.0, 1.0, [q, q])
    assert left.target_lha == pytest.approx((1.0 * 200.0 + 3.0 * 150.0) / 4.0)
    assert right.target_lha == pytest.approx(200.0)
    # On target: the left strip's 3 m² in the zone; 25 % under: its 1 m² and the right
    # strip's 4 m². Within ±10 %: 3 of 8 m².
    assert rec.within_pct(10.0) == pytest.approx(100.0 * 3.0 / 8.0)
    assert rec.within_pct(30.0) == pytest.approx(100.0)
    assert rec.target_volume_l() == pytest.approx((200.0 + 3 * 150.0 + 4 * 200.0) / 1e4)
    assert rec.dose_error_m2() == pytest.approx(0.25 * 5.0)
    with pytest.raises(ValueError, match='target_lha must be None'):
        rec.add(1.0, 2.0, 0.0, 0.0, 2.0, 1.0, [q, q], 150.0)


def test_the_valve_is_commanded_the_open_widths_area_weighted_rate():
    # The seed rig's 7 m boom (4-3-3-4 nozzles) heading east with its left section (4
    # nozzles, y 1.5..3.5 m) in a 150 l/ha zone, the other 5 m at 200: one valve must pass
    # what 150 on 2 m and 200 on 5 m need, (150·2 + 200·5) · 8 / 600 l/min at 8 km/h.
    zone = PrescriptionMap.from_zones([([(-50, 1.5), (50, 1.5), (50, 9), (-50, 9)], 150.0)],
                                      default_rate_lha=200.0)
    sup = RateSupervisor({'speed_source': 'simulated', 'simulated_speed_kmh': 8.0},
                         prescription=zone)
    t = 300_000_000
    sup.on_pose(0, 0, 0.0, 0.0, 0.0)
    step = sup.control(t)
    assert step.target.flow_lpm == pytest.approx((150.0 * 2 + 200.0 * 5) * 8.0 / 600.0)
    assert step.target.rate_lha == pytest.approx((4 * 150.0 + 10 * 200.0) / 14.0)
    # With the left section closed the open width is all at 200.
    sup.on_sections(t, t, (False, True, True, True))
    step = sup.control(2 * t)
    assert step.target.rate_lha == pytest.approx(200.0)
    assert step.target.flow_lpm == pytest.approx(200.0 * 8.0 * 5.0 / 600.0)


@dataclass
class Sample:
    """The part of a plant sample the booking reads."""

    section_states: tuple
    section_flow_lpm: tuple


def test_an_interval_is_booked_with_the_states_that_held_during_it():
    # East at 7.2 km/h (2 m/s). Over [0, 0.3] s the right section opens at 0.1 s (commanded
    # at -0.2 s with a 0.3 s latency) and the left stays closed.
    fp = FieldPass(((0.0, 7.2), (10.0, 7.2)), (), (False, False))
    rec = AsAppliedRecord(TWO)
    before = Sample((False, False), (0.0, 0.0))
    after = Sample((False, True), (0.0, 2.4))
    pieces = book_interval(rec, fp, 0.0, 0.3, before, after, (None, (True, 0.1)), 0.01,
                           100.0)
    assert pieces == 2
    (strip,) = rec.strips
    # Open from 0.1 s: 0.2 s at 2 m/s over 2 m = 0.8 m², starting 0.2 m along.
    assert strip.section == 1 and strip.area_m2 == pytest.approx(0.8)
    assert strip.t_s == pytest.approx(0.1)
    assert min(x for x, _ in strip.corners) == pytest.approx(0.2)
    assert rec.volume_l() == pytest.approx(2.4 * 0.2 / 60.0)
    # Closing at 0.45 s within [0.3, 0.6]: booked for 0.15 s at its flow before the close.
    before, after = after, Sample((False, False), (0.0, 0.0))
    book_interval(rec, fp, 0.3, 0.6, before, after, (None, (False, 0.45)), 0.01, 100.0)
    assert rec.strips[-1].area_m2 == pytest.approx(2.0 * 0.15 * 2.0)
    assert rec.volume_l() == pytest.approx(2.4 * (0.2 + 0.15) / 60.0)
    # Given what the nozzles passed over the interval (the plant's integral), the booked
    # flows are scaled to it: here 0.01 l over the 0.2 s the section sprayed, 3 l/min.
    rec3 = AsAppliedRecord(TWO)
    book_interval(rec3, fp, 0.0, 0.3, Sample((False, False), (0.0, 0.0)),
                  Sample((False, True), (0.0, 2.4)), (None, (True, 0.1)), 0.01, 100.0, 0.01)
    assert rec3.volume_l() == pytest.approx(0.01)
    assert rec3.strips[0].applied_lha == pytest.approx(600.0 * 3.0 / (7.2 * 2.0))
    # A switch due at the interval's end held for none of it: nothing booked.
    rec2 = AsAppliedRecord(TWO)
    book_interval(rec2, fp, 0.0, 0.3, Sample((False, False), (0.0, 0.0)),
                  Sample((True, False), (2.4, 0.0)), ((True, 0.3), None), 0.01, 100.0)
    assert len(rec2) == 0


def test_the_sections_are_commanded_ahead_by_latency_and_refill():
    # The standard pass opens every section at 3 s, at the end of the ramp from 0 to 8 km/h
    # over 3 s (v = 8 / 3.6 / 3 t m/s). The lines take 10 ml per nozzle, 1 m of travel at
    # 200 l/ha over 0.5 m (10 000 V / (R s)); the boom is 1 m short of where it is at 3 s
    # at t with 9 - t² = 2 * 3 * 3.6 / 8, t = sqrt(6.3) = 2.510 s. Less the opening
    # latency (0.3 s, 0.6 s), at the last 0.3 s instant at or before: 2.1 s, 1.8 s. The
    # headland's close at 98 s goes out its latency before, at the first instant at or
    # after: 97.8 s, 97.5 s.
    assert refill_distance_m(0.01, 200.0, 0.5) == pytest.approx(1.0)
    assert refill_distance_m(0.0, 200.0, 0.5) == 0.0
    for name, opened, closed in (('seed_rig', 2.1, 97.8), ('field_24m', 1.8, 97.5)):
        spec = load_sprayer(name)
        fp = standard_pass(spec.layout, spec.nozzle)
        events = LeadSchedule(spec, fp, 200.0).section_events
        assert events[0][0] == pytest.approx(opened) and all(events[0][1])
        assert events[1][0] == pytest.approx(closed) and not any(events[1][1])
    # Without the refill the valves open at the planned 3 s (commanded at 2.7 s) and the
    # first strip starts there.
    spec = dataclasses.replace(load_sprayer('seed_rig'), refill_l_per_nozzle=0.0)
    result = run_field_pass(spec, 'gpc', duration_s=5.0)
    assert min(s.t_s for s in result.record.strips) == pytest.approx(3.0)


def test_with_the_look_ahead_the_refill_lays_no_dry_strip_on_the_pass():
    # The seed rig's lines refill before the planned opening (within one period of it) and
    # the nozzles spray from there: no strip of the standard pass is dry.
    result = run_field_pass('seed_rig', 'ideal', duration_s=5.0)
    strips = result.record.strips
    assert 3.0 - 0.3 <= min(s.t_s for s in strips) <= 3.0
    assert all(s.applied_lha > 0.0 for s in strips)
    assert result.trace.nozzle_lpm[np.isclose(result.trace.t_s, 3.0)][0] > 0.0


def test_the_pass_starts_with_the_meter_settled_as_the_sprayer_stood():
    # The valve where 8 km/h at 200 l/ha needs it over the whole boom (18.67 l/min), every
    # section closed since before the start: the seed rig's inline boom passes nothing, so
    # the meter reads 0 (not the 18.67 l/min it would settle at with them open).
    spec = load_sprayer('seed_rig')
    fp = standard_pass(spec.layout, spec.nozzle)
    plant = start_plant(spec, fp, 200.0, 8.0)
    assert plant.section_states == (False,) * 4
    assert plant.sample.meter_lpm == 0.0 and plant.sample.nozzle_flow_lpm == 0.0
    assert plant.valve_position == pytest.approx(
        operating_position(spec, flow_lpm(200.0, 8.0, 7.0), (True,) * 4))
    assert plant.step(0.0).meter_lpm == 0.0


def test_a_refilling_line_is_dry_only_where_the_plan_sprays():
    # East at 2 m/s over [0, 0.3] s: the right section opens at 0.1 s, its line is full at
    # 0.2 s, and the plan (the nozzles' schedule) has it on from 0.15 s. [0.1, 0.15]: the
    # line refills where the plan does not spray, nothing booked; [0.15, 0.2]: a dry strip
    # (0.05 s * 2 m/s * 2 m = 0.2 m² at 0 l/ha); [0.2, 0.3]: sprayed (0.4 m²), all of the
    # interval's 0.01 l on it.
    plan = FieldPass(((0.0, 7.2), (10.0, 7.2)), ((0.15, (False, True)),), (False, False))
    rec = AsAppliedRecord(TWO)
    book_interval(rec, plan, 0.0, 0.3, Sample((False, False), (0.0, 0.0)),
                  Sample((False, True), (0.0, 2.4)), (None, (True, 0.1)), 0.01, 100.0,
                  0.01, (False, False), (None, 0.2), plan)
    dry, wet = rec.strips
    assert (dry.t_s, dry.area_m2, dry.applied_lha) == (pytest.approx(0.15),
                                                       pytest.approx(0.2), 0.0)
    assert (wet.t_s, wet.area_m2) == (pytest.approx(0.2), pytest.approx(0.4))
    assert rec.volume_l() == pytest.approx(0.01)
    # A closed section where the plan sprays is a dry strip too (a skip counts).
    rec = AsAppliedRecord(TWO)
    book_interval(rec, plan, 0.3, 0.6, Sample((False, False), (0.0, 0.0)),
                  Sample((False, False), (0.0, 0.0)), (None, None), 0.01, 100.0, 0.0,
                  (False, False), (None, None), plan)
    (skip,) = rec.strips
    assert skip.section == 1 and skip.applied_lha == 0.0
    assert skip.area_m2 == pytest.approx(0.3 * 2.0 * 2.0)


def test_without_a_plan_a_refilling_line_is_booked_nothing():
    # The same interval as above with a section controller deciding (no plan): the
    # coverage map has the ground the refilling line leaves dry, the record only what was
    # sprayed: [0.2, 0.3] s, 0.4 m² with the interval's 0.01 l; no 0 l/ha strip.
    fp = FieldPass(((0.0, 7.2), (10.0, 7.2)), (), (False, False))
    rec = AsAppliedRecord(TWO)
    book_interval(rec, fp, 0.0, 0.3, Sample((False, False), (0.0, 0.0)),
                  Sample((False, True), (0.0, 2.4)), (None, (True, 0.1)), 0.01, 100.0,
                  0.01, (False, False), (None, 0.2))
    (wet,) = rec.strips
    assert (wet.t_s, wet.area_m2) == (pytest.approx(0.2), pytest.approx(0.4))
    assert wet.applied_lha > 0.0 and rec.volume_l() == pytest.approx(0.01)


def test_a_line_that_fills_and_closes_between_two_samples_is_booked_its_own_volume():
    # East at 2 m/s over [0, 0.3] s, no plan. The left section is open at 0 s with its
    # line refilling (no flow at the sample), full at 0.05 s, closed at 0.25 s (no flow at
    # the sample either); the right one opens at 0.29 s with its line full. Each passes
    # 2.4 l/min while it sprays, 100 l/ha on 2 m at 7.2 km/h: the left 0.008 l on
    # 0.2 s * 2 m/s * 2 m = 0.8 m², the right 0.0004 l on 0.04 m². Booked from the samples
    # alone, the left strip was 0 l/ha and all 0.0084 l went on the right's 0.04 m²
    # (2100 l/ha): one sliver that took the seed rig's dose CV on the demo field from 5 % to
    # 9.5 %.
    fp = FieldPass(((0.0, 7.2), (10.0, 7.2)), (), (False, False))
    rec = AsAppliedRecord(TWO)
    book_interval(rec, fp, 0.0, 0.3, Sample((True, False), (0.0, 0.0)),
                  Sample((False, True), (0.0, 2.4)), ((False, 0.25), (True, 0.29)), 0.01,
                  100.0, 0.0084, (True, False), (0.05, 0.29), None, (0.008, 0.0004))
    left, right = rec.strips
    assert (left.section, left.t_s, left.area_m2) == (0, pytest.approx(0.05),
                                                      pytest.approx(0.8))
    assert (right.section, right.t_s, right.area_m2) == (1, pytest.approx(0.29),
                                                         pytest.approx(0.04))
    assert left.applied_lha == pytest.approx(100.0)
    assert right.applied_lha == pytest.approx(100.0)
    assert rec.volume_l() == pytest.approx(0.0084)


def test_the_24m_return_leg_along_the_zone_edge_is_scored_against_both_rates():
    # field_24m's return leg runs west with the boom's centre on the zone's edge (y = 24 m,
    # the leg at 23.996 m; from 2 s after it enters the zone at 132.6 s): the left half of
    # the boom (south) under 150, the right half under 200, and one valve lays one dose on
    # both: the area-weighted 175 l/ha, 12.5 % off either way. Scored against the rate
    # under the boom's centre (150), the right half's dose would pass as on target at 150.
    result = run_field_pass('field_24m', 'ideal')
    x0, _, x1, _, _ = result.scenario.zones[0]
    leg = [s for s in result.record.strips
           if 134.5 < s.t_s < 140.0 and x0 + 1.0 < s.x_m < x1 - 1.0]
    inside = [s for s in leg if s.y_m < 24.0]
    outside = [s for s in leg if s.y_m > 24.0]
    assert len(inside) == len(outside) > 0
    assert all(s.target_lha == pytest.approx(150.0) for s in inside)
    assert all(s.target_lha == pytest.approx(200.0, abs=0.1) for s in outside)
    assert all(s.applied_lha == pytest.approx(175.0, rel=0.01) for s in leg)


def test_an_open_section_that_passes_nothing_lays_a_dry_strip():
    # A section reported open with no flow (its line refilling) covers its strip at 0 l/ha:
    # the area counts, outside every band; one reported off covers nothing.
    rec = AsAppliedRecord(TWO)
    dry, wet = rec.add(0.0, 0.0, 0.0, 0.0, 2.0, 1.0, [0.0, 2.4], 100.0, [True, True])
    assert dry.applied_lha == 0.0 and dry.area_m2 == pytest.approx(4.0)
    assert rec.within_pct(10.0) == pytest.approx(50.0)
    assert len(rec.add(1.0, 2.0, 0.0, 0.0, 2.0, 1.0, [0.0, 2.4], 100.0,
                       [False, True])) == 1


def test_a_line_full_from_the_intervals_first_sub_step_is_booked_all_of_it():
    # East at 2 m/s over [0.3, 0.6] s, no plan: the left section's line is refilling at
    # 0.3 s and full from the first sub-step, its fill time on the plant's sub-step clock
    # a rounding before 0.3 s; both sections pass 2.4 l/min (100 l/ha on 2 m at 7.2 km/h)
    # over the whole interval, 0.024 l. Each strip is 0.3 s * 2 m/s * 2 m = 1.2 m² at
    # 100 l/ha. Taken for not filled, the left strip was booked nothing and its 0.012 l went
    # on the right one (200 l/ha): at every reopening whose refill ends on a control
    # instant (10 ml per nozzle at 2 l/min is 0.3 s, the seed rig's sample time).
    fp = FieldPass(((0.0, 7.2), (10.0, 7.2)), (), (True, True))
    rec = AsAppliedRecord(TWO)
    book_interval(rec, fp, 0.3, 0.6, Sample((True, True), (0.0, 2.4)),
                  Sample((True, True), (2.4, 2.4)), (None, None), 0.01, 100.0, 0.024,
                  (True, False), (math.nextafter(0.3, 0.0), 0.1), None, (0.012, 0.012))
    left, right = rec.strips
    for strip in (left, right):
        assert strip.t_s == pytest.approx(0.3)
        assert strip.area_m2 == pytest.approx(1.2)
        assert strip.applied_lha == pytest.approx(100.0)
    assert rec.volume_l() == pytest.approx(0.024)
