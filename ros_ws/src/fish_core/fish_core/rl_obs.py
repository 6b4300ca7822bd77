"""What a deep-RL policy sees and is rewarded with (issue 19): the rig's measurements, normalised.

The one definition of the observation, for the vectorised environment (``rl_env``), the Gymnasium
wrapper and, later, the agent node (numpy only: no numba, no JAX, no gymnasium here).

The tracker gives the school's centroid and spread, never individual fish, so that is all a policy
gets. Positions are in the mirrored frame of the table (x = 1 is the target end: x_m = x guiding
right, 1 - x guiding left), so a policy learned for one direction applies to both, like the table.

Observation vector, float32, ``OBS_SIZE`` = 16 + |A| entries (``OBSERVATION_FIELDS`` names them):

| entries | what | normalisation |
|---|---|---|
| 0..5 | the centroid now and at the 2 steps before: x_m, y for t, t-1, t-2 | 2v - 1, in [-1, 1] |
| 6, 7 | velocity over the last step: x_m(t) - x_m(t-1), y(t) - y(t-1) | / 0.2 (the walk's largest step) |
| 8, 9 | the spread: standard deviations of the school's pixels along x and y | / 0.25 viewport |
| 10, 11 | the virtual group's centroid x_m, y | 2v - 1 |
| 12 | the target direction (+1 right, -1 left, absolute) | as is |
| 13..15 | n steps since the last switch: sin, cos of pi n / K, n / K | K = switch period (0s if none) |
| 16.. | the last action, one-hot over Δw = -2..2 (all 0: none yet, or no stimulus) | |

At a fresh start the history holds the start position (velocity 0). The centroid school model has no
spread (it is a point): its spread entries are 0. The direction entry is redundant on a symmetric
tank (positions are mirrored); it is kept for a rig that is not symmetric.

Rewards (``REWARDS``): ``guidance`` is the paper's r_n (``cells.reward``: 2(x - 0.5) guiding right,
computed by the compiled school models, which the identity tests hold to it); ``cohesion`` is
r_n - ``COHESION_WEIGHT`` * min(1, sqrt(var_x + var_y) / 0.25): guidance minus a penalty for a
spread-out school (on the centroid model it equals r_n, as the spread is 0).
"""

from __future__ import annotations

import math

import numpy as np

from .params import ParameterError

HISTORY = 3
VELOCITY_SCALE = 0.2
SPREAD_SCALE = 0.25
COHESION_WEIGHT = 0.5
REWARDS = ('guidance', 'cohesion')
BASE_FIELDS = (tuple(f'{c}_{k}' for k in range(HISTORY) for c in ('x', 'y'))
               + ('vx', 'vy', 'spread_x', 'spread_y', 'x_virtual', 'y_virtual', 'direction',
                  'switch_sin', 'switch_cos', 'switch_frac'))


def observation_fields(num_actions: int) -> tuple[str, ...]:
    """Names of the observation's entries, in order."""
    return BASE_FIELDS + tuple(f'last_action_{i}' for i in range(num_actions))


def obs_size(num_actions: int) -> int:
    return len(BASE_FIELDS) + num_actions


def check_reward(name: str) -> str:
    if name not in REWARDS:
        raise ParameterError(f'reward must be one of {", ".join(REWARDS)}, got {name!r}')
    return name


def shaped_reward(guidance: np.ndarray, spread: np.ndarray, name: str) -> np.ndarray:
    """The selected reward from r_n (``guidance``, per env) and the spread (std x, std y per env)."""
    if check_reward(name) == 'guidance':
        return np.asarray(guidance, dtype=np.float64)
    s = np.sqrt(np.sum(np.asarray(spread, dtype=np.float64) ** 2, axis=-1)) / SPREAD_SCALE
    return np.asarray(guidance, dtype=np.float64) - COHESION_WEIGHT * np.minimum(s, 1.0)


class ObservationBuilder:
    """Observations of ``n`` rigs (or simulated envs) from their absolute measurements.

    ``reset(centroid, virtual)`` at a fresh start, then after every step ``push(centroid, spread,
    virtual, action)`` with absolute viewport coordinates ((n, 2) arrays), the action index taken
    (-1: no stimulus); ``direction`` (n,) and ``steps_since_switch`` are set by the caller.
    ``observe()`` -> (n, OBS_SIZE) float32."""

    def __init__(self, n: int, num_actions: int, switch_every: int = 0) -> None:
        self.n, self.num_actions, self.switch_every = int(n), int(num_actions), int(switch_every)
        self.centroids = np.zeros((self.n, HISTORY, 2))      # absolute, newest first
        self.spread = np.zeros((self.n, 2))
        self.virtual = np.zeros((self.n, 2))
        self.last_action = np.full(self.n, -1, dtype=np.int64)
        self.direction = np.ones(self.n, dtype=np.int64)
        self.steps_since_switch = np.zeros(self.n, dtype=np.int64)

    def reset(self, centroid: np.ndarray, virtual: np.ndarray, spread: np.ndarray | None = None) -> None:
        self.centroids[:] = np.asarray(centroid, dtype=np.float64)[:, None, :]
        self.virtual[:] = virtual
        self.spread[:] = 0.0 if spread is None else spread
        self.last_action[:] = -1
        self.direction[:] = 1
        self.steps_since_switch[:] = 0

    def push(self, centroid: np.ndarray, spread: np.ndarray, virtual: np.ndarray,
             action: np.ndarray) -> None:
        self.centroids[:, 1:] = self.centroids[:, :-1]
        self.centroids[:, 0] = centroid
        self.spread[:] = spread
        self.virtual[:] = virtual
        self.last_action[:] = action

    def mirrored_x(self, x: np.ndarray) -> np.ndarray:
        """Absolute x -> mirrored x (1 = the target end) under each env's direction."""
        d = self.direction.reshape((-1,) + (1,) * (np.ndim(x) - 1))
        return np.where(d == 1, x, 1.0 - x)

    def observe(self) -> np.ndarray:
        out = np.zeros((self.n, obs_size(self.num_actions)), dtype=np.float32)
        xm = self.mirrored_x(self.centroids[:, :, 0])
        y = self.centroids[:, :, 1]
        out[:, 0:2 * HISTORY:2] = 2.0 * xm - 1.0
        out[:, 1:2 * HISTORY:2] = 2.0 * y - 1.0
        k = 2 * HISTORY
        out[:, k] = (xm[:, 0] - xm[:, 1]) / VELOCITY_SCALE
        out[:, k + 1] = (y[:, 0] - y[:, 1]) / VELOCITY_SCALE
        out[:, k + 2:k + 4] = self.spread / SPREAD_SCALE
        out[:, k + 4] = 2.0 * self.mirrored_x(self.virtual[:, 0]) - 1.0
        out[:, k + 5] = 2.0 * self.virtual[:, 1] - 1.0
        out[:, k + 6] = self.direction
        if self.switch_every > 0:
            phase = self.steps_since_switch / self.switch_every
            out[:, k + 7] = np.sin(math.pi * phase)
            out[:, k + 8] = np.cos(math.pi * phase)
            out[:, k + 9] = phase
        acted = self.last_action >= 0
        out[np.flatnonzero(acted), len(BASE_FIELDS) + self.last_action[acted]] = 1.0
        return out
