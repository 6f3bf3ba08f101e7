"""The boom-height loop simulated without ROS, with exactly the timing of the node graph.

Ticks of the simulated clock are the plant period. At each tick t (integer nanoseconds),
every block uses the newest input stamped strictly before t (the ``msg_defs`` rule):

* plant (every plant period): advances from the previous tick to t with the valve command
  stamped before t held, the base motion sampled at every internal step, then publishes
  the cylinder position and the true sensor height, stamped t;
* sensor (every sensor period): a ping emitted at t - latency (latency = echo round trip +
  processing) reads the newest true height stamped at or before that instant; the reading
  is published at t, stamped t (when it is produced: a stamp earlier than the publication
  would let a consumer acting at t see it or not, depending on delivery order);
* controller (every control period): uses the newest valid height reading and cylinder
  sample stamped before t and publishes the valve command stamped t.

:func:`simulate_boom_loop` runs that schedule; the graph test checks the node graph
reproduces it sample for sample.
"""

from dataclasses import dataclass, field
import math

import numpy as np

from sprayer_control.boom.supervisor import BoomSupervisor
from sprayer_control.common.conditioning import RADIATION_TYPES
from sprayer_sim.scenarios.schedule import to_ns


def latest(samples, t_ns, inclusive=False):
    """Newest (stamp, value) of a time-ordered list with stamp < t (<= t if inclusive)."""
    for stamp, value in reversed(samples):
        if stamp < t_ns or (inclusive and stamp == t_ns):
            return stamp, value
    return None


class BoomPlantStepper:
    """Advances a BoomPlant to a given time with the base motion of the scenario.

    Every internal step between the last call and the new time is taken (a late call
    catches up, at most ``max_steps`` steps); the base motion is sampled at each step.
    """

    def __init__(self, plant, motion, period_s, max_steps=100000):
        self.plant = plant
        self.motion = motion
        self.period_ns = to_ns(period_s)
        self._dt_ns = to_ns(plant.dt_s)
        self._t_ns = 0
        self._max = max_steps

    def advance(self, t_ns, voltage_v):
        """Advance from the last call to ``t_ns`` with ``voltage_v`` held; return
        (cylinder [m], sensor height [m], ground [m]) at ``t_ns``."""
        n = min(max(1, round((t_ns - self._t_ns) / self._dt_ns)), self._max)
        dt = self.plant.dt_s
        t0 = t_ns / 1e9 - n * dt
        times = t0 + dt * np.arange(n + 1)
        heave, roll, ground = self.motion.at(times)
        roll = np.broadcast_to(roll, heave.shape)
        ground = np.broadcast_to(ground, heave.shape)
        for i in range(n):
            cyl, height = self.plant.step(voltage_v, heave[i + 1], roll[i], ground[i + 1])
        self._t_ns = t_ns
        return cyl, height, float(ground[-1])


@dataclass
class BoomTrace:
    """Samples of one run.

    plant: arrays at every plant tick: t_s, height_m (true), cylinder_m, ground_m, tip_m
    (the flexible boom's displacement at the sensor, cylinder and bending, from rest);
    control: arrays at every control instant: t_s, voltage_v, setpoint_m, saturated, mode,
    height_m (the reading used, NaN when none), cylinder_ref_m;
    readings: (stamp_s, range_m) of every sensor reading.
    """

    plant: dict = field(default_factory=dict)
    control: dict = field(default_factory=dict)
    readings: list = field(default_factory=list)


