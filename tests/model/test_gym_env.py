"""Gymnasium env: passes the env checker, reproducible from reset(seed=...), same dynamics as the
reference."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from fish_core import AgentParams, SchoolParams, VirtualParams
from fish_core import reference as ref
from fish_core.gym_env import ENV_ID, FishSchoolEnv, register_env


@pytest.mark.parametrize('variant', ['paper', 'heading'])
def test_check_env(variant):
    env = FishSchoolEnv(state_variant=variant)
    check_env(env, skip_render_check=True)
    assert env.observation_space == gym.spaces.MultiDiscrete(AgentParams(state_variant=variant).state_shape)
    assert env.action_space == gym.spaces.Discrete(5)


def test_seeded_and_matches_reference():
    env = FishSchoolEnv(p_ignore=0.3, max_episode_steps=200)
    actions = np.random.default_rng(0).integers(0, 5, 200)
    runs = []
    for _ in range(2):
        obs, _ = env.reset(seed=42)
        traj = [tuple(obs)]
        for a in actions:
            obs, r, term, trunc, info = env.step(int(a))
            assert -1.0 <= r <= 1.0 and not term
            traj.append((tuple(obs), r))
        assert trunc
        runs.append(traj)
    assert runs[0] == runs[1]
    # the same generator state drives the reference directly -> same trajectory
    rng = np.random.default_rng(np.random.SeedSequence(42))
    env2 = FishSchoolEnv(p_ignore=0.3)
    env2.reset(seed=42)
    sim = ref.ReferenceSim(AgentParams(), SchoolParams(p_ignore=0.3), VirtualParams(), env2.np_random)
    env3 = FishSchoolEnv(p_ignore=0.3)
    env3.reset(seed=42)
    for a in actions[:50]:
        r_sim, s_sim = sim.step(int(a))
        obs, r_env, *_ = env3.step(int(a))
        assert tuple(obs) == s_sim and r_env == r_sim
    del rng


def test_register_and_make():
    assert register_env() == ENV_ID
    register_env()      # idempotent
    env = gym.make(ENV_ID, p_ignore=0.0)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs) and 'x_real' in info
    env.close()


def test_bad_action_refused():
    env = FishSchoolEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(7)
