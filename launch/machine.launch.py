"""The controllers on the machine: flow_controller and boom_controller, on wall time.

They read the machine's flowmeter, ultrasonic sensor and cylinder on the msg_defs topics and
drive its valves. ``ros2 launch sprayer_control machine.launch.py -s`` lists the arguments;
docs/launch.md says more.
"""

import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from sprayer_control.ros.launch_args import frame_prefix, MACHINE_PREFIX, MACHINE_PREFIX_HELP

PACKAGE = 'sprayer_control'
#: The flow controller's control laws (the node's `solver` parameter); '' keeps flow_file's.
SOLVERS = ['', 'exact', 'pgs', 'gpad', 'psf_sat', 'psf_incremental', 'psf_output_mod']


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
    time_source = {'use_sim_time': LaunchConfiguration('use_sim_time')}
    flow_file = _param_file(context, 'flow_file')
    boom_file = _param_file(context, 'boom_file')
    solver = LaunchConfiguration('solver').perform(context)
    overrides = [{'solver': solver}] if solver else []
    tuning = LaunchConfiguration('boom_tuning_file').perform(context)
    tuning = [_param_file(context, 'boom_tuning_file')] if tuning else []
    return [
        Node(package='sprayer_control', executable='flow_controller', name='flow_controller',
             namespace=LaunchConfiguration('namespace'),
             parameters=[flow_file, time_source, *overrides], output='screen'),
        Node(package='sprayer_control', executable='boom_controller', name='boom_controller',
             namespace=LaunchConfiguration('namespace'),
             parameters=[boom_file, *tuning, {'frame_prefix': frame_prefix(context)},
                         time_source], output='screen'),
    ]


def generate_launch_description():
    """Arguments: namespace, flow_file, boom_file, use_sim_time, solver, boom_tuning_file,
    frame_prefix."""
    return LaunchDescription([
        DeclareLaunchArgument(
            'namespace', default_value='',
            description='Namespace of both controllers and their topics (/diagnostics stays '
                        'global).'),
        DeclareLaunchArgument(
            'flow_file', default_value=_config('flow.yaml'),
            description='flow_controller parameters (the GPC design).'),
        DeclareLaunchArgument(
            'boom_file', default_value=_config('boom.yaml'),
            description='boom_controller parameters (the cascade and its gains).'),
        DeclareLaunchArgument(
            'use_sim_time', default_value='false',
            description='Follow /clock instead of wall time (a bag or an outside simulator).'),
        DeclareLaunchArgument(
            'solver', default_value='', choices=SOLVERS,
            description="flow_controller's control law; empty: the one in flow_file."),
        DeclareLaunchArgument(
            'boom_tuning_file', default_value='',
            description='Extra boom_controller parameters loaded after boom_file, e.g. the '
                        'gains sprayer-tune-boom --out writes; empty: none.'),
        DeclareLaunchArgument(
            'frame_prefix', default_value=MACHINE_PREFIX, description=MACHINE_PREFIX_HELP),
        OpaqueFunction(function=_nodes),
    ])
