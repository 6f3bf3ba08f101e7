"""Where the simulated boom and its height sensors are: the static transforms of the sims.

The Range messages name their sensor's frame (``frame_id``); RViz and Foxglove's 3D panel
place them only if ``/tf_static`` links that frame to the others. The transforms come from
the same parameters the plant nodes simulate with (the plant's geometry, the sensors'
frame ids), the boom at its nominal pose (cylinders at 0). No ROS here: the launch files
turn each :class:`StaticTransform` into a tf2_ros ``static_transform_publisher``.

Frames (REP 103, REP 105): ``base_link`` on the ground under the middle of the rear axle,
x forward, y left, z up; ``boom`` the boom's frame, x forward, y left, z up, at the wing
pivot (single wing: ``boom_plant``) or at the middle of the nozzle line (full boom:
``full_boom_plant``, whose mount is still: ``boom`` is above ``base_link``); each sensor's
frame at the sensor, its x axis along the beam (sensor_msgs/Range), pointing down. The
plants' lateral positions are > 0 to the right, REP 103's y to the left.
"""

from dataclasses import dataclass
import math

import yaml

from sprayer_control.common.params import from_file_value, prefixed

BASE_FRAME = 'base_link'
BOOM_FRAME = 'boom'
#: A Range frame's x axis is its beam: pitched +90 deg about y, x points down.
BEAM_DOWN_RPY = (0.0, math.pi / 2, 0.0)


@dataclass(frozen=True)
class StaticTransform:
    """``child``'s pose in ``parent``: translation ``xyz_m`` [m], then fixed-axis roll, pitch,
    yaw ``rpy_rad`` [rad]."""

    parent: str
    child: str
    xyz_m: tuple
    rpy_rad: tuple = (0.0, 0.0, 0.0)

    def arguments(self):
        """The command line of tf2_ros's ``static_transform_publisher`` (Jazzy's options)."""
        values = zip(('--x', '--y', '--z', '--roll', '--pitch', '--yaw'),
                     tuple(self.xyz_m) + tuple(self.rpy_rad))
        return [s for name, v in values for s in (name, repr(float(v)))] + [
            '--frame-id', self.parent, '--child-frame-id', self.child]


def boom_transforms(plant, sensor_frame_id, frame_prefix=''):
    """The single-wing boom: ``base_link`` -> ``boom`` (the wing pivot) -> the sensor.

    plant: ``boom_plant``'s parameters (``boom_offset_m``, ``pivot_y_m``, ``height0_m``,
    ``sensor_lever_m``); sensor_frame_id: the ultrasonic sensor's ``frame_id``;
    frame_prefix: the nodes' ``frame_prefix``, put before every frame.
    """
    base, boom, sensor = (prefixed(frame_prefix, f)
                          for f in (BASE_FRAME, BOOM_FRAME, sensor_frame_id))
    return [
        StaticTransform(base, boom,
                        (-plant['boom_offset_m'], -plant['pivot_y_m'], plant['height0_m'])),
        StaticTransform(boom, sensor, (0.0, -plant['sensor_lever_m'], 0.0), BEAM_DOWN_RPY),
    ]


def full_boom_transforms(plant, sensor_frame_ids, frame_prefix=''):
    """The full boom: ``base_link`` -> ``boom`` (the middle of the nozzle line) -> each
    sensor, ``look_ahead_m`` ahead of the nozzle line at its ``sensor_y_m``.

    plant: ``full_boom_plant``'s parameters; sensor_frame_ids: one per sensor, in the
    plant's order (the controller's ``sensor_frame_ids``); frame_prefix: the nodes'
    ``frame_prefix``, put before every frame. Raises ValueError when the counts differ.
    """
    ys = tuple(plant['sensor_y_m'])
    if len(ys) != len(sensor_frame_ids):
        raise ValueError(f'{len(sensor_frame_ids)} sensor frame ids for the plant\'s '
                         f'{len(ys)} sensors')
    base, boom = prefixed(frame_prefix, BASE_FRAME), prefixed(frame_prefix, BOOM_FRAME)
    return [StaticTransform(base, boom, (0.0, 0.0, plant['height0_m']))] + [
        StaticTransform(boom, prefixed(frame_prefix, frame_id), (plant['look_ahead_m'], -y, 0.0),
                        BEAM_DOWN_RPY)
        for frame_id, y in zip(sensor_frame_ids, ys)]


def file_values(path, node, specs):
    """``node``'s parameters as a parameter file gives them: the ``/**/<node>`` section of
    the YAML file ``path`` (as config/*.yaml key them) over the defaults of ``specs``;
    names not in ``specs`` (use_sim_time) are left out."""
    with open(path) as fh:
        doc = yaml.safe_load(fh) or {}
    given = (doc.get(f'/**/{node}') or {}).get('ros__parameters') or {}
    values = {s.name: s.default for s in specs}
    for spec in specs:
        if given.get(spec.name) is not None:
            value = from_file_value(spec, given[spec.name])
            spec.check(value)
            values[spec.name] = value
    return values
