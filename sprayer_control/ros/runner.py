"""The ``main()`` of every node executable (Jazzy idiom)."""

import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor

#: Errors a node cannot start with: a bad --ros-args -p or --params-file value.
START_ERRORS = (ValueError, InvalidParameterTypeException, InvalidParameterValueException)


def spin(executor, node):
    """Spin until shutdown; an error a callback raises on a bad value (ValueError, e.g.
    rclpy's own refusal of a negative /clock time) is logged and counted by the node
    (``on_callback_error``) instead of ending it."""
    while executor.context.ok():
        try:
            executor.spin_once(timeout_sec=0.5)
        except ValueError as exc:
            handler = getattr(node, 'on_callback_error', None)
            if handler is not None:
                handler(exc)
            else:
                node.get_logger().error(f'a callback failed and was skipped: {exc}')


def run(node_factory, args=None):
    """Init rclpy, spin the node ``node_factory()`` builds until Ctrl-C or shutdown, clean up.

    Two threads: a controller's control timer keeps running while a parameter update is
    prepared. Returns 0, or 1 when the node could not be built (the reason is logged).
    """
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        try:
            node = node_factory()
        except START_ERRORS as exc:
            # One line, not a traceback.
            rclpy.logging.get_logger('sprayer_control').fatal(f'cannot start: {exc}')
            return 1
        executor = MultiThreadedExecutor(num_threads=2)
        executor.add_node(node)
        spin(executor, node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code
