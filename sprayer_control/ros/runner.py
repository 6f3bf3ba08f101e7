"""The ``main()`` of every node executable (Jazzy idiom)."""

import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException


def run(node_factory, args=None):
    """Init rclpy, spin the node ``node_factory()`` builds until Ctrl-C or shutdown, clean up.

    Returns 0, or 1 when the node could not be built (the reason is logged).
    """
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = node_factory()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, InvalidParameterTypeException, InvalidParameterValueException) as exc:
        # A bad --ros-args -p or --params-file value: one line, not a traceback.
        rclpy.logging.get_logger('sprayer_control').fatal(f'cannot start: {exc}')
        code = 1
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code
