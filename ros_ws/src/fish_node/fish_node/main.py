"""One ``main()`` body for every fishrig node, as in ros2/demos (jazzy).

init, build the node, spin; Ctrl-C (KeyboardInterrupt) and an external shutdown (SIGTERM through
rclpy's signal handler) are normal ways to stop, never a traceback; a :class:`StartupError` is one
error line and exit code 2; ``node.close()`` (if the node has one: save a checkpoint, close a window)
runs before ``destroy_node()``; ``rclpy.try_shutdown()`` always.
"""

from __future__ import annotations

from collections.abc import Callable

from .parameters import StartupError


def run(node_factory: Callable[[], object], name: str, quiet_exceptions: tuple = ()) -> int:
    """Run the node made by ``node_factory`` until it is stopped; returns the process exit code.

    ``quiet_exceptions``: exceptions that end the node normally (logged at info level with their
    message, exit code 0), e.g. a window closed by the user or a video file that ended. An exception
    raised while rclpy is already shutting down (a callback publishing as SIGINT invalidates the
    context) is part of the normal stop too."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init()
    node = None
    code = 0
    try:
        node = node_factory()
        rclpy.spin(node)
    except StartupError as err:
        rclpy.logging.get_logger(name).error(str(err))
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except quiet_exceptions as err:
        rclpy.logging.get_logger(name).info(str(err) or type(err).__name__)
    except Exception:
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return code
