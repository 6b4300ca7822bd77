"""Imported first by every node module and tool: a stop signal during the imports ends it at once.

`ros2 run` (scripts/ros2) starts a fish_node executable with SIGINT and SIGTERM blocked and
``FISHRIG_STOP_EARLY=0`` set, so a Ctrl-C that arrives while the interpreter loads the node's modules
(numpy, OpenCV, rclpy: up to a second or two on a loaded machine) is kept pending instead of raising
KeyboardInterrupt somewhere in an import; the tools/ wrappers set the variable too, and
``scripts/with-env`` then execs the tool through ``scripts/exec-signals-blocked`` (bash cannot block
signals), so the tool's interpreter also starts with them blocked. Importing this module (the
first line of each node module; ``fishrig_tools/__init__``) puts a handler in place that ends the
process at once, quietly, with the variable's value as exit code (nothing exists yet that needs
cleaning up), and lets the signals through; ``fish_node.run`` or the tool then installs its
:class:`~fish_node.stop.StopGuard`. Without the variable (a test importing the module, ``python -m
fish_node``, the real ros2 CLI) importing it changes nothing.
"""

import os
import signal
import threading

from .stop import EARLY_ENV, STOP_SIGNALS

_code = os.environ.pop(EARLY_ENV, None)


def _exit_now(signum, frame):
    os._exit(int(_code or 0))


if _code is not None and _code.isdigit() and threading.current_thread() is threading.main_thread():
    for _sig in STOP_SIGNALS:
        signal.signal(_sig, _exit_now)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
