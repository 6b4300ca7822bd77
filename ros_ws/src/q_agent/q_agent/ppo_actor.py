"""The learned mode from a PPO policy file (``policy:=ppo``): the observation of ``fish_core.rl_obs``
built from what the agent receives, and the policy's greedy action (numpy: ``fish_core.policy_net``;
no JAX, no rclpy here).

What goes into the observation at each step (``rl_obs.ObservationBuilder``, the env's own builder):
the school's centroid (x_real, y_real) and the two before it, the virtual group's position at the
boundary (the display's law in strict lockstep, else the latest virtual/centroid; the viewport
centre (0.5, 0.5) when none is shown, as at an env's reset), the spread (0 here: school/spread, which
the tracker and the individual-based fish_sim publish beside each centroid, is not read yet: strict
lockstep would have to wait for it as for the centroid to stay deterministic; the centroid model's
envs have 0 too, the individual-based ones the silhouettes' standard deviations), the
target direction, the steps since the last switch over the agent's ``switch_every``, and the action
index taken at the previous step (-1: nothing shown). After a missed boundary (or at the first
step) the history restarts from the current centroid, as an env's reset does.

Greedy (argmax of the logits, ties to the lowest index), as the paper's and rl_study's evaluations
are; the probabilities (softmax) are kept for the agent to publish.
"""

from __future__ import annotations

import math

import numpy as np

from fish_core.policy_net import PolicyNet
from fish_core.rl_obs import ObservationBuilder

CENTRE = (0.5, 0.5)


class PPOActor:
    def __init__(self, net: PolicyNet, num_actions: int) -> None:
        self.net = net
        self.builder = ObservationBuilder(1, num_actions)
        self.started = False
        self.last_action = -1              # index taken at the previous step (-1: none shown)
        self.probabilities: np.ndarray | None = None

    def observe(self, x: float, y: float, xv: float, yv: float, direction: int, steps_since_switch: int,
                switch_every: int, after_gap: bool) -> np.ndarray:
        """The (1, OBS_SIZE) observation of this step (call once per step, every mode)."""
        b = self.builder
        self.probabilities = None          # until the learned mode acts on this observation
        centroid = np.array([[x, y]], dtype=np.float64)
        virtual = np.array([[xv, yv] if math.isfinite(xv) and math.isfinite(yv) else CENTRE])
        if after_gap or not self.started:
            b.reset(centroid, virtual)
            self.started = True
        else:
            b.push(centroid, np.zeros((1, 2)), virtual, np.array([self.last_action]))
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
