"""The ideal of a field pass (a valve limited only by its travel rate) against a hand
computation: a step in the need of a known size, the ramp the valve's full speed makes of
it, and the dose error of that ramp."""

import dataclasses

import numpy as np
import pytest

from sprayer_control.rate.application import flow_lpm
from sprayer_sim.loops.ideal import horizon_pass, map_slope, planned_path
from sprayer_sim.loops.rate_loop import pass_instants, pass_setup, run_field_pass
from sprayer_sim.plants.sprayer import flow_split, load_sprayer, operating_position
from sprayer_sim.scenarios.field_pass import FieldPass

# The seed rig with a motor that reaches its speed at once, so the plunger moves exactly
# Ts / full travel (0.3 / 7 s) of its travel in every sample at full duty.
SPEC = dataclasses.replace(load_sprayer('seed_rig'), valve_motor_lag_s=0.0)
ON = (True,) * 4
W, V_KMH, TS = 7.0, 10.0, 0.3
V = V_KMH / 3.6
D = TS / SPEC.valve_full_travel_s          # travel per sample at full speed
STEPS = 6                                  # the step in the need takes 6 samples of travel
K_STEP = 40                                # the boom line enters the zone at t = 12 s
SLIVER_M = 1e-3                            # ... just before 12 s, so 12 s sees the new rate


def q_at(x):
    """The nozzles' flow at valve position ``x``, every section open (the static map)."""
    return flow_split(SPEC, x, ON).nozzle_flow_lpm


X_A = operating_position(SPEC, flow_lpm(200.0, V_KMH, W), ON)
X_B = X_A - STEPS * D
R_B = q_at(X_B) * 600.0 / (V_KMH * W)      # the zone's rate: exactly STEPS samples away
AREA = W * V * TS                          # one interval's strip [m²]


def step_pass():
    x_zone = V * K_STEP * TS - SLIVER_M
    return FieldPass(((0.0, V_KMH), (24.0, V_KMH)), (), ON,
                     zones=((x_zone, -50.0, 1e4, 50.0, R_B),), rate_lha=200.0)


def q_mean(x0, x1):
    """The nozzles' mean flow over an interval in which the valve moves at a constant speed
    from ``x0`` to ``x1``: the plant's sum over its 30 sub-steps, each at the position it
    starts from [l/min]."""
    n = SPEC.substeps
    return sum(q_at(x0 + (x1 - x0) * i / n) for i in range(n)) / n


def dose_error_m2(positions):
    """The dose error [m²] of the pass with the valve at ``positions`` at the instants 0, 1,
    ..., by hand: each interval k (ending at instant k) lays its mean flow, against 200
    l/ha before the step, R_B after it, and both on the interval that ends at the step
    (the zone's sliver at R_B): Σ |Q_k / Q* - 1| · area."""
    total = 0.0
    sliver = SLIVER_M * W
    for k in range(1, len(positions)):
        q = q_mean(positions[k - 1], positions[k])
        if k < K_STEP:
            total += abs(q / q_at(X_A) - 1.0) * AREA
        elif k == K_STEP:
            total += (abs(q / q_at(X_A) - 1.0) * (AREA - sliver)
                      + abs(q / q_at(X_B) - 1.0) * sliver)
        else:
            total += abs(q / q_at(X_B) - 1.0) * AREA
    return total


@pytest.fixture(scope='module')
def passes():
    fp = step_pass()
    return {c: run_field_pass(SPEC, c, scenario=fp, initial_speed_kmh=V_KMH)
            for c in ('ideal', 'ideal_preview')}


def test_the_causal_ideal_ramps_at_full_speed_from_the_step(passes):
    r = passes['ideal']
    x = r.trace.valve_position
    # At rest at x_A until the instant that sees the zone (12 s), then d per sample down
    # to x_B, reached 6 samples later, and held.
    k = K_STEP - 1                                      # trace row of t = 12 s
    assert x[:k + 1] == pytest.approx(X_A, abs=1e-9)
    assert x[k + 1:k + STEPS + 1] == pytest.approx(X_A - D * np.arange(1, STEPS + 1),
                                                   abs=1e-9)
    assert x[k + STEPS:] == pytest.approx(X_B, abs=1e-9)
    # The dose error by hand: the ramp's six intervals against R_B (each at the mean flow of
    # its stretch of the ramp) and the sliver of the zone the interval before 12 s covers
    # at 200 l/ha.
    hand = dose_error_m2(np.concatenate([[X_A], x]))
    assert r.record.dose_error_m2() == pytest.approx(hand, rel=1e-6)
    ramp = np.concatenate([np.full(K_STEP + 1, X_A), X_A - D * np.arange(1, STEPS + 1),
                           np.full(len(x) - K_STEP - STEPS, X_B)])
    assert dose_error_m2(ramp) == pytest.approx(hand, rel=1e-6)


