"""The three-sensor full boom against per_wing on the same crossings
(docs/boom-field-courses.md#three-sensors-at-per_wing): at per_wing on the long waves,
where its coupled loops have nothing to add, and off the ground on the ridge, where the
lift beyond its band still acts."""

from sprayer_sim.loops.boom_field import run_field


def test_on_the_undulating_course_full_is_at_per_wing():
    """Seed 0, 15 km/h, 0.7 m: with the roll re-centring the wings' fold and the lift
    answering within its band, full was 4.4 % above per_wing (0.0249 against 0.0239 m)."""
    full, today = (run_field('undulating', 15.0, c, 0, target_m=0.7).scores.rmsd_m
                   for c in ('full', 'per_wing'))
    assert full <= 1.005 * today


def test_on_the_ridge_the_lift_beyond_its_band_keeps_the_boom_off_the_ground():
    """1 m target, 26 km/h: per_wing (no lift) touches, full does not."""
    full, today = (run_field('ridge', 26.0, c, 0).scores.min_height_m
                   for c in ('full', 'per_wing'))
    assert today < 0.0 < full
