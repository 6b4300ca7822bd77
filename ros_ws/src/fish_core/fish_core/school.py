"""Simulated real-fish school (paper section 4.1): centroid only, continuous time.

The centroid moves by a first-order lag (1/tau_real) towards a target point that is re-drawn at
segment boundaries; segment durations are drawn from U(0, dt_max] (as ``dt_max * (1 - u)`` with
u ~ U[0, 1)). Segment boundaries fall anywhere in continuous time, not on agent steps: ``advance``
integrates piecewise (exactly) up to each boundary inside the interval and evaluates the reaction
test with the virtual group's position AT that instant.

At a boundary (order of random draws, shared with the fast trainer):
  1. u -> duration dt_max * (1 - u)
  2. if virtual fish exist and |x_virtual - x_real| <= theta: u -> react if u < 1 - p
  3. if not reacting: u, u -> (dx, dy) = (dx_max (2u - 1), dy_max (2u - 1)); target = x_real + (dx, dy)
     else target = x_virtual
  4. target clipped to the viewport [0, 1]^2 (walls; the paper is silent). Because both the start
     point and every target lie in [0, 1]^2, the centroid never leaves the viewport.
The first call to ``advance`` starts the first segment at t = 0.

``rng`` is anything with ``.random() -> float in [0, 1)`` (a numpy Generator, or the shared
uniform stream of the identity tests).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Sequence

from .lag import lag_factor
from .params import ParameterError, SchoolParams, UniformRNG, check_real


class SchoolModel:
    def __init__(self, params: SchoolParams, rng: UniformRNG, x0: Sequence[float] = (0.5, 0.5)) -> None:
        self.params = params
        self.rng = rng
        self.position = (check_real('x0[0] (start x)', x0[0], 0.0, 1.0),
                         check_real('x0[1] (start y)', x0[1], 0.0, 1.0))
        self.target = self.position
        self.segment_remaining = 0.0    # 0 -> a segment starts at the next advance()
        self.reacting = False           # whether the current segment is a reaction to the virtual fish
        self.boundaries = 0             # number of segment boundaries so far
        self._theta2 = params.theta * params.theta
        self._p_react = 1.0 - params.p_ignore

    # -- pieces -----------------------------------------------------------------------------------
    def _move(self, dt: float) -> None:
        """Exact lag over dt seconds towards the current target."""
        f = lag_factor(self.params.inv_tau_real, dt)
        x, y = self.position
        tx, ty = self.target
        self.position = (tx + (x - tx) * f, ty + (y - ty) * f)

    def _new_segment(self, virtual_xy: tuple[float, float] | None) -> None:
        p = self.params
        rng = self.rng
        self.segment_remaining = p.dt_max * (1.0 - rng.random())
        x, y = self.position
        react = False
        if virtual_xy is not None:
            vx, vy = virtual_xy
            dx = vx - x
            dy = vy - y
            if dx * dx + dy * dy <= self._theta2:
                react = rng.random() < self._p_react
        if react:
            tx, ty = vx, vy
        else:
            tx = x + p.dx_max * (2.0 * rng.random() - 1.0)
            ty = y + p.dy_max * (2.0 * rng.random() - 1.0)
        self.target = (min(max(tx, 0.0), 1.0), min(max(ty, 0.0), 1.0))
        self.reacting = react
        self.boundaries += 1

    # -- public -----------------------------------------------------------------------------------
    def advance(self, dt: float,
                virtual_xy: Callable[[float], tuple[float, float]] | tuple[float, float] | None
                ) -> tuple[float, float]:
        """Move the school forward by dt seconds (a finite number >= 0; ParameterError otherwise).

        ``virtual_xy``: the virtual group's position as (x, y) (held constant over dt), ``None`` when
        no virtual fish are shown (the school never reacts), or a callable ``t -> (x, y)`` giving
        its position t seconds after the start of this call (exact virtual motion).
        """
        if isinstance(dt, bool) or not isinstance(dt, numbers.Real) or not math.isfinite(dt) or dt < 0:
            # NaN and inf would never reach the end of the interval: refused, never a hang
            raise ParameterError(f'dt (s) must be a finite number >= 0, got {dt!r}')
        t = 0.0
        while True:
            left = dt - t
            if self.segment_remaining > left:
                self._move(left)
                self.segment_remaining -= left
                return self.position
            piece = self.segment_remaining
            self._move(piece)
            t += piece
            v: tuple[float, float] | None
            if callable(virtual_xy):
                v = virtual_xy(t)
            else:
                v = virtual_xy
            self._new_segment(v)
