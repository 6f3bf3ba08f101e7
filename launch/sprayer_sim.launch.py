"""The whole sprayer on simulated time: the flow loop and the boom loop, each with its clock.

Each loop keeps its own sim_clock and scenario (60 s of seed 000's setpoints at a 0.3 s step,
10 s of seed 001's ridge crossing at 0.01 s): two clocks on one /clock would make every node
see time jump back and forth between them, and two nodes would share the name /sim_clock.
So each loop runs in a namespace of its own, ``<namespace>/flow_loop`` and
``<namespace>/boom_loop``, with /clock remapped into it (``<namespace>/flow_loop/clock``).
``ros2 launch sprayer_control sprayer_sim.launch.py -s`` lists the arguments; docs/launch.md
says more.
"""

import os

from launch import LaunchDescription
from launch.actions import (DeclareLaunchArgument, GroupAction, IncludeLaunchDescription,
                            OpaqueFunction)
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import PushROSNamespace, SetRemap
from launch_ros.substitutions import FindPackageShare
from msg_defs import CLOCK
from sprayer_control.ros.launch_args import AUTO_PREFIX, FRAME_PREFIX_HELP, frame_prefix

PACKAGE = 'sprayer_control'
HERE = os.path.dirname(os.path.abspath(__file__))
#: The flow controller's control laws (the node's `solver` parameter); '' keeps flow_file's.
SOLVERS = ['', 'exact', 'pgs', 'gpad', 'psf_sat', 'psf_incremental', 'psf_output_mod']
#: Each loop: its launch file, its namespace under `namespace`, the arguments it is passed.
LOOPS = (
    ('flow_sim.launch.py', 'flow_loop', ('flow_file', 'flow_sim_file', 'solver')),
    ('boom_sim.launch.py', 'boom_loop', ('boom_file', 'boom_sim_file', 'boom_tuning_file',
                                         'frame_prefix')),
)


def _config(name):
    """The installed config/<name> of the package."""
    return PathJoinSubstitution([FindPackageShare(PACKAGE), 'config', name])


def _loop(launch_file, loop_namespace, arguments, prefix):
    """One loop in `<namespace>/<loop_namespace>`, its /clock remapped into that namespace;
    its frames under ``prefix`` (the sprayer's, not the loop's)."""
    passed = [('namespace', loop_namespace)]
    passed += [(name, prefix if name == 'frame_prefix' else LaunchConfiguration(name))
               for name in arguments]
    return GroupAction([
        PushROSNamespace(LaunchConfiguration('namespace')),
        SetRemap(src=CLOCK.name, dst=CLOCK.name.lstrip('/')),
        IncludeLaunchDescription(
            PythonLaunchDescriptionSource(os.path.join(HERE, launch_file)),
            launch_arguments=passed),
    ])


def generate_launch_description():
    """Arguments: namespace, flow_file, flow_sim_file, boom_file, boom_sim_file, solver,
    boom_tuning_file, frame_prefix."""
    return LaunchDescription([
        DeclareLaunchArgument(
            'namespace', default_value='',
            description='Namespace above the two loops, <namespace>/flow_loop and '
                        '<namespace>/boom_loop (/diagnostics stays global).'),
        DeclareLaunchArgument(
            'flow_file', default_value=_config('flow.yaml'),
            description='flow_controller parameters (the GPC design).'),
        DeclareLaunchArgument(
            'flow_sim_file', default_value=_config('flow_sim.yaml'),
            description="The flow loop's flow_plant and sim_clock parameters and use_sim_time."),
        DeclareLaunchArgument(
            'boom_file', default_value=_config('boom.yaml'),
            description='boom_controller parameters (the cascade and its gains).'),
        DeclareLaunchArgument(
            'boom_sim_file', default_value=_config('boom_sim.yaml'),
            description="The boom loop's boom_plant, ultrasonic_sensor and sim_clock parameters "
                        'and use_sim_time.'),
        DeclareLaunchArgument(
            'solver', default_value='', choices=SOLVERS,
            description="flow_controller's control law; empty: the one in flow_file."),
        DeclareLaunchArgument(
            'boom_tuning_file', default_value='',
            description='Extra boom_controller parameters loaded last, e.g. the gains '
                        'sprayer-tune-boom --out writes; empty: none.'),
        DeclareLaunchArgument(
            'frame_prefix', default_value=AUTO_PREFIX, description=FRAME_PREFIX_HELP),
        OpaqueFunction(function=lambda context: [
            _loop(*loop, frame_prefix(context)) for loop in LOOPS]),
    ])
