"""One ``main()`` body for every fishrig node, as in ros2/demos (jazzy), with a Ctrl-C that always works.

init, build the node, spin; SIGINT and SIGTERM are normal ways to stop, never a traceback, in every
state: while the node is being built, idle, busy in callbacks, with its peers gone. The signals go to a
:class:`~fish_node.stop.StopGuard` (not to rclpy's handlers, ``SignalHandlerOptions.NO``): it wakes the
executor, the spin loop ends, ``node.close()`` (save a checkpoint, close a window) runs, the pipe from
tools/graph is closed (the node has published its last message: the graph's recorder may stop;
``fish_node.stop.RELEASE_ENV``) and ``destroy_node()`` runs, all in the main thread, then
``rclpy.try_shutdown()``; if that is not over 1.5 s after the signal (a DDS teardown waiting on a dead
process's shared-memory lock, a driver that blocks), the guard ends the process (one line on stderr,
exit code 0). A :class:`StartupError` is one error line and exit code 2. Before ``rclpy.init`` the
process's Fast DDS configuration is put in force (:mod:`fish_node.dds`: the graph's traffic stays on the
loopback interface unless asked). Once all that is done the process ends with ``os._exit`` (stdout and
stderr flushed), skipping the interpreter's finalization: Fast DDS's static teardown there can crash
(SIGSEGV, exit -11) after peers were killed, as in ros2/rmw_fastrtps#761, whose workaround this is;
nothing of the node is left to save by then. ``faulthandler`` prints the Python stack of any crash on
stderr.
"""

from __future__ import annotations

import faulthandler
import os
from collections.abc import Callable

from .executor import Spinner, chosen_executor
from .heapwatch import start_if_asked
from .parameters import StartupError
from .stop import StopGuard, exit_now, release_supervisor, take_release_fd


def run(node_factory: Callable[[], object], name: str, quiet_exceptions: tuple = (),
        quick_exit: bool = True) -> int:
    """Run the node made by ``node_factory`` until it is stopped; returns the process exit code.

    ``quiet_exceptions``: exceptions that end the node normally (logged at info level with their
    message, exit code 0), e.g. a window closed by the user or a video file that ended. An exception
    raised once the stop was requested (a callback publishing as the node goes down) is part of the
    normal stop too. ``quick_exit=False``: return the code instead of ending the process."""
    faulthandler.enable()
    start_if_asked(name)                # a memory benchmark's tracemalloc (FISHRIG_TRACEMALLOC_DIR)
    guard = StopGuard(name).install()
    release_fd = take_release_fd()
    from .dds import apply_policy
    apply_policy(os.environ)

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    guard.stage('initialising rclpy')
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = spinner = None
    code = 0
    try:
        kind = chosen_executor()
        if not guard.requested.is_set():
            guard.stage('building the node')
            node = _build(node_factory)
        if not guard.requested.is_set():
            guard.stage('spinning')
            spinner = Spinner(node, kind)
            spinner.spin_until(guard)
    except StartupError as err:
        rclpy.logging.get_logger(name).error(str(err))
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except quiet_exceptions as err:
        rclpy.logging.get_logger(name).info(str(err) or type(err).__name__)
    except Exception:
        if not guard.requested.is_set() and rclpy.ok():
            raise
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            if close is not None:
                guard.stage('closing the node')
                close()
            release_supervisor(release_fd)     # nothing more is published: the recorder may stop
            guard.stage('destroying the node')
            if spinner is not None:
                spinner.release()
            node.destroy_node()
        guard.stage('shutting rclpy down')
        rclpy.try_shutdown()
        guard.stage('exiting')      # the deadline stays armed: an interpreter exit that hangs is cut too
    if quick_exit:
        exit_now(code)
    return code


def _build(node_factory):
    """``node_factory()``; a Node class is built in two steps, so a constructor that fails half-way
    still has its DDS entities destroyed here, in order, rather than at interpreter exit."""
    if not isinstance(node_factory, type):
        return node_factory()
    node = node_factory.__new__(node_factory)
    try:
        node.__init__()
    except BaseException:
        _destroy_quietly(node)
        raise
    return node


def _destroy_quietly(node):
    if getattr(node, '_Node__handle', None) is not None:
        try:
            node.destroy_node()
        except Exception:   # a half-built node; its process is ending anyway
            pass
