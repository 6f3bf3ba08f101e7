"""Roll sensing by two IMUs (centre frame and chassis): the sensor model against its
definition, the controller's IMU roll measurement, and the IMU roll loop with biased IMUs
on the side slope."""

import math

import numpy as np
import pytest

from sprayer_control.boom.full_controller import FullBoomController
from sprayer_sim.loops.boom_field import (Crossing, field_surface, make_boom, make_controller,
                                          SIDE_SLOPE)
from sprayer_sim.loops.full_boom_loop import simulate_full_boom
from sprayer_sim.sensors.imu import ImuRollSensor


def test_imu_bias_and_noise_as_defined():
    """20000 readings of a known roll: the mean error is the bias (within 4 standard
    errors), the scatter the noise's standard deviation (within 3 %)."""
    imu = ImuRollSensor(bias_rad=0.01, noise_std_rad=0.002, seed=4)
    roll = 0.3 * np.sin(np.arange(20000) * 0.01)
    err = np.array([imu.read(r) for r in roll]) - roll
    assert abs(err.mean() - 0.01) < 4 * 0.002 / math.sqrt(err.size)
    assert err.std(ddof=1) == pytest.approx(0.002, rel=0.03)
    exact = ImuRollSensor(bias_rad=-0.02, noise_std_rad=0.0)
    assert exact.read(0.1) == pytest.approx(0.08)
    with pytest.raises(ValueError):
        ImuRollSensor(noise_std_rad=-1.0)


def test_controller_imu_roll_mode_and_slope_filter():
    """The roll mode from the IMUs: half width times (frame roll - the chassis roll through
    a first-order filter of slope_filter_s); None when stale, implausible refused."""
    c = FullBoomController({'roll_sensing': 'imu', 'slope_filter_s': 1.0})
    assert c.imu_roll_mode(0) is None
    assert c.on_imu('chassis', 0, 0, 0.0) is None
    assert c.on_imu('chassis', 0, 10**9, 0.1) is None        # 1 s later, one tau
    assert c.on_imu('frame', 0, 10**9, 0.05) is None
    # Readings stamped at the instant wait for the next one (the msg_defs timing rule).
    assert c.imu_roll_mode(10**9) is None
    slope = 0.1 * (1.0 - math.exp(-1.0))
    assert c.imu_roll_mode(10**9 + 1) == pytest.approx(12.0 * (0.05 - slope), rel=1e-12)
    assert c.on_imu('frame', 0, 10**9, 0.06) is not None      # not newer
    assert c.imu_roll_mode(10**9 + int(0.2e9)) is None       # older than imu_hold_s
    assert c.on_imu('frame', 0, 2 * 10**9, math.nan) is not None
    assert c.on_imu('frame', 0, 2 * 10**9, 1.0) is not None  # 57 deg: not plausible
    assert FullBoomController().imu_roll_mode(10**9) is None  # ultrasonic: never


@pytest.mark.parametrize('biases', [(0.0, 0.0), (math.radians(0.5), math.radians(-0.5))])
def test_imu_roll_loop_holds_the_frame_to_the_slope_within_the_bias(biases):
    """On the 7 % side slope at 26 km/h, 30 s (the slope reached at 5.5 s), the IMU-aided
    roll brings the centre frame to the chassis' roll, off by the IMUs' bias difference: at
    the end |φ - ψ - (b_chassis - b_frame)| < 3 mrad (0.04 m at the tip)."""
    b_frame, b_chassis = biases
    surface = field_surface('side_slope')
    duration = 30.0
    ends = {}
    for sensing in ('imu',):
        boom = make_boom(0, 0.7)
        crossing = Crossing(surface, 26.0, duration, boom)
        ctrl = make_controller('full', boom.sensor_y_m, roll_sensing=sensing)
        imus = {'frame': ImuRollSensor(b_frame, seed=1), 'chassis': ImuRollSensor(
            b_chassis, seed=2)} if sensing == 'imu' else None
        simulate_full_boom(ctrl, boom, duration, plant_period_s=0.01, targets={0.0: 0.7},
                           mount=crossing.mount, ground=crossing.ground, imus=imus)
        psi = crossing.mount(duration)[1]
        ends[sensing] = boom.roll_rad - psi
    assert psi == pytest.approx(-SIDE_SLOPE, rel=0.1)   # the CG height leans it further
    assert abs(ends['imu'] - (b_chassis - b_frame)) < 3e-3


def test_node_takes_the_imus_roll_when_told():
    """full_boom_controller subscribes boom/frame_imu and chassis/imu with roll_sensing imu
    (not by default), and reads the roll of the orientation quaternion."""
    import rclpy
    from rclpy.context import Context

    import msg_defs
    from sprayer_control.nodes.full_boom_controller import (FullBoomControllerNode,
                                                            roll_of_quaternion)
    from sprayer_sim.harness.graph import pick_domain_id
    roll = 0.2
    assert roll_of_quaternion(math.sin(roll / 2), 0.0, 0.0, math.cos(roll / 2)) == \
        pytest.approx(roll)
    # roll 0.1 after a yaw of 1 rad, q_yaw q_roll (Z-Y-X): the roll is still 0.1
    cy, sy, cr, sr = math.cos(0.5), math.sin(0.5), math.cos(0.05), math.sin(0.05)
    assert roll_of_quaternion(cy * sr, sy * sr, sy * cr, cy * cr) == pytest.approx(0.1)
    imu_topics = {msg_defs.BOOM_FRAME_IMU.name, msg_defs.CHASSIS_IMU.name}
    for value, expected in (('imu', imu_topics), ('heights', set())):
        context = Context()
        rclpy.init(args=['--ros-args', '-p', f'roll_sensing:={value}'], context=context,
                   domain_id=pick_domain_id())
        try:
            node = FullBoomControllerNode(context=context)
            names = {s.topic_name.lstrip('/') for s in node.subscriptions}
            assert names & imu_topics == expected
            node.destroy_node()
        finally:
            rclpy.try_shutdown(context=context)
