"""Parameters of the paper's model (Tables 1-2 of Nishii & Kawashima), validated.

Every dataclass here is frozen and checks itself in ``__post_init__``; a bad value raises
:class:`ParameterError` whose message names the parameter (paper symbol in brackets), e.g.
``num_cells (W) must be an integer >= 2, got 1``.

Units: times in seconds, distances in viewport units (x relative to the viewport width, y to its
height), inverse time constants in 1/s.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Protocol

import numpy as np

#: Duration of one agent step in seconds (paper: step n is camera frame 10n at 10 fps -> 1 s).
STEP_PERIOD = 1.0
step_period = STEP_PERIOD   # name used in docs/model-api.md

#: Evaluation length of the simulation study (paper section 4.2.1, M = 9000).
EVAL_STEPS = 9000

#: State variants: 'paper' = (w_real, w_virtual); 'heading' adds the school's recent x heading
#: (0: not moving towards the target end over the last step, 1: moving towards it). See README.
STATE_VARIANTS = ('paper', 'heading')
HEADING_VALUES = 2


class ParameterError(ValueError):
    """A parameter is out of its valid range; the message names the parameter."""


class UniformRNG(Protocol):
    """What the model draws from: anything with ``.random() -> float`` in [0, 1) (a numpy Generator,
    ``reference.UniformStream``, ``fast.FastRNG``)."""

    def random(self) -> float:
        ...


def _is_int(value: object) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _is_real(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def check_int(name: str, value: int, minimum: int) -> int:
    if not _is_int(value) or value < minimum:
        raise ParameterError(f'{name} must be an integer >= {minimum}, got {value!r}')
    return int(value)


def check_real(name: str, value: float, low: float | None = None, high: float | None = None,
               low_open: bool = False, high_open: bool = False) -> float:
    """Check a finite real in [low, high] (``*_open`` makes that end exclusive)."""
    ok = _is_real(value) and math.isfinite(float(value))
    if ok and low is not None:
        ok = value > low if low_open else value >= low
    if ok and high is not None:
        ok = value < high if high_open else value <= high
    if not ok:
        lo = '-inf' if low is None else f'{low:g}'
        hi = 'inf' if high is None else f'{high:g}'
        interval = ('(' if low_open or low is None else '[') + f'{lo}, {hi}' + (
            ')' if high_open or high is None else ']')
        raise ParameterError(f'{name} must be a finite number in {interval}, got {value!r}')
    return float(value)


def check_positive(name: str, value: float) -> float:
    return check_real(name, value, low=0.0, low_open=True)


def check_direction(direction: int) -> int:
    if direction not in (1, -1) or isinstance(direction, bool):
        raise ParameterError(f'direction must be +1 (guide right) or -1 (guide left), got {direction!r}')
    return int(direction)


@dataclass(frozen=True)
class AgentParams:
    """Q-learning agent (paper Table 1): gamma, alpha, W, dw_max; plus the state variant."""

    gamma: float = 0.9          # discount factor, [0, 1]
    alpha: float = 0.1          # step size, (0, 1]
    num_cells: int = 10         # W, >= 2
    dw_max: int = 2             # max cell displacement per step, >= 1
    state_variant: str = 'paper'

    def __post_init__(self) -> None:
        check_real('gamma (discount factor)', self.gamma, 0.0, 1.0)
        check_real('alpha (step size)', self.alpha, 0.0, 1.0, low_open=True)
        check_int('num_cells (W)', self.num_cells, 2)
        check_int('dw_max (max cell displacement)', self.dw_max, 1)
        if self.state_variant not in STATE_VARIANTS:
            raise ParameterError(
                f'state_variant must be one of {", ".join(STATE_VARIANTS)}, got {self.state_variant!r}')

    @property
    def num_actions(self) -> int:
        return 2 * self.dw_max + 1

    @property
    def actions(self) -> np.ndarray:
        """Cell displacements; action index i <-> displacement i - dw_max."""
        return np.arange(-self.dw_max, self.dw_max + 1)

    @property
    def state_shape(self) -> tuple[int, ...]:
        if self.state_variant == 'heading':
            return (self.num_cells, self.num_cells, HEADING_VALUES)
        return (self.num_cells, self.num_cells)

    @property
    def q_shape(self) -> tuple[int, ...]:
        return self.state_shape + (self.num_actions,)


@dataclass(frozen=True)
class SchoolParams:
    """Simulated real-fish school (paper section 4.1, Table 1)."""

    dt_max: float = 3.0         # s, max segment duration (segments ~ U(0, dt_max])
    theta: float = 0.3          # viewport widths, max reaction distance
    p_ignore: float = 0.6       # probability of ignoring close virtual fish, [0, 1]
    dx_max: float = 0.2         # viewport widths, max x displacement of a random target
    dy_max: float = 0.2         # viewport heights, max y displacement of a random target
    inv_tau_real: float = 1.0   # 1/s, inverse time constant of the school's first-order lag

    def __post_init__(self) -> None:
        check_positive('dt_max (max segment duration, s)', self.dt_max)
        check_positive('theta (max reaction distance)', self.theta)
        check_real('p_ignore (p, ignore probability)', self.p_ignore, 0.0, 1.0)
        check_positive('dx_max (max x displacement)', self.dx_max)
        check_positive('dy_max (max y displacement)', self.dy_max)
        check_positive('inv_tau_real (1/tau_real, 1/s)', self.inv_tau_real)


@dataclass(frozen=True)
class VirtualParams:
    """Virtual fish motion: first-order lag towards the target point (sim Table 1: 3 1/s; rig: 1 1/s)."""

    inv_tau_virtual: float = 3.0

    def __post_init__(self) -> None:
        check_positive('inv_tau_virtual (1/tau_virtual, 1/s)', self.inv_tau_virtual)
