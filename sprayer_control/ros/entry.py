"""Start a node executable so that a Ctrl-C at any moment of its start-up ends it quietly."""

import importlib


def run_quietly(module):
    """Import the node module ``module`` and run its ``main()``; return the exit code.

    The import (numpy, scipy, rclpy: a second or more) happens here rather than in the
    executable's own import line, so a SIGINT during it, or before ``main()`` has put its
    own handlers in place, ends the process with 0 instead of a KeyboardInterrupt
    traceback.
    """
    try:
        return importlib.import_module(module).main()
    except BaseException as exc:
        # rclpy turns an interrupted import of its C extension into an ImportError.
        while exc is not None:
            if isinstance(exc, KeyboardInterrupt):
                return 0
            exc = exc.__cause__ or exc.__context__
        raise
