"""Time on the graph: ROS stamps <-> seconds, and the agent's step boundaries.

Stamps are duck-typed (anything with ``.sec`` and ``.nanosec``: builtin_interfaces/Time, a
rosgraph_msgs/Clock's ``.clock``), so this module needs no message package and no rclpy, like
image_geometry's camera models that take message objects.

Step boundaries (paper section 3.1: step n is the camera's 10n-th frame at 10 fps, 1 s): boundary k
is at t_k = k * step_period on the agent's clock. A time t belongs to boundary
``boundary_index(t, P) = floor(t / P + 1e-9)``; the tolerance lets a frame stamped exactly on k*P
(float rounding of k * 0.1) count for boundary k. The agent, the simulated clock's lockstep gate and
the protocol's missed-boundary count all use this one rule.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

NS_PER_S = 1_000_000_000
BOUNDARY_TOLERANCE = 1e-9


class StampLike(Protocol):
    sec: int
    nanosec: int


def stamp_to_seconds(stamp: StampLike) -> float:
    """Seconds of a ROS stamp (builtin_interfaces/Time or anything with sec/nanosec)."""
    return stamp.sec + stamp.nanosec * 1e-9


def stamp_to_ns(stamp: StampLike) -> int:
    """Integer nanoseconds of a ROS stamp (exact: no float rounding)."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def seconds_to_sec_nanosec(t: float) -> tuple[int, int]:
    """(sec, nanosec) of a non-negative time in seconds, nanosec rounded and kept in [0, 1e9)."""
    if not math.isfinite(t) or t < 0:
        raise ValueError(f'a ROS stamp needs a finite time >= 0 s, got {t!r}')
    ns = int(round(t * NS_PER_S))
    return ns // NS_PER_S, ns % NS_PER_S


def fill_stamp(stamp: Any, t: float) -> Any:
    """Set ``stamp.sec``/``stamp.nanosec`` to time ``t`` (seconds); returns ``stamp``."""
    stamp.sec, stamp.nanosec = seconds_to_sec_nanosec(t)
    return stamp


def boundary_index(t: float, step_period: float) -> int:
    """Index k of the step boundary at or before ``t`` (see the module docstring)."""
    return int(math.floor(t / step_period + BOUNDARY_TOLERANCE))


def boundary_time(k: int, step_period: float) -> float:
    """Time of boundary ``k``: k * step_period."""
    return k * step_period


def boundaries_skipped(t_prev: float, t: float, step_period: float) -> int:
    """Boundaries between two consecutive steps at ``t_prev`` and ``t`` that got no step (0 when
    the steps are one period apart): round((t - t_prev) / P) - 1, never negative."""
    return max(0, int(round((t - t_prev) / step_period)) - 1)
