"""The learned mode from a PPO policy file (``policy:=ppo``): the observation of ``fish_core.rl_obs``
built from what the agent receives, and the policy's greedy action (numpy: ``fish_core.policy_net``;
no JAX, no rclpy here).

What goes into the observation at each step (``rl_obs.ObservationBuilder``, the env's own builder): the
school's centroid (x_real, y_real) and the two before it, the virtual group's position at the boundary
(the display's law in strict lockstep, else the latest virtual/centroid; the viewport centre (0.5, 0.5)
when none is shown, as at an env's reset), the school's spread (``spread_std`` of school/spread, which
the tracker and the individual-based fish_sim publish beside each centroid with its stamp: the standard
deviations sqrt(var_x), sqrt(var_y), as the individual-based envs measure them; the agent core picks the
one of the step, see q_agent's README; 0 when nothing publishes one, as the centroid model, a point, and
its envs), the target direction, the steps since the last switch over the agent's ``switch_every``, and
the action index taken at the previous step (-1: nothing shown). After a missed boundary (or at the
first step) the history restarts from the current centroid, as an env's reset does.

Greedy (argmax of the logits, ties to the lowest index), as the paper's and rl_study's evaluations
are; the probabilities (softmax) are kept for the agent to publish.
"""

from __future__ import annotations

import math

import numpy as np

from fish_core.policy_net import PolicyNet
from fish_core.rl_obs import ObservationBuilder

CENTRE = (0.5, 0.5)


def spread_std(var_x: float, var_y: float) -> tuple[float, float]:
    """The observation's spread from school/spread's variances (viewport^2), as ``rl_env`` takes it
    from the measured moments: sqrt of each, a rounding below 0 counted as 0."""
    return math.sqrt(max(var_x, 0.0)), math.sqrt(max(var_y, 0.0))


class PPOActor:
    def __init__(self, net: PolicyNet, num_actions: int) -> None:
        self.net = net
        self.builder = ObservationBuilder(1, num_actions)
        self.started = False
        self.last_action = -1              # index taken at the previous step (-1: none shown)
        self.probabilities: np.ndarray | None = None

    def observe(self, x: float, y: float, xv: float, yv: float, direction: int, steps_since_switch: int,
                switch_every: int, after_gap: bool, spread: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
        """The (1, OBS_SIZE) observation of this step (call once per step, every mode); ``spread``:
        the school's standard deviations along x and y (``spread_std``)."""
        b = self.builder
        self.probabilities = None          # until the learned mode acts on this observation
        centroid = np.array([[x, y]], dtype=np.float64)
        virtual = np.array([[xv, yv] if math.isfinite(xv) and math.isfinite(yv) else CENTRE])
        sd = np.array([spread], dtype=np.float64)
        if after_gap or not self.started:
            b.reset(centroid, virtual, sd)
            self.started = True
        else:
            b.push(centroid, sd, virtual, np.array([self.last_action]))
        b.direction[:] = direction
        b.steps_since_switch[:] = steps_since_switch
        b.switch_every = int(switch_every)
        return b.observe()

    def act(self, obs: np.ndarray) -> int:
        """The greedy action index; ``probabilities`` holds the policy's distribution."""
        action, probabilities = self.net.greedy_and_probabilities(obs)
        self.probabilities = probabilities[0]
        return int(action[0])

    def taken(self, action_index: int | None) -> None:
        """The action index the step took (None: nothing shown), for the next observation."""
        self.last_action = -1 if action_index is None else int(action_index)
