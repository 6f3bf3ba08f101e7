"""The full boom on simulated time: full_boom_plant, one ultrasonic_sensor per sensor,
full_boom_controller, sim_clock.

The mount still over flat ground and a target step (config/full_boom_sim.yaml); sensor i
runs in ``<namespace>/boom_sensor_<i+1>`` with its seed i and the frame id the controller
expects of it (``sensor_frame_ids`` of the controller's file). The plant's and the
controller's ``sensor_y_m`` must name as many sensors. The launch ends when the scenario
is done; where tf2_ros is installed, /tf_static places the boom and the sensors
(sprayer_sim.frames). ``ros2 launch sprayer_control full_boom_sim.launch.py -s`` lists the
arguments; docs/launch.md says more.
"""

import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from msg_defs import boom_sensor_namespace
from sprayer_control.boom.full_supervisor import FULL_BOOM_SUPERVISOR_PARAMS
from sprayer_control.ros.launch_args import AUTO_PREFIX, FRAME_PREFIX_HELP, frame_prefix
from sprayer_sim.frames import file_values, full_boom_transforms
from sprayer_sim.harness.launch_actions import end_with_scenario, static_transform_publishers
from sprayer_sim.plants.full_boom_rig import FULL_BOOM_PLANT_PARAMS

PACKAGE = 'sprayer_control'


def _config(name):
    """The installed config/<name> of the package."""
    return PathJoinSubstitution([FindPackageShare(PACKAGE), 'config', name])


def _param_file(context, argument):
    """The path the launch argument names; a path that is not a file stops the launch."""
    path = LaunchConfiguration(argument).perform(context)
    if not os.path.isfile(path):
        raise RuntimeError(f'{argument}:={path} is not a parameter file')
    return path


def _sensors(controller, plant):
    """The frame ids of the sensors (the controller's), checked against the plant's count."""
    ids, controller_y = controller['sensor_frame_ids'], controller['sensor_y_m']
    plant_y = plant['sensor_y_m']
    if not len(ids) == len(controller_y) == len(plant_y):
        raise RuntimeError(f'the controller has {len(controller_y)} sensors and '
                           f'{len(ids)} frame ids, the plant {len(plant_y)} sensors')
    return list(ids)


def _nodes(context):
    controller_file = _param_file(context, 'full_boom_file')
    sim_file = _param_file(context, 'full_boom_sim_file')
    plant = file_values(sim_file, 'full_boom_plant', FULL_BOOM_PLANT_PARAMS)
    ids = _sensors(file_values(controller_file, 'full_boom_controller',
                               FULL_BOOM_SUPERVISOR_PARAMS), plant)
    namespace = LaunchConfiguration('namespace')
    frames = {'frame_prefix': frame_prefix(context)}
    clock = Node(package='sprayer_control', executable='sim_clock', name='sim_clock',
                 namespace=namespace, parameters=[sim_file], output='screen')
    sensors = [
        Node(package='sprayer_control', executable='ultrasonic_sensor', name='ultrasonic_sensor',
             namespace=[namespace, '/' + boom_sensor_namespace(i)],
             parameters=[sim_file, {'seed': i, 'frame_id': frame_id}, frames], output='screen')
        for i, frame_id in enumerate(ids)]
    return [
        Node(package='sprayer_control', executable='full_boom_plant', name='full_boom_plant',
             namespace=namespace, parameters=[sim_file, frames], output='screen'),
        *sensors,
        Node(package='sprayer_control', executable='full_boom_controller',
             name='full_boom_controller', namespace=namespace,
             parameters=[controller_file, sim_file, frames], output='screen'),
        clock,
        *static_transform_publishers(
            full_boom_transforms(plant, ids, frames['frame_prefix']), namespace),
        end_with_scenario(clock, context),
    ]


def generate_launch_description():
    """Arguments: namespace, full_boom_file, full_boom_sim_file, frame_prefix."""
    return LaunchDescription([
        DeclareLaunchArgument(
            'namespace', default_value='',
            description='Namespace of every node and topic, the sensors in '
                        '<namespace>/boom_sensor_<i> (/clock and /diagnostics stay global).'),
        DeclareLaunchArgument(
            'full_boom_file', default_value=_config('full_boom.yaml'),
            description='full_boom_controller parameters (sensors, loops, gains).'),
        DeclareLaunchArgument(
            'full_boom_sim_file', default_value=_config('full_boom_sim.yaml'),
            description='full_boom_plant, ultrasonic_sensor and sim_clock parameters and '
                        'use_sim_time.'),
        DeclareLaunchArgument(
            'frame_prefix', default_value=AUTO_PREFIX, description=FRAME_PREFIX_HELP),
        OpaqueFunction(function=_nodes),
    ])
