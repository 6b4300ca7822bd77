"""Checks of the values that arrive on the graph's topics, shared by every node (no rclpy: messages
are duck-typed, as in ``image`` and ``timing``).

A node must survive any message: a centroid with NaN or infinite coordinates, a stamp years ahead
of its clock, an action no agent can send, an AgentStep with an unknown mode, a motion law with an
infinite time constant. Each check returns ``None`` for a usable value or an :class:`Invalid` whose
``message`` says what is wrong and whose ``kind`` (one word) lets the node throttle its warnings per
kind of problem (``fish_node.InputGuard``). The node then ignores the message and keeps working.

Limits (choices; the paper is silent):

- ``VIEWPORT_MARGIN`` = 0.5: a point may lie up to half a viewport outside [0, 1]^2 (a camera that
  sees more than the viewport, a calibration slightly off); beyond that it is not a centroid of
  anything in the tank.
- a stamp more than ``future`` seconds ahead of the receiver's clock cannot be a measurement (a frame
  is never captured after it arrives); the caller chooses ``future`` (the agent: 100 step periods).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

from .policies import POLICIES

#: how far (viewport units) outside [0, 1]^2 a point may lie and still be used
VIEWPORT_MARGIN = 0.5
NO_STIMULUS = 'no_stimulus'


@dataclass(frozen=True)
class Invalid:
    """Why a message cannot be used: ``kind`` (one word) and a one-line ``message``."""

    kind: str
    message: str

    def __str__(self) -> str:
        return self.message


def _real(value: Any) -> float | None:
    """``value`` as a float if it is a real number (not a bool or a string), else None."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return None
    return float(value)


def number_problem(value: Any, what: str) -> Invalid | None:
    """A finite real number, or what it is not."""
    v = _real(value)
    if v is None:
        return Invalid('type', f'{what} is not a number: {value!r}')
    if math.isnan(v):
        return Invalid('nan', f'{what} is NaN')
    if math.isinf(v):
        return Invalid('infinite', f'{what} is infinite ({v})')
    return None


def point_problem(x: Any, y: Any, what: str = 'point', margin: float = VIEWPORT_MARGIN) -> Invalid | None:
    """A finite point within ``margin`` of the viewport [0, 1]^2, or what it is not."""
    for name, v in (('x', x), ('y', y)):
        bad = number_problem(v, f'{what} {name}')
        if bad is not None:
            return bad
    fx, fy = float(x), float(y)
    if not (-margin <= fx <= 1.0 + margin and -margin <= fy <= 1.0 + margin):
        return Invalid('outside', f'{what} ({fx:.6g}, {fy:.6g}) lies outside the viewport [0, 1]^2 by more '
                                  f'than {margin:g}')
    return None


def stamp_problem(t: float, now: float, what: str = 'message', future: float = math.inf,
                  past: float = math.inf) -> Invalid | None:
    """A stamp ``t`` (s) >= 0 and at most ``future`` s ahead of / ``past`` s behind the receiver's
    clock ``now``, or what it is not."""
    if not math.isfinite(t) or t < 0.0:
        return Invalid('stamp', f'{what} has an invalid stamp ({t!r} s)')
    if t - now > future:
        return Invalid('future', f'{what} is stamped {t:.9g} s, {t - now:.6g} s ahead of the clock '
                                 f'({now:.9g} s)')
    if now - t > past:
        return Invalid('past', f'{what} is stamped {t:.9g} s, {now - t:.6g} s behind the clock ({now:.9g} s)')
    return None


def action_problem(dw: Any, num_cells: int) -> Invalid | None:
    """An absolute cell displacement (agent/action) that can move the group within W cells: an
    integer with |dw| <= W - 1 (no agent of this W sends more: its target cell is clipped anyway)."""
    if isinstance(dw, bool) or not isinstance(dw, numbers.Integral):
        return Invalid('action', f'action {dw!r} is not an integer cell displacement')
    if abs(int(dw)) > num_cells - 1:
        return Invalid('action', f'action {int(dw)} is out of range: a displacement across {num_cells} cells '
                                 f'is at most +-{num_cells - 1}')
    return None


def mode_problem(mode: Any) -> Invalid | None:
    if mode not in POLICIES:
        return Invalid('mode', f'unknown mode {mode!r} (one of {", ".join(POLICIES)})')
    return None


def agent_step_problem(step: Any) -> Invalid | None:
    """An AgentStep (fish_msgs/msg/AgentStep, duck-typed) a display or a simulator can act on: a known
    mode and, when virtual fish are shown (any mode but no_stimulus), a finite target point within the
    viewport's margin (the fields its receivers use)."""
    bad = mode_problem(step.mode)
    if bad is not None:
        return Invalid(bad.kind, f'agent/step: {bad.message}')
    if step.mode != NO_STIMULUS:
        bad = point_problem(step.x_target, step.y_target, 'agent/step target')
        if bad is not None:
            return Invalid('target', bad.message)
    return None


def motion_problem(law: Any) -> Invalid | None:
    """A virtual-group motion law (``fish_core.virtual.LagMotion``, or a VirtualMotion message's values
    in one) that can be evaluated: start time >= 0, a finite start point within the viewport's
    margin, and when visible a finite target there and a finite 1/tau > 0."""
    if not math.isfinite(law.t0) or law.t0 < 0.0:
        return Invalid('stamp', f'virtual/motion has an invalid stamp ({law.t0!r} s)')
    bad = point_problem(law.x0, law.y0, 'virtual/motion start point')
    if bad is not None:
        return bad
    if law.visible:
        bad = point_problem(law.tx, law.ty, 'virtual/motion target')
        if bad is not None:
            return bad
        bad = number_problem(law.inv_tau, 'virtual/motion inv_tau')
        if bad is not None:
            return bad
        if law.inv_tau <= 0.0:
            return Invalid('inv_tau', f'virtual/motion inv_tau must be > 0, got {law.inv_tau!r}')
    return None
