"""A small PPO-shaped policy with numpy-only weights for the tests (no training, no JAX)."""

import numpy as np

from fish_core.params import AgentParams
from fish_core.policy_net import PolicyNet
from fish_core.rl_obs import obs_size

A = AgentParams().num_actions


def random_net(seed=0, hidden=8):
    """One tanh layer of ``hidden`` between the observation and the |A| logits, random weights."""
    rng = np.random.default_rng(seed)
    layers = [(rng.normal(0, 1.0, (hidden, obs_size(A))), rng.normal(0, 0.1, hidden)),
              (rng.normal(0, 1.0, (A, hidden)), rng.normal(0, 0.1, A))]
    return PolicyNet(layers, {'num_actions': A})
