"""Flow plant and flowmeter models."""

import numpy as np
import pytest
from scipy import signal

from sprayer_control.flow.model import PolyModel, PolySimulator, SEED_FLOW_MODEL
from sprayer_sim.plants.flow import FLOW_PLANT_PARAMS, flow_rig_from_config, FlowPlant
from sprayer_sim.sensors.flowmeter import Flowmeter


def test_seed_model_poles():
    poles = np.sort(SEED_FLOW_MODEL.poles().real)
    np.testing.assert_allclose(poles, [-0.2925, 0.7608, 0.9987], atol=1e-4)


def test_plant_matches_scipy_dlsim():
    """Second method: scipy's discrete LTI simulation of B/A with the same input."""
    rng = np.random.default_rng(2)
    u = rng.uniform(-80, 80, size=200)
    plant = FlowPlant()
    y = [plant.step(v) for v in u]        # y(k) after u(k-1) held over the sample
    # B(z^-1)/A(z^-1) times z^4/z^4: polynomials in z for scipy.
    sys = signal.dlti(np.trim_zeros(SEED_FLOW_MODEL.b, 'f'),
                      np.concatenate([SEED_FLOW_MODEL.a, [0.0]]), dt=0.3)
    _, y_ref = signal.dlsim(sys, u)
    # plant.step(u[k]) returns y(k+1), the output after u[k] was held for one sample.
    np.testing.assert_allclose(y[:-1], y_ref.ravel()[1:], atol=1e-9)


def test_plant_saturates_the_duty():
    a, b = FlowPlant(), FlowPlant()
    for _ in range(30):
        ya = a.step(250.0)
        yb = b.step(100.0)
    assert ya == pytest.approx(yb)
    with pytest.raises(ValueError, match='finite'):
        a.step(float('nan'))


def test_simulator_with_delay_shifts_the_response():
    m = PolyModel((1.0, -0.5), (0.0, 1.0), 0, 0.1)
    md = m.with_delay(2)
    s, sd = PolySimulator(m), PolySimulator(md)
    y = [s.step(1.0) for _ in range(10)]
    yd = [sd.step(1.0) for _ in range(10)]
    np.testing.assert_allclose(yd[2:], y[:-2])
    assert yd[:2] == [0.0, 0.0]


def test_flowmeter_range_behaviour():
    m = Flowmeter()
    assert (m.measure(50.0).flow_lpm, m.measure(50.0).status) == (50.0, 'ok')
    assert (m.measure(130.0).flow_lpm, m.measure(130.0).status) == (100.0, 'above_range')
    assert (m.measure(3.0).flow_lpm, m.measure(3.0).status) == (3.0, 'below_range')
    assert m.measure(-2.0).flow_lpm == 0.0
    cut = Flowmeter(below_range='zero')
    assert (cut.measure(3.0).flow_lpm, cut.measure(3.0).status) == (0.0, 'below_range')


def test_flowmeter_noise_is_zero_mean_white_and_reproducible():
    a = Flowmeter(noise_std_lpm=0.5, seed=4)
    b = Flowmeter(noise_std_lpm=0.5, seed=4)
    ra = np.array([a.measure(20.0).flow_lpm for _ in range(20000)]) - 20.0
    rb = np.array([b.measure(20.0).flow_lpm for _ in range(20000)]) - 20.0
    np.testing.assert_array_equal(ra, rb)
    assert abs(ra.mean()) < 0.02
    assert ra.std() == pytest.approx(0.5, rel=0.03)
    lag1 = np.corrcoef(ra[:-1], ra[1:])[0, 1]
    assert abs(lag1) < 0.03


@pytest.mark.parametrize('kwargs, reason', [
    (dict(min_lpm=10.0, max_lpm=5.0), 'range'),
    (dict(below_range='clamp'), 'below_range'),
    (dict(noise_std_lpm=-1.0), 'noise'),
])
def test_flowmeter_validation(kwargs, reason):
    with pytest.raises(ValueError, match=reason):
        Flowmeter(**kwargs)


def test_rig_from_config_uses_the_parameter_names():
    plant, meter = flow_rig_from_config({'flowmeter_noise_std_lpm': 0.2, 'u_limit_pct': 50.0})
    assert plant.u_limit_pct == 50.0 and meter.noise_std_lpm == 0.2
    assert {s.name for s in FLOW_PLANT_PARAMS} >= {'model_a', 'model_b', 'sample_time_s'}
    with pytest.raises(ValueError, match='unknown parameter'):
        flow_rig_from_config({'flowmeter_noise': 1.0})
