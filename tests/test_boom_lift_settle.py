"""The three sensors' lift (no gain within its slow band: a dead zone once banded) after
the boom has been moved off its target: a target change, the end of an operator's
override, a start away from the target. Closed loops on the field's boom over level
ground (sprayer_sim.loops.boom_field): the lift is linear until it has settled, so the
centre ends at its target, not wherever it was within the ±5 cm band when the lift turned
banded."""

import numpy as np
import pytest

from sprayer_sim.loops.boom_field import (Crossing, field_surface, make_boom, make_controller,
                                          STEP_S)
from sprayer_sim.loops.full_boom_loop import simulate_full_boom

#: The centre's offset from its target, settled, that the tests allow [m]: half a
#: centimetre (the sensors' 5 mm noise averaged over the last second of the run).
SETTLED_M = 0.005


def _centre(duration_s, start_m=0.7, config=None, **kwargs):
    """The mean height [m] over the centre section's nozzles in the run's last second, and
    the controller's target then [m]."""
    boom = make_boom(0, start_m)
    ctrl = make_controller('full', boom.sensor_y_m, controller_config=config)
    tr = simulate_full_boom(ctrl, boom, duration_s, **kwargs)
    last = tr.plant['t_s'] > duration_s - 1.0
    centre = np.abs(boom.nozzle_y_m) < 2.0
    return tr.plant['nozzle_m'][np.ix_(last, centre)].mean(), ctrl.target_m


def test_after_a_raise_override_the_lift_brings_the_centre_back():
    """The operator raises the lift for 8 s (0.01 m/s: the centre 7 cm up, the wings hold
    the tips) and lets go: the lift makes up the 7 cm, linear until it has settled. Taken
    as regulated, the banded lift left the centre at 0.742 m after 30 s (0.739 m after 60 s:
    the band's edge)."""
    centre, target = _centre(30.0, targets={0.0: 0.7},
                             overrides={5.0: ('lift', 'raise'), 13.0: ('lift', None)})
    assert target == 0.7
    assert centre == pytest.approx(0.7, abs=SETTLED_M)


def test_a_step_ends_at_its_target():
    """0.7 -> 0.8 m: the lift turns banded only once its deviation has stayed near zero;
    going banded 2 s after its first zero crossing left the overshoot's swing, the centre
    at 0.792 m."""
    centre, _ = _centre(30.0, targets={0.0: 0.7, 5.0: 0.8})
    assert centre == pytest.approx(0.8, abs=SETTLED_M)


@pytest.mark.parametrize('config', [None, {'band_gain': 0.02}])
def test_a_start_away_from_the_target_is_the_lifts(config):
    """The node's 1.0 m target (its parameter file, no set_target) with the boom left at
    0.7 m: the 0.3 m are a step for the lift. Banded from the start, only the excess
    beyond the band was linear: the centre at 0.962 m after 60 s at band gain 0, 0.983 m
    after 30 s at 0.02."""
    centre, target = _centre(30.0, config=config)
    assert target == 1.0
    assert centre == pytest.approx(1.0, abs=SETTLED_M)


#: The crossings of the random field [s].
RANDOM_S = 35.0


def _random_crossing():
    """The random field (seed 0) crossed at 15 km/h for :data:`RANDOM_S`, tabulated for the
    crossing's boom: for its geometry, whatever its start height, so one crossing serves
    the runs from every start."""
    return Crossing(field_surface('random', 0), 15.0, RANDOM_S, make_boom(0))


def _random_field_rmsd_after(crossing, targets, start_m, after_s=20.0):
    """The nozzles' RMSD [m] from the last target after ``after_s`` [s] on ``crossing``
    (:func:`_random_crossing`) with the three sensors' full controller, the boom started at
    ``start_m`` [m]."""
    boom = make_boom(0, start_m)
    ctrl = make_controller('full', boom.sensor_y_m)
    tr = simulate_full_boom(ctrl, boom, RANDOM_S, plant_period_s=STEP_S, targets=targets,
                            mount=crossing.mount, ground=crossing.ground)
    late = tr.plant['t_s'] > after_s
    target = targets[max(targets)]
    return float(np.sqrt(np.mean((tr.plant['nozzle_m'][late] - target) ** 2)))


def test_on_rough_ground_a_target_change_ends_in_the_band():
    """On the random field the lift's low-passed deviation keeps the ground's slow part
    and need never stay within a millimetre: after a 1.0 -> 0.9 m change at 8 s the lift
    settles linearly for at most LIFT_SETTLE_MAX_S, and from 20 s on the nozzles are as
    near the target as a crossing banded at 0.9 m from the start (within 0.5 mm). Linear
    for good, they were 4 mm further off."""
    crossing = _random_crossing()
    changed = _random_field_rmsd_after(crossing, {0.0: 1.0, 8.0: 0.9}, 1.0)
    banded = _random_field_rmsd_after(crossing, {0.0: 0.9}, 0.9)
    assert changed <= banded + 0.0005
