"""Declarative node parameters: one table per node, declared with descriptors, checked before rclpy sees them.

A node lists its parameters as :class:`Param` rows (the q_agent's table is the pattern)::

    PARAMETERS = (
        Param('rate', 10.0, 'ticks per sim second = camera frame rate', unit='Hz', lo=0.1, hi=1000.0),
        Param('mode', 'train', 'policy in force', choices=POLICIES, read_only=False),
    )
    values = declare_table(node, PARAMETERS)      # {'rate': 10.0, 'mode': 'train'}

``declare_table`` checks the value given on the command line or in a parameter file BEFORE declaring
it, so a bad value ends the node with one message naming the parameter (rclpy's own exception text
names it last and comes with a traceback) -> :class:`StartupError` -> ``bad parameter NAME: ...`` and
exit code 2 in :func:`fish_node.main.run`. Integers given for a float parameter (``-p rate:=10``) are
accepted as floats. Writable parameters (``read_only=False``) are checked against the same row when
they are set at run time (``ros2 param set``, a SetParameters call); a refusal names the parameter.

The table is also the documentation: :func:`markdown_rows` renders the rows each package README holds
(name, default, unit, range, description), and the test suite checks that they agree.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

_BIG = 1e12
_BIG_INT = 2 ** 62


class StartupError(Exception):
    """A node cannot start (bad parameter, unreadable file); the message says which and why."""


@dataclass(frozen=True)
class Param:
    """One node parameter. ``lo``/``hi`` bound numbers (and each element of a list), inclusive;
    ``choices`` lists the allowed values (strings or integers); ``unit`` is for the README."""

    name: str
    default: Any
    description: str
    unit: str = ''
    lo: float | None = None
    hi: float | None = None
    choices: tuple = ()
    read_only: bool = True

    @property
    def kind(self) -> str:
        return _kind(self.default)

    def check(self, value: Any) -> Any:
        """The value coerced to this parameter's type (int -> float for floats); StartupError with
        ``bad parameter NAME: ...`` when it does not fit."""
        value = _coerce(self.name, self.kind, value)
        items = value if isinstance(value, list) else [value]
        if self.kind in ('float', 'float_list', 'int', 'int_list'):
            for v in items:
                if isinstance(v, float) and not math.isfinite(v):
                    raise StartupError(f'bad parameter {self.name}: must be finite, got {value!r}')
                if (self.lo is not None and v < self.lo) or (self.hi is not None and v > self.hi):
                    raise StartupError(f'bad parameter {self.name}: {value!r} is outside '
                                       f'{self.range_text()} ({self.description})')
        if self.choices and value not in self.choices:
            raise StartupError(f'bad parameter {self.name}: {value!r} is not one of '
                               f'{", ".join(str(c) for c in self.choices)}')
        return value

    def descriptor(self):
        from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
        desc = self.description + (f' [{self.unit}]' if self.unit else '')
        if self.choices:
            desc += f" (one of: {', '.join(str(c) for c in self.choices)})"
        d = ParameterDescriptor(description=desc, read_only=self.read_only)
        if self.choices:
            d.additional_constraints = 'one of ' + ', '.join(str(c) for c in self.choices)
        if self.kind == 'float' and (self.lo is not None or self.hi is not None):
            d.floating_point_range = [FloatingPointRange(
                from_value=float(-_BIG if self.lo is None else self.lo),
                to_value=float(_BIG if self.hi is None else self.hi), step=0.0)]   # step 0: continuous
        elif self.kind == 'int' and (self.lo is not None or self.hi is not None):
            d.integer_range = [IntegerRange(
                from_value=int(-_BIG_INT if self.lo is None else self.lo),
                to_value=int(_BIG_INT if self.hi is None else self.hi), step=1)]
        return d

    # -- documentation ------------------------------------------------------------------------
    def default_text(self) -> str:
        return _format_value(self.default)

    def range_text(self) -> str:
        if self.choices:
            return ', '.join(_format_value(c) for c in self.choices)
        if self.lo is None and self.hi is None:
            return ''
        lo = '-inf' if self.lo is None else _format_value(self.lo)
        hi = 'inf' if self.hi is None else _format_value(self.hi)
        return f'[{lo}, {hi}]'


def _format_value(v: Any) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        text = f'{v:g}'
        return text if any(c in text for c in '.en') else text + '.0'     # 10.0, not 10: a float
    if isinstance(v, str):
        return v if v else "''"
    if isinstance(v, (list, tuple)):
        return '[' + ', '.join(_format_value(x) for x in v) + ']'
    return str(v)


def _kind(default: Any) -> str:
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


def _coerce(name: str, kind: str, value: Any) -> Any:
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


def declare_table(node, table: Iterable[Param]) -> dict[str, Any]:
    """Declare every row of ``table`` on ``node`` and return {name: checked value}.

    Raises StartupError on the first bad value. Writable rows are re-checked on every later set."""
    from rclpy.parameter import Parameter

    table = tuple(table)
    values = {}
    overrides = node._parameter_overrides      # rclpy keeps the command-line values here
    for p in table:
        override = overrides.get(p.name)
        value = p.check(p.default if override is None else override.value)
        if override is not None:
            overrides[p.name] = Parameter(p.name, value=value)     # int -> float coerced
        default = list(p.default) if p.kind.endswith('_list') else p.default
        node.declare_parameter(p.name, default, p.descriptor())
        values[p.name] = node.get_parameter(p.name).value
    writable = {p.name: p for p in table if not p.read_only}
    if writable:
        node.add_on_set_parameters_callback(lambda params: _check_set(writable, params))
    return values


def first_refusal(rows: dict[str, Param], params: Sequence[Any],
                  also: Callable[[Any], str | None] | None = None) -> tuple[str, str] | None:
    """(name, reason) of the first runtime change in ``params`` that its row refuses, or that ``also``
    (a node's own check of a change its row accepts: a reason or None) refuses; None if none is."""
    for param in params:
        row = rows.get(param.name)
        if row is None:
            continue
        try:
            row.check(param.value)
        except StartupError as err:
            return param.name, str(err)
        reason = also(param) if also is not None else None
        if reason:
            return param.name, reason
    return None


def _check_set(rows: dict[str, Param], params: Sequence[Any]):
    from rcl_interfaces.msg import SetParametersResult
    refused = first_refusal(rows, params)
    if refused is not None:
        return SetParametersResult(successful=False, reason=refused[1])
    return SetParametersResult(successful=True)


def markdown_rows(table: Iterable[Param], meanings: dict[str, str] | None = None) -> list[str]:
    """README rows ``| `name` | `default` | unit | range | meaning |`` of a parameter table. The test
    suite compares name, default and range with the table; the meaning column is free text (default:
    the description, ``meanings`` may give a longer one)."""
    rows = []
    for p in table:
        meaning = (meanings or {}).get(p.name) or p.description
        if not p.read_only and 'run time' not in meaning:
            meaning += ' (settable at run time)'
        rows.append(f'| `{p.name}` | `{p.default_text()}` | {p.unit} | {p.range_text()} | {meaning} |')
    return rows


MARKDOWN_HEADER = ('| name | default | unit | range | meaning |', '|---|---|---|---|---|')


def readme_rows(module_name: str, attribute: str = 'PARAMETERS') -> list[str]:
    """The README rows of ``module.PARAMETERS`` (``python -m fish_node MODULE[:ATTRIBUTE]`` prints them)."""
    import importlib
    return [*MARKDOWN_HEADER, *markdown_rows(getattr(importlib.import_module(module_name), attribute))]

