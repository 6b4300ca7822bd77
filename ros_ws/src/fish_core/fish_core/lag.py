"""Exact first-order lag: dx/dt = inv_tau * (target - x), integrated in closed form."""

from __future__ import annotations

import math
from typing import overload

import numpy as np


@overload
def lag_factor(inv_tau: float, dt: float) -> float:
    ...


@overload
def lag_factor(inv_tau: float | np.ndarray, dt: float | np.ndarray) -> float | np.ndarray:
    ...


def lag_factor(inv_tau: float | np.ndarray, dt: float | np.ndarray) -> float | np.ndarray:
    """exp(-inv_tau * dt) (math.exp on scalars, so the fast trainer can reproduce it bit for bit)."""
    if np.ndim(inv_tau) == 0 and np.ndim(dt) == 0:
        return math.exp(-float(inv_tau) * float(dt))
    return np.exp(-np.asarray(inv_tau, dtype=float) * np.asarray(dt, dtype=float))


@overload
def lag_step(x: float, target: float, inv_tau: float, dt: float) -> float:
    ...


@overload
def lag_step(x: float | np.ndarray, target: float | np.ndarray, inv_tau: float | np.ndarray,
             dt: float | np.ndarray) -> float | np.ndarray:
    ...


def lag_step(x: float | np.ndarray, target: float | np.ndarray, inv_tau: float | np.ndarray,
             dt: float | np.ndarray) -> float | np.ndarray:
    """Position after ``dt`` seconds of lag from ``x`` towards a fixed ``target``.

    x(t + dt) = target + (x(t) - target) * exp(-inv_tau * dt). Works on floats and numpy arrays.
    """
    f = lag_factor(inv_tau, dt)
    if np.ndim(x) == 0 and np.ndim(target) == 0 and np.ndim(f) == 0:
        return target + (x - target) * f
    x = np.asarray(x, dtype=float)
    target = np.asarray(target, dtype=float)
    return target + (x - target) * f
