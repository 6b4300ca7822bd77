"""Virtual fish: the displayed group's centroid follows a first-order lag to its target point
(paper eq. virtual-movement), integrated exactly; position available at any instant."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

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


@dataclass(frozen=True)
class LagMotion:
    """The virtual group's motion from time ``t0`` on, as the display publishes it (virtual/motion):
    a first-order lag from (x0, y0) towards the fixed target (tx, ty) with 1/tau = ``inv_tau``.
    ``visible`` False: no virtual fish are shown (the school never reacts to them).

    The display, the simulated school and the agent all evaluate this one closed form, so in strict
    lockstep they agree on the group's position at any instant to the last bit (and with
    :class:`VirtualFish`, which the reference simulation uses, at the same instants)."""

    t0: float
    x0: float
    y0: float
    tx: float
    ty: float
    inv_tau: float
    visible: bool = True

    def position_at(self, t: float) -> tuple[float, float]:
        """Centroid at absolute time ``t`` (>= t0): target + (x0 - target) exp(-inv_tau (t - t0))."""
        dt = t - self.t0
        return (lag_step(self.x0, self.tx, self.inv_tau, dt), lag_step(self.y0, self.ty, self.inv_tau, dt))

    def rebased(self, t: float, target: tuple[float, float] | None = None, visible: bool | None = None,
                ) -> LagMotion:
        """The same motion seen from ``t`` on (start point = the position at t), optionally with a new
        target or visibility: what the display publishes when a step changes the law."""
        x, y = self.position_at(t)
        tx, ty = target if target is not None else (self.tx, self.ty)
        return LagMotion(t, x, y, float(tx), float(ty), self.inv_tau,
                         self.visible if visible is None else visible)
