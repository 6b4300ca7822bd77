"""Declaring read-only node parameters with descriptors, ranges and clear start-up errors (shared by
the fish_sim and virtual_fish_display nodes, which depend on q_agent for the science core anyway).

``declare(node, name, default, description, ...)`` checks the value given on the command line or in
a parameter file BEFORE declaring it, so a bad value ends the node with one message naming the
parameter (rclpy's own exception text does not). Integers given for a float parameter
(``-p rate:=10``) are accepted as floats.
"""

import math

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.parameter import Parameter

_BIG = 1e12


class StartupError(Exception):
    """A node cannot start (bad parameter, unreadable file); the message says which and why."""


def _kind(default):
    if isinstance(default, bool):
        return 'bool'
    if isinstance(default, int):
        return 'int'
    if isinstance(default, float):
        return 'float'
    if isinstance(default, str):
        return 'str'
    if isinstance(default, (list, tuple)):
        if default and all(isinstance(v, int) and not isinstance(v, bool) for v in default):
            return 'int_list'
        return 'float_list'
    raise TypeError(f'unsupported default for a parameter: {default!r}')


def _coerce(name, kind, value):
    def bad(expected):
        return StartupError(f'bad parameter {name}: expected {expected}, got {value!r}')
    if kind == 'float':
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad('a number')
        return float(value)
    if kind == 'int':
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad('an integer')
        return value
    if kind == 'bool':
        if not isinstance(value, bool):
            raise bad('true or false')
        return value
    if kind == 'str':
        if not isinstance(value, str):
            raise bad('a string')
        return value
    if not isinstance(value, (list, tuple)):
        raise bad('a list')
    if kind == 'int_list':
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            raise bad('a list of integers')
        return list(value)
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise bad('a list of numbers')
    return [float(v) for v in value]


def declare(node, name, default, description, lo=None, hi=None, choices=None, read_only=True):
    """Declare parameter ``name`` and return its (checked) value; StartupError on a bad value.

    ``lo``/``hi`` bound numbers (and each element of a list), inclusive; ``choices`` lists the
    allowed strings. Floats get a FloatingPointRange with step 0 (continuous)."""
    kind = _kind(default)
    desc = description
    if choices:
        desc += f" (one of: {', '.join(choices)})"
    descriptor = ParameterDescriptor(description=desc, read_only=read_only)
    if kind == 'float' and (lo is not None or hi is not None):
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(-_BIG if lo is None else lo), to_value=float(_BIG if hi is None else hi), step=0.0)]
    elif kind == 'int' and (lo is not None or hi is not None):
        descriptor.integer_range = [IntegerRange(
            from_value=int(-2**62 if lo is None else lo), to_value=int(2**62 if hi is None else hi), step=1)]
    override = node._parameter_overrides.get(name)        # noqa: SLF001 (rclpy keeps them here)
    value = default if override is None else override.value
    value = _coerce(name, kind, value)
    items = value if isinstance(value, list) else [value]
    if kind in ('float', 'float_list', 'int', 'int_list'):
        for v in items:
            if isinstance(v, float) and not math.isfinite(v):
                raise StartupError(f'bad parameter {name}: must be finite, got {value!r}')
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                rng = f"[{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]"
                raise StartupError(f'bad parameter {name}: {value!r} is outside {rng} ({description})')
    if choices and value not in choices:
        raise StartupError(f"bad parameter {name}: {value!r} is not one of {', '.join(choices)}")
    if override is not None:
        node._parameter_overrides[name] = Parameter(name, value=value)   # int -> float coerced
    node.declare_parameter(name, list(default) if kind.endswith('_list') else default, descriptor)
    return node.get_parameter(name).value


def run(node_factory, name, quiet_exceptions=()):
    """main() body as in ros2/demos: init, spin, Ctrl-C is a normal stop, a StartupError is one
    error line and exit code 2. An exception raised while rclpy is already shutting down (a
    callback publishing as SIGINT invalidates the context) is part of the normal stop too."""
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
