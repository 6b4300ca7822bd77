"""fishrig's node skeleton: the one place where nodes meet rclpy's parameter and lifecycle plumbing.

- :mod:`fish_node.parameters`: a declarative parameter table (:class:`Param`: name, default, unit,
  range or choices, description, read-only) declared with ParameterDescriptors; a bad value ends the
  node at start-up with one line ``bad parameter NAME: ...`` (:class:`StartupError`, exit code 2);
  runtime changes of writable parameters are checked against the same table.
- :mod:`fish_node.main`: one ``main()`` body for every node (init, spin, Ctrl-C as a normal stop).
- :mod:`fish_node.executor`: the executor every node spins on (``FISHRIG_EXECUTOR``: events, the
  default, or single).
- :mod:`fish_node.guard`: :class:`InputGuard`, the throttled warning about malformed input (one per
  topic and kind of problem, with counts).
- :mod:`fish_node.drain`: :func:`create_draining_subscription`, for topics that come in bursts (one
  executor cycle per burst instead of one per message).
- :mod:`fish_node.sampled_clock`: :class:`SampledClock`, the newest /clock read when asked (no
  callback per tick) for nodes that read sim time only at step boundaries.

Dependencies point one way: node packages, the console and the tools -> fish_node, fish_vision and
fish_core; fish_node itself depends on nothing of the project (it takes rclpy and DDS, not the model).
"""

import importlib

# Lazy (PEP 562): ``import fish_node.early``, the first line of every node module and tool, must not
# pull in rclpy through .main before its signal handler is in place (a Ctrl-C landing in those
# imports raised KeyboardInterrupt from fish_node/__init__).
_EXPORTS = {'InputGuard': '.guard', 'create_draining_subscription': '.drain', 'run': '.main',
            'Param': '.parameters', 'StartupError': '.parameters', 'declare_table': '.parameters'}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name not in _EXPORTS:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    value = getattr(importlib.import_module(_EXPORTS[name], __name__), name)
    globals()[name] = value
    return value
