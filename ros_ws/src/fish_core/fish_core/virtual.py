"""Virtual fish: the displayed group's centroid follows a first-order lag to its target point
(paper eq. virtual-movement), integrated exactly; position available at any instant."""

from __future__ import annotations

from collections.abc import Sequence

from .lag import lag_step
from .params import VirtualParams


class VirtualFish:
    """Centroid of the virtual group. ``set_target`` at a step start, then ``position_at(t)`` gives
    the closed-form position t seconds later and ``advance(dt)`` commits dt seconds of motion."""

    def __init__(self, params: VirtualParams = VirtualParams(), xy0: Sequence[float] = (0.5, 0.5)) -> None:
        self.params = params
        self.position = (float(xy0[0]), float(xy0[1]))
        self.target = self.position

    def set_target(self, xy: Sequence[float]) -> None:
        self.target = (float(xy[0]), float(xy[1]))

    def position_at(self, t: float) -> tuple[float, float]:
        k = self.params.inv_tau_virtual
        return (lag_step(self.position[0], self.target[0], k, t),
                lag_step(self.position[1], self.target[1], k, t))

    def advance(self, dt: float) -> tuple[float, float]:
        self.position = self.position_at(dt)
        return self.position
