"""Gymnasium environment of the paper's task: the simulated school (section 4.1) guided by the
virtual fish (section 3.1), so other RL libraries can be tried on the same MDP.

- action: Discrete(2*dw_max + 1), index i <-> cell displacement i - dw_max (mirrored frame);
- observation: the paper's state (w_real, w_virtual) as MultiDiscrete([W, W])
  (``state_variant='heading'``: MultiDiscrete([W, W, 2]));
- reward: r = 2(x_real - 0.5) guiding right (direction=+1), 2(0.5 - x_real) left;
- no terminal state; episodes are truncated after ``max_episode_steps`` (default 9000 = M).
All randomness comes from ``self.np_random`` (seeded by ``reset(seed=...)``). The dynamics are
``reference.ReferenceSim`` step for step.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .params import EVAL_STEPS, AgentParams, SchoolParams, VirtualParams, check_int
from .reference import ReferenceSim

ENV_ID = 'fishrig/FishSchool-v0'


class FishSchoolEnv(gym.Env):
    metadata = {'render_modes': []}

    def __init__(self, p_ignore: float = 0.6, agent: AgentParams | None = None,
                 school: SchoolParams | None = None, virtual: VirtualParams | None = None, direction: int = 1,
                 max_episode_steps: int = EVAL_STEPS, state_variant: str = 'paper') -> None:
        super().__init__()
        self.agent = agent if agent is not None else AgentParams(state_variant=state_variant)
        self.school_params = school if school is not None else SchoolParams(p_ignore=p_ignore)
        self.virtual_params = virtual if virtual is not None else VirtualParams()
        self.direction = direction
        self.max_episode_steps = check_int('max_episode_steps', max_episode_steps, 1)
        self.action_space = spaces.Discrete(self.agent.num_actions)
        self.observation_space = spaces.MultiDiscrete(np.array(self.agent.state_shape, dtype=np.int64))
        self._sim: ReferenceSim | None = None
        self._t = 0

    def _obs(self, state: tuple[int, ...]) -> np.ndarray:
        return np.array(state, dtype=np.int64)

    def _info(self):
        (xr, yr), (xv, yv) = self._sim.school.position, self._sim.virtual.position
        return {'x_real': xr, 'y_real': yr, 'x_virtual': xv, 'y_virtual': yv,
                'school_reacting': self._sim.school.reacting, 'step': self._t}

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._sim = ReferenceSim(self.agent, self.school_params, self.virtual_params, self.np_random,
                                 direction=self.direction)
        self._t = 0
        return self._obs(self._sim.state()), self._info()

    def step(self, action: int | np.integer) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._sim is None:
            raise RuntimeError('call reset() before step()')
        if not self.action_space.contains(action):
            raise ValueError(f'action must be in {self.action_space}, got {action!r}')
        r, s2 = self._sim.step(int(action))
        self._t += 1
        truncated = self._t >= self.max_episode_steps
        return self._obs(s2), float(r), False, truncated, self._info()


def register_env(env_id: str = ENV_ID, **kwargs: Any) -> str:
    """Register FishSchoolEnv with gymnasium (idempotent) so ``gymnasium.make(env_id)`` works."""
    if env_id not in gym.registry:
        gym.register(id=env_id, entry_point='fish_core.gym_env:FishSchoolEnv', kwargs=kwargs)
    return env_id
