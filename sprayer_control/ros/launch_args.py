"""Launch arguments the package's launch files share: the frame prefix.

Imported by the launch files only (``frame_prefix`` needs the ``launch`` package, which
comes with ``ros2 launch``).
"""

#: The ``frame_prefix`` launch argument's default in the simulations (:func:`frame_prefix`)
#: and its help.
AUTO_PREFIX = 'auto'
FRAME_PREFIX_HELP = ("Put before every frame id the nodes publish or expect (their frame_prefix "
                     "parameter, as robot_state_publisher's): 'auto' the namespace and a slash "
                     "(left/base_link), nothing without a namespace; '' none.")
#: machine.launch.py's default: none, as robot_state_publisher's. The frames the controllers
#: expect are the ones the machine's drivers stamp, which a namespace does not rename: a
#: prefix the drivers were not given would refuse every reading as from the wrong frame.
MACHINE_PREFIX = ''
MACHINE_PREFIX_HELP = ("Put before every frame id the controllers expect (their frame_prefix "
                       "parameter, as robot_state_publisher's); '' (the default) none: the "
                       "frame ids the drivers stamp; 'auto' the namespace and a slash "
                       "(left/boom_height_sensor), for drivers stamping prefixed frames.")


def frame_prefix(context):
    """The ``frame_prefix`` launch argument's value; :data:`AUTO_PREFIX`: the namespace the
    nodes run in (one pushed by an including file, then the ``namespace`` argument) and a
    slash, '' without one."""
    from launch.substitutions import LaunchConfiguration
    value = LaunchConfiguration('frame_prefix').perform(context)
    if value != AUTO_PREFIX:
        return value
    parts = (context.launch_configurations.get('ros_namespace', ''),
             LaunchConfiguration('namespace').perform(context))
    namespace = '/'.join(p.strip('/') for p in parts if p.strip('/'))
    return namespace + '/' if namespace else ''