def test_the_known_future_ideal_is_the_best_ramp_and_halves_the_error(passes):
    # The known future: the full-speed ramp placed where it costs least. Its cost to
    # first order, by hand over every start s: each interval k weighs |p_k - x*_k| by the
    # static map's slope over the rate (before the step at x_A and 200, after at x_B).
    w_a, w_b = map_slope(SPEC, X_A, ON) / 200.0, map_slope(SPEC, X_B, ON) / R_B
    n = 80
    x_star = np.where(np.arange(1, n + 1) <= K_STEP, X_A, X_B)
    weights = np.where(np.arange(1, n + 1) <= K_STEP, w_a, w_b)

    def ramp(s):
        k = np.arange(1, n + 1)
        return np.clip(X_A - (k - s) * D, X_B, X_A)

    costs = {s: float(np.sum(weights * np.abs(ramp(s) - x_star))) for s in range(1, 60)}
    best = min(costs, key=costs.get)
    path, objective = planned_path(x_star, weights, X_A, D)
    assert objective == pytest.approx(costs[best], rel=1e-6)
    # It starts 2 or 3 samples before the step (half the 6 samples of travel).
    assert K_STEP - best in (2, 3)
    r = passes['ideal_preview']
    assert r.trace.valve_position == pytest.approx(ramp(best), abs=1e-9)
    # Its dose error by hand, the valve on the best ramp.
    hand = dose_error_m2(np.concatenate([[X_A], ramp(best)]))
    assert r.record.dose_error_m2() == pytest.approx(hand, rel=1e-6)
    # About half the causal ideal's (the continuum's 1/2; 0.51 here).
    assert r.record.dose_error_m2() < 0.55 * passes['ideal'].record.dose_error_m2()


def test_the_horizon_ideal_is_the_known_future_or_the_causal_one_by_what_it_knows():
    # The fourth section closes at 12 s (the valve must close a little for the other three
    # on the seed rig's inline valves). Re-planned at every instant over its horizon
    # (23.3 s of travel and one: longer than the move), the ideal that knows the switches
    # ahead lands on the whole pass's known-future path (the move centred on the switch),
    # and the one that learns a switch only when it takes effect on the causal ideal's (the
    # move from the switch): two other methods, the same positions at every instant.
    on = (True,) * 4
    fp = FieldPass(((0.0, V_KMH), (24.0, V_KMH)), ((12.0, (True, True, True, False)),), on)
    spec, fp, need = pass_setup(SPEC, scenario=fp)
    n = pass_instants(spec, fp)
    peers = {c: run_field_pass(SPEC, c, scenario=fp, initial_speed_kmh=V_KMH)
             for c in ('ideal', 'ideal_preview')}
    states = peers['ideal'].section_states
    moved = {}
    for known, peer in ((None, 'ideal_preview'), (0, 'ideal')):
        r = horizon_pass(spec, fp, need, n, 200.0, V_KMH, None, states, known)
        assert r.trace.valve_position == pytest.approx(peers[peer].trace.valve_position,
                                                       abs=1e-9), peer
        assert r.record.dose_error_m2() == pytest.approx(
            peers[peer].record.dose_error_m2(), rel=1e-9)
        moved[peer] = int(np.flatnonzero(np.diff(r.trace.valve_position) < -1e-6)[0])
    switch = int(np.flatnonzero(np.diff(r.trace.open_sections))[0])
    # The known future moves over the interval that ends at the switch, the causal one after.
    assert moved['ideal_preview'] <= switch < moved['ideal']


def test_every_pass_reports_the_ideal_next_to_the_controller():
    r = run_field_pass('seed_rig', 'gpc', duration_s=40.0, ideal=True)
    f = r.figures
    for key in ('ideal_within_5_pct', 'ideal_within_10_pct', 'ideal_dose_cv_pct',
                'ideal_preview_within_5_pct', 'ideal_preview_within_10_pct', 'gap_10_pts'):
        assert np.isfinite(f[key]), key
    assert f['gap_10_pts'] == pytest.approx(f['ideal_within_10_pct'] - f['within_10_pct'])
    # The ideal carries no controller's lag: it is at least as good on the same pass.
    assert f['ideal_within_10_pct'] >= f['within_10_pct']


def documented_rows(path):
    """{(sprayer, controller): (±5, ±10, gap or None)} of the first field-pass table in
    ``path``."""
    rows = {}
    for line in path.read_text().splitlines():
        cells = line.split()
        if len(cells) == 12 and cells[0] in ('seed_rig', 'field_24m'):
            rows.setdefault((cells[0], cells[1]), (
                float(cells[2]), float(cells[3]), None if cells[11] == '-' else float(cells[11])))
    return rows


def test_the_documented_sentences_are_what_the_tables_say(repo):
    # docs/rate.md: "On ±10 % gpc_preview is 0.4 points under the ideal with the known
    # future on the seed rig and 0.6 on field_24m; gpc is 2.7 and 5.7 under the causal
    # ideal, the baseline PI 18.4 and 18.7. Preview is above no preview and the GPC above
    # the PI on both sprayers." Every controller is under the ideal with its knowledge.
    rows = documented_rows(repo / 'docs' / 'rate.md')
    said = {'seed_rig': (0.4, 2.7, 18.4), 'field_24m': (0.6, 5.7, 18.7)}
    for sprayer, gaps in said.items():
        got = tuple(rows[(sprayer, c)][2] for c in ('gpc_preview', 'gpc', 'baseline_pi'))
        assert got == pytest.approx(gaps, abs=0.05) and min(got) >= 0.0, (sprayer, got)
        w10 = [rows[(sprayer, c)][1] for c in ('gpc_preview', 'gpc', 'baseline_pi')]
        assert w10[0] > w10[1] > w10[2], (sprayer, w10)
    # docs/field-pass.md: field_24m's known-future ideal on ±10 % stops short of 95 %, the
    # return leg's 8.1 % of the area laid 12.5 % off on both halves of the boom.
    rows = documented_rows(repo / 'docs' / 'field-pass.md')
    assert 100.0 - 8.1 < rows[('field_24m', 'ideal_preview')][1] < 95.0
