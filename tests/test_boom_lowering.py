"""The full controller's lowering restrictor (``lowering_share``): the lift and the wings
lower at most at that share of their flow's speed, the roll and every raise keep the
flow's; on the five-sensor layout it keeps the boom off seed 001's ridge at the 1 m
target, which the shipped five-sensor settings touch at 26 km/h (docs/boom-field-courses.md)."""

import numpy as np
import pytest

from sprayer_control.boom.full_controller import FullBoomController
from sprayer_control.boom.model import BoomHydraulics
from sprayer_sim.loops.boom_field import run_field

TS_NS = 10_000_000


def _high(config, heights, steps=100):
    """The three sensors at ``heights`` [m] (the target 1 m), the cylinders at 0: the
    commands (steps, 4) [V] and the last FullBoomStep."""
    full = FullBoomController(config)
    out = []
    for k in range(1, steps + 1):
        t = k * TS_NS
        for i, h in enumerate(heights):
            full.on_echoes(i, t - 1, t - 1, h)
        full.on_cylinders(t - 1, t - 1, [0.0] * 4)
        out.append(full.control(t).voltages_v)
    return np.array(out), full.last


def test_the_lift_and_the_wings_lower_at_the_share_of_their_flows_speed():
    """Hand computation: the lowering speed limit is the valve's flow over the annulus
    (BoomHydraulics), the command's bound that speed times the share over the speed gain;
    the roll (tilted by nothing here) is not bounded, nor any raise. Without the share
    the lift and the wings ask more than the half (the flow alone bounds them)."""
    limits = BoomHydraulics()
    gain = FullBoomController().loops[0].tuning.speed_gain_m_s_v
    # The whole boom 0.5 m high is the lift's; the tips 0.5 m high the wings'.
    for loops, heights in (((0,), [1.5, 1.5, 1.5]), ((2, 3), [1.5, 1.0, 1.5])):
        half, step = _high({'lowering_share': 0.5}, heights)
        full, _ = _high({}, heights)
        for k in loops:
            bound = -0.5 * limits.cylinders[k].speed_down_m_s / gain
            assert half[:, k].min() == pytest.approx(bound, rel=1e-12)
            assert full[:, k].min() < bound
            assert step.steps[k].saturated and step.steps[k].limit in ('speed', 'stroke')
        if loops == (0,):
            lift = half
    # Lift: 0.386 m/s down at 60 l/min through the annulus, half of it 0.193 m/s.
    assert -lift[:, 0].min() * gain == pytest.approx(0.5 * 60.0 / 60000 /
                                                     (np.pi / 4 * (0.07 ** 2 - 0.04 ** 2)))
    # The boom 0.4-0.5 m low: the lift raises, and the wings' small
    # answer to the lift's move stays within the bound: the same commands.
    low, _ = _high({'lowering_share': 0.5}, [0.6, 0.5, 0.6])
    high, _ = _high({}, [0.6, 0.5, 0.6])
    assert low[:, 0].max() > 0.0
    np.testing.assert_array_equal(low, high)


def test_the_anti_windup_takes_the_restricted_speed_as_the_limit():
    """While the command is held at the restrictor's bound the integrator does not wind
    down: with the boom back on target after 1 s of lowering, the share's loops command
    no more lowering than the unrestricted loops do."""
    for share in (0.5, 1.0):
        full = FullBoomController({'lowering_share': share})
        for k in range(1, 101):
            t = k * TS_NS
            for i in range(3):
                full.on_echoes(i, t - 1, t - 1, 1.5)
            full.on_cylinders(t - 1, t - 1, [0.0] * 4)
            full.control(t)
        assert full.loops[0].tuning.cylinder_speed_down_m_s == pytest.approx(
            share * BoomHydraulics().cylinders[0].speed_down_m_s)
        t += TS_NS
        for i in range(3):
            full.on_echoes(i, t - 1, t - 1, 1.0)
        full.on_cylinders(t - 1, t - 1, [0.0] * 4)
        v = full.control(t).voltages_v
        if share < 1.0:
            restricted = v
        else:
            assert np.all(restricted[[0, 2, 3]] >= v[[0, 2, 3]] - 1e-12)


@pytest.mark.parametrize('share, touches', ((1.0, True), (0.5, False)))
def test_five_sensors_on_the_ridge_at_26_kmh_keep_off_the_ground_lowering_at_half(
        share, touches):
    """Seed 0, the 1 m target: the shipped five-sensor settings touch (the wing and the lift
    lower into the ridge the sensors have not yet seen); lowering at half the flow's speed
    the boom stays off it."""
    r = run_field('ridge', 26.0, 'full', 0, layout='five',
                  controller_config={'lowering_share': share})
    assert (r.contact_m.min() <= 0.0) == touches


def test_an_operators_lower_is_bounded_by_the_restrictor_too():
    """The restrictor is on the lowering line: an operator's 'lower' on the lift, ramped
    faster than half the flow's speed (manual_speed_m_s 0.5 m/s), is commanded at most at the
    bound; without the share it asks more."""
    limits = BoomHydraulics()
    gain = FullBoomController().loops[0].tuning.speed_gain_m_s_v
    bound = -0.5 * limits.cylinders[0].speed_down_m_s / gain

    def lowered(config):
        full = FullBoomController({'manual_speed_m_s': 0.5, **config})
        full.override('lift', 'lower')
        out = []
        for k in range(1, 101):
            t = k * TS_NS
            for i in range(3):
                full.on_echoes(i, t - 1, t - 1, 1.5)
            full.on_cylinders(t - 1, t - 1, [0.0] * 4)
            out.append(full.control(t).voltages_v[0])
        return np.array(out), full.last.steps[0].mode

    half, mode = lowered({'lowering_share': 0.5})
    assert mode == 'manual'
    assert half.min() == pytest.approx(bound, rel=1e-12)
    assert lowered({})[0].min() < bound
