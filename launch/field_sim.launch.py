"""The whole field on simulated time: field_drive, section_controller, rate_controller,
sprayer_plant and sim_clock.

The field (``field_file``: ``demo`` or a boundary file, read as ``sprayer-field-run
--field`` reads it) is planned for the sprayer's boom and driven at ``speed_kmh``; the
section controller switches the sections from the pose, the boundary and its coverage, the
rate controller doses the field's prescription on the simulated sprayer. Every node's
parameters come from :func:`sprayer_sim.harness.field_graph.field_graph_params` (what the
tests run in one process); the launch ends when the vehicle reaches the end of the path.
``ros2 launch sprayer_control field_sim.launch.py -s`` lists the arguments; docs/launch.md
says more.
"""

import os
import shutil
import tempfile

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnShutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from sprayer_control.ros.launch_args import AUTO_PREFIX, FRAME_PREFIX_HELP, frame_prefix
from sprayer_sim.harness.field_graph import field_graph_params
from sprayer_sim.harness.launch_actions import end_with_scenario

PACKAGE = 'sprayer_control'
#: The nodes with frame ids (a frame_prefix parameter).
FRAME_NODES = ('field_drive', 'section_controller', 'rate_controller')
#: The shipped sprayers (a YAML path works too).
SPRAYERS = ('seed_rig', 'field_24m')


def _number(context, argument):
    """The launch argument as a float; one that is not a number stops the launch."""
    text = LaunchConfiguration(argument).perform(context)
    try:
        return float(text)
    except ValueError:
        raise RuntimeError(f'{argument}:={text} is not a number') from None


def _nodes(context):
    field = LaunchConfiguration('field_file').perform(context)
    if field != 'demo':
        field = os.path.abspath(field)
        if not os.path.exists(field):
            raise RuntimeError(f'field_file:={field} is not a file or folder')
    speed, pace = (_number(context, name) for name in ('speed_kmh', 'real_time_factor'))
    # The field's boundary and prescription in its local frame, for the controllers (read
    # at their start-up), removed with the launch.
    work_dir = tempfile.mkdtemp(prefix='field_sim_')
    params = field_graph_params(field, LaunchConfiguration('sprayer').perform(context),
                                speed, work_dir)
    params['sim_clock'].update(exit_when_done=True, real_time_factor=pace)
    for name in FRAME_NODES:
        params[name]['frame_prefix'] = frame_prefix(context)
    namespace = LaunchConfiguration('namespace')
    clock = Node(package='sprayer_control', executable='sim_clock', name='sim_clock',
                 namespace=namespace, parameters=[params['sim_clock']], output='screen')
    return [
        Node(package='sprayer_control', executable='field_drive', name='field_drive',
             namespace=namespace, parameters=[params['field_drive']], output='screen'),
        Node(package='sprayer_control', executable='section_controller',
             name='section_controller', namespace=namespace,
             parameters=[params['section_controller']], output='screen'),
        Node(package='sprayer_control', executable='rate_controller', name='rate_controller',
             namespace=namespace, parameters=[params['rate_controller']], output='screen'),
        Node(package='sprayer_control', executable='sprayer_plant', name='sprayer_plant',
             namespace=namespace, parameters=[params['sprayer_plant']], output='screen'),
        clock,
        end_with_scenario(clock, context),
        RegisterEventHandler(OnShutdown(
            on_shutdown=lambda event, context: shutil.rmtree(work_dir, ignore_errors=True))),
    ]


def generate_launch_description():
    """Arguments: namespace, field_file, sprayer, speed_kmh, real_time_factor,
    frame_prefix."""
    return LaunchDescription([
        DeclareLaunchArgument(
            'namespace', default_value='',
            description='Namespace of every node and topic (/clock and /diagnostics stay '
                        'global).'),
        DeclareLaunchArgument(
            'field_file', default_value='demo',
            description="The field: 'demo' (the shipped one, with its prescription) or a "
                        'boundary file: GeoJSON (local metres or WGS 84), a shapefile, '
                        'ISO-XML task data; its prescription when it has one.'),
        DeclareLaunchArgument(
            'sprayer', default_value='seed_rig', choices=list(SPRAYERS),
            description='The sprayer file the boom, valves and circuit come from.'),
        DeclareLaunchArgument(
            'speed_kmh', default_value='12.0',
            description='Driving speed throughout, turns included [km/h].'),
        DeclareLaunchArgument(
            'real_time_factor', default_value='0.0',
            description="sim_clock's pace: simulated seconds per wall second, 1.0 to watch "
                        'in real time; 0 as fast as the lock step allows.'),
        DeclareLaunchArgument(
            'frame_prefix', default_value=AUTO_PREFIX, description=FRAME_PREFIX_HELP),
        OpaqueFunction(function=_nodes),
    ])
