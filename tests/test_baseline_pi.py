"""The baseline normalised PI (AOG_RC style): dead band, brake point, integral caps, sign,
PWM limits, and the closed loop on the seed flow plant."""

import numpy as np
import pytest

from sprayer_control.common.params import defaults, markdown_table
from sprayer_control.rate.baseline_pi import BASELINE_PI_PARAMS, NormalisedPi
from sprayer_sim.plants.flow import FlowPlant

P_ONLY = dict(ki=0.0)


def test_defaults_are_valid_and_documented():
    pi = NormalisedPi()
    assert pi.config == defaults(BASELINE_PI_PARAMS)
    assert '`kp`' in markdown_table(BASELINE_PI_PARAMS)
    with pytest.raises(ValueError, match='unknown parameter'):
        NormalisedPi(dict(kd=1.0))
    with pytest.raises(ValueError, match='pwm_min_pct'):
        NormalisedPi(dict(pwm_min_pct=50.0, pwm_max_pct=40.0))


def test_sign_below_target_opens():
    pi = NormalisedPi(P_ONLY)
    assert pi.step(15.0, 10.0, 0.3) > 0.0
    pi.reset()
    assert pi.step(15.0, 20.0, 0.3) < 0.0


def test_dead_band_gives_zero_and_clears_the_integral():
    pi = NormalisedPi(dict(dead_band_pct=2.0, ki=100.0))
    pi.step(10.0, 9.5, 0.3)                              # 5 %: integrates
    assert pi.integral_pct > 0.0
    assert pi.step(10.0, 9.85, 0.3) == 0.0              # 1.5 % < 2 %
    assert pi.integral_pct == 0.0
    assert pi.step(10.0, 10.2, 0.3) == 0.0              # the band is two-sided


def test_brake_point_reduces_the_gain():
    pi = NormalisedPi(dict(P_ONLY, kp=100.0, brake_point_pct=25.0, slow_adjust_pct=30.0,
                           dead_band_pct=0.0))
    # 30 % error, beyond the brake point: the full gain.
    assert pi.step(10.0, 7.0, 0.3) == pytest.approx(30.0)
    # 20 % error, inside it: 30 % of the gain.
    assert pi.step(10.0, 8.0, 0.3) == pytest.approx(100.0 * 0.3 * 0.2)


def test_error_is_clipped_to_the_target_and_duty_to_pwm_limits():
    pi = NormalisedPi(dict(P_ONLY, kp=80.0, pwm_max_pct=60.0))
    assert pi.step(10.0, 0.0, 0.3) == pytest.approx(60.0)           # 80 % -> max 60 %
    assert pi.step(10.0, 100.0, 0.3) == pytest.approx(-60.0)        # error clipped to -1
    pi = NormalisedPi(dict(P_ONLY, kp=100.0, pwm_min_pct=5.0, dead_band_pct=1.0,
                           brake_point_pct=0.0))
    assert pi.step(10.0, 9.8, 0.3) == pytest.approx(2.0 + 5.0)      # the minimum added
    assert pi.step(10.0, 10.3, 0.3) == pytest.approx(-(3.0 + 5.0))
    assert pi.step(10.0, 9.95, 0.3) == 0.0                          # dead band: no minimum


def test_integral_change_per_step_and_total_are_capped():
    pi = NormalisedPi(dict(kp=0.0, ki=1000.0, max_integral_step_pct=0.5,
                           integral_limit_pct=2.0, dead_band_pct=0.0,
                           integral_band_pct=50.0))
    steps = [pi.step(10.0, 8.0, 0.3) for _ in range(8)]
    # ki · e · dt = 1000 · 0.2 · 0.3 = 60 % a step, capped at 0.5 %; total at 2 %.
    np.testing.assert_allclose(steps, [0.5, 1.0, 1.5, 2.0, 2.0, 2.0, 2.0, 2.0])
    # Beyond the integral band the integral is cleared.
    assert pi.step(10.0, 2.0, 0.3) == 0.0 and pi.integral_pct == 0.0


def test_integral_is_cleared_when_the_error_changes_sign():
    pi = NormalisedPi(dict(kp=0.0, ki=10.0, dead_band_pct=0.0))
    for _ in range(5):
        pi.step(10.0, 9.0, 0.3)
    assert pi.integral_pct > 0.0
    out = pi.step(10.0, 11.0, 0.3)
    assert out < 0.0 and pi.integral_pct == pytest.approx(-10.0 * 0.1 * 0.3)


def test_no_target_holds_the_valve():
    pi = NormalisedPi()
    pi.step(10.0, 9.0, 0.3)
    assert pi.step(0.0, 9.0, 0.3) == 0.0 and pi.integral_pct == 0.0
    with pytest.raises(ValueError, match='measured_lpm'):
        pi.step(10.0, float('nan'), 0.3)
    with pytest.raises(ValueError, match='dt_s'):
        pi.step(10.0, 1.0, 0.0)


def test_fixed_error_scale_makes_the_gain_absolute():
    pi = NormalisedPi(dict(P_ONLY, kp=100.0, brake_point_pct=0.0, dead_band_pct=0.0,
                           error_scale_lpm=20.0))
    # 2 l/min short is 0.1 of 20 l/min at any target: 10 %.
    assert pi.step(5.0, 3.0, 0.3) == pytest.approx(10.0)
    assert pi.step(40.0, 38.0, 0.3) == pytest.approx(10.0)


def closed_loop(target_lpm, seconds, config=None):
    """The seed flow plant under the PI with the loop's one-sample delay (the controller at
    t_k sees the flow of t_(k-1))."""
    plant = FlowPlant()
    pi = NormalisedPi(config)
    ts = plant.sample_time_s
    measured, flows, duties = 0.0, [], []
    for _ in range(int(round(seconds / ts))):
        duty = pi.step(target_lpm, measured, ts)
        measured = plant.step(duty)
        flows.append(measured)
        duties.append(duty)
    return ts, np.array(flows), np.array(duties)


def test_closed_loop_reaches_15_lpm_without_sustained_oscillation():
    ts, flows, duties = closed_loop(15.0, 60.0)
    outside = np.flatnonzero(np.abs(flows - 15.0) > 0.05 * 15.0)
    settle_s = (outside[-1] + 1) * ts
    assert settle_s < 12.0                               # ~9 s; full duty ramps 3.2 l/min/s
    assert flows.max() < 15.0 * 1.05                     # no overshoot past the band
    # After settling the valve never reverses (no hunting); over the last 30 s the flow
    # stays within ±3 % (the plant's slow leak against the dead band: a small sawtooth).
    assert np.all(duties[outside[-1] + 1:] >= 0.0)
    tail = flows[int(30.0 / ts):]
    assert np.all(np.abs(tail - 15.0) <= 0.03 * 15.0)
    assert tail.max() - tail.min() < 0.02 * 15.0
