"""The boom loop on simulated time: boom_plant, ultrasonic_sensor, boom_controller, sim_clock.

Seed 001's contour-ridge crossing (config/boom_sim.yaml): sim_clock publishes /clock and runs
the loop in lock step; the launch ends when the crossing is done. Where tf2_ros is
installed, /tf_static places the boom and the sensor (sprayer_sim.frames).
``ros2 launch sprayer_control boom_sim.launch.py -s`` lists the arguments; docs/launch.md
says more.
"""

import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from sprayer_control.ros.launch_args import AUTO_PREFIX, FRAME_PREFIX_HELP, frame_prefix
from sprayer_sim.frames import boom_transforms, file_values
from sprayer_sim.harness.launch_actions import end_with_scenario, static_transform_publishers
from sprayer_sim.plants.boom import BOOM_PLANT_PARAMS
from sprayer_sim.sensors.ultrasonic import ULTRASONIC_PARAMS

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


def _nodes(context):
    boom_file = _param_file(context, 'boom_file')
    sim_file = _param_file(context, 'boom_sim_file')
    tuning = LaunchConfiguration('boom_tuning_file').perform(context)
    tuning = [_param_file(context, 'boom_tuning_file')] if tuning else []
    namespace = LaunchConfiguration('namespace')
    clock = Node(package='sprayer_control', executable='sim_clock', name='sim_clock',
                 namespace=namespace, parameters=[sim_file], output='screen')
    frame_id = file_values(sim_file, 'ultrasonic_sensor', ULTRASONIC_PARAMS)['frame_id']
    frames = {'frame_prefix': frame_prefix(context)}
    transforms = boom_transforms(file_values(sim_file, 'boom_plant', BOOM_PLANT_PARAMS),
                                 frame_id, frames['frame_prefix'])
    return [
        Node(package='sprayer_control', executable='boom_plant', name='boom_plant',
             namespace=namespace, parameters=[sim_file], output='screen'),
        Node(package='sprayer_control', executable='ultrasonic_sensor', name='ultrasonic_sensor',
             namespace=namespace, parameters=[sim_file, frames], output='screen'),
        Node(package='sprayer_control', executable='boom_controller', name='boom_controller',
             namespace=namespace, parameters=[boom_file, sim_file, *tuning, frames],
             output='screen'),
        clock,
        *static_transform_publishers(transforms, namespace),
        end_with_scenario(clock, context),
    ]


def generate_launch_description():
    """Arguments: namespace, boom_file, boom_sim_file, boom_tuning_file, frame_prefix."""
    return LaunchDescription([
        DeclareLaunchArgument(
            'namespace', default_value='',
            description='Namespace of every node and topic (/clock and /diagnostics stay '
                        'global).'),
        DeclareLaunchArgument(
            'boom_file', default_value=_config('boom.yaml'),
            description='boom_controller parameters (the cascade and its gains).'),
        DeclareLaunchArgument(
            'boom_sim_file', default_value=_config('boom_sim.yaml'),
            description='boom_plant, ultrasonic_sensor and sim_clock parameters (the field '
                        'crossing) and use_sim_time.'),
        DeclareLaunchArgument(
            'boom_tuning_file', default_value='',
            description='Extra boom_controller parameters loaded last, e.g. the gains '
                        'sprayer-tune-boom --out writes; empty: none.'),
        DeclareLaunchArgument(
            'frame_prefix', default_value=AUTO_PREFIX, description=FRAME_PREFIX_HELP),
        OpaqueFunction(function=_nodes),
    ])
