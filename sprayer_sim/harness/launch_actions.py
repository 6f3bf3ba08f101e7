"""Launch actions the simulation launch files share (launch/*_sim.launch.py).

Imported by the launch files only: the actions need the ``launch`` and ``launch_ros``
packages, which come with ``ros2 launch``. The transforms themselves are
:mod:`sprayer_sim.frames` (no ROS).
"""

#: Where the static transform publisher is (every ROS install has it; PyPI does not).
TF2_PACKAGE = 'tf2_ros'
TF2_STATIC_PUBLISHER = 'static_transform_publisher'
#: Launch-wide count of the sim_clock processes still running (a launch context global:
#: sprayer_sim.launch.py includes two loops, each with its clock).
_CLOCKS_RUNNING = 'sprayer_sim_clocks_running'


def tf2_installed():
    """True when the ament index has tf2_ros (where ``ros2 run tf2_ros ...`` would find it)."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    try:
        get_package_prefix(TF2_PACKAGE)
    except (PackageNotFoundError, OSError):      # OSError: no AMENT_PREFIX_PATH at all
        return False
    return True


def static_transform_publishers(transforms, namespace):
    """One tf2_ros ``static_transform_publisher`` Node per
    :class:`~sprayer_sim.frames.StaticTransform` (they publish on the global
    ``/tf_static``), named ``static_tf_<child frame>`` (a ``/`` of its prefix as ``_``) in
    ``namespace``; none when tf2_ros is not installed."""
    if not tf2_installed():
        return []
    from launch_ros.actions import Node
    return [Node(package=TF2_PACKAGE, executable=TF2_STATIC_PUBLISHER,
                 name='static_tf_' + t.child.replace('/', '_'), namespace=namespace,
                 arguments=t.arguments(),
                 output='screen') for t in transforms]


def end_with_scenario(clock, context):
    """The event handler that ends the launch once ``clock`` (a sim_clock Node action
    whose parameters set ``exit_when_done``) and every other clock registered the same way
    in this launch have exited; at once if one exits with an error."""
    from launch.actions import RegisterEventHandler, Shutdown
    from launch.event_handlers import OnProcessExit
    running = context.get_locals_as_dict().get(_CLOCKS_RUNNING, 0)
    context.extend_globals({_CLOCKS_RUNNING: running + 1})

    def on_exit(event, context):
        left = context.get_locals_as_dict()[_CLOCKS_RUNNING] - 1
        context.extend_globals({_CLOCKS_RUNNING: left})
        if event.returncode != 0:
            return [Shutdown(reason=f'sim_clock exited with code {event.returncode}')]
        if left == 0:
            return [Shutdown(reason='the scenario is done')]
        return None
    return RegisterEventHandler(OnProcessExit(target_action=clock, on_exit=on_exit))