def simulate_boom_loop(controller, plant, motion, sensor, duration_s, plant_period_s=0.01,
                       setpoints=None):
    """Run the cascade ``controller`` (a BoomController, or the BoomSupervisor the node runs)
    on ``plant`` (BoomPlant) crossing ``motion`` (BaseMotion), measured by ``sensor``
    (UltrasonicSensor). Every reading goes through the supervisor's conditioning as a
    ``sensor_msgs/Range`` from the expected sensor, as in the node.

    setpoints: optional {t_s: height_m} applied before the first control instant at or
    after t_s. Returns a :class:`BoomTrace`.
    """
    sup = controller if isinstance(controller, BoomSupervisor) else \
        BoomSupervisor(controller=controller)
    frame_id = sup.config['height_frame_id']
    radiation = RADIATION_TYPES[sup.config['height_radiation_type']]
    # The Range message carries float32 fields.
    min_range = float(np.float32(sensor.min_range_m))
    max_range = float(np.float32(sensor.max_range_m))
    stepper = BoomPlantStepper(plant, motion, plant_period_s)
    p_ns = stepper.period_ns
    c_ns = to_ns(sup.controller.tuning.sample_time_s)
    s_ns = to_ns(sensor.period_s)
    for period, name in ((c_ns, 'control'), (s_ns, 'sensor')):
        if period % p_ns:
            raise ValueError(f'the {name} period must be a multiple of the plant period')
    pending = sorted((to_ns(t), h) for t, h in (setpoints or {}).items())
    commands, plant_samples, readings = [], [], []
    p_rows, c_rows = [], []
    n = int(to_ns(duration_s) // p_ns)
    for k in range(1, n + 1):
        t = k * p_ns
        cmd = latest(commands, t)
        cyl, height, ground = stepper.advance(t, cmd[1] if cmd else 0.0)
        if t % s_ns == 0:
            last = latest(plant_samples, t)
            distance = last[1][1] if last else height
            ping_ns = t - to_ns(sensor.latency_s(distance))
            sample = latest(plant_samples, ping_ns, inclusive=True)
            value = sensor.ping(sample[1][1] if sample else math.nan).range_m
            # sensor_msgs/Range carries float32.
            value = float(np.float32(value))
            readings.append((t, value))
            sup.on_height(t, t, value, min_range, max_range, frame_id, radiation)
        if t % c_ns == 0:
            while pending and pending[0][0] <= t:
                sup.on_setpoint(t, pending.pop(0)[1])
            step = sup.control(t).step
            commands.append((t, step.voltage_v))
            c_rows.append((t / 1e9, step.voltage_v, step.setpoint_m, step.saturated, step.mode,
                           math.nan if step.height_m is None else step.height_m,
                           step.cylinder_ref_m))
        plant_samples.append((t, (cyl, height)))
        sup.on_cylinder(t, t, cyl)
        p_rows.append((t / 1e9, height, cyl, ground, plant.boom_m))
    return _trace(p_rows, c_rows, readings)


def _trace(p_rows, c_rows, readings):
    p = list(zip(*p_rows))
    c = list(zip(*c_rows))
    return BoomTrace(
        plant={'t_s': np.array(p[0]), 'height_m': np.array(p[1]),
               'cylinder_m': np.array(p[2]), 'ground_m': np.array(p[3]),
               'tip_m': np.array(p[4])},
        control={'t_s': np.array(c[0]), 'voltage_v': np.array(c[1]),
                 'setpoint_m': np.array(c[2]), 'saturated': np.array(c[3], bool),
                 'mode': list(c[4]), 'height_m': np.array(c[5]),
                 'cylinder_ref_m': np.array(c[6])},
        readings=[(s / 1e9, v) for s, v in readings])


def boom_figures(trace, target_m=None):
    """Figures used to compare boom-height systems, over the whole run.

    rms_error_m, max_deviation_m: of the true sensor height from the target;
    within_10cm, within_25cm: fraction of plant samples within ±0.10 / ±0.25 m;
    min_height_m: lowest true sensor height (<= 0 is ground contact);
    valve_saturated_pct: control steps with the valve command limited.
    """
    h = trace.plant['height_m']
    target = trace.control['setpoint_m'][0] if target_m is None else target_m
    err = h - target
    return {
        'rms_error_m': float(np.sqrt(np.mean(err ** 2))),
        'max_deviation_m': float(np.max(np.abs(err))),
        'within_10cm': float(np.mean(np.abs(err) <= 0.10)),
        'within_25cm': float(np.mean(np.abs(err) <= 0.25)),
        'min_height_m': float(np.min(h)),
        'valve_saturated_pct': 100.0 * float(np.mean(trace.control['saturated'])),
    }
