"""fishrig's node skeleton: the one place where nodes meet rclpy's parameter and lifecycle plumbing.

- :mod:`fish_node.parameters`: a declarative parameter table (:class:`Param`: name, default, unit,
  range or choices, description, read-only) declared with ParameterDescriptors; a bad value ends the
  node at start-up with one line ``bad parameter NAME: ...`` (:class:`StartupError`, exit code 2);
  runtime changes of writable parameters are checked against the same table.
- :mod:`fish_node.main`: one ``main()`` body for every node (init, spin, Ctrl-C as a normal stop).
- :mod:`fish_node.guard`: :class:`InputGuard`, the throttled warning about malformed input (one per
  topic and kind of problem, with counts).

Dependencies point one way: node packages -> fish_node -> fish_core (which never imports rclpy).
"""

from .guard import InputGuard
from .main import run
from .parameters import Param, StartupError, declare_table

__all__ = ['InputGuard', 'Param', 'StartupError', 'declare_table', 'run']
