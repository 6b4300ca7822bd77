"""The deep-RL envs (fish_core.rl_env, rl_obs): the same trajectories as the reference for the same
draws, the observation's layout and normalisation, seeding, the rewards and bad input."""

import numpy as np
import pytest

from fish_core import AgentParams, ParameterError, SchoolParams
from fish_core import reference as ref
from fish_core.fast import FastRNG
from fish_core.rl_env import NO_STIMULUS, SchoolSpec, VecSchoolEnv
from fish_core.rl_obs import COHESION_WEIGHT, obs_size, observation_fields, shaped_reward


@pytest.mark.parametrize('switch_every', [0, 7])
def test_batch_follows_the_reference_step_by_step(switch_every):
    """Three envs, each its own prerecorded stream, random actions and no-stimulus steps: positions,
    rewards and the absolute x equal ReferenceSim's (mirrored at the same switches) to the bit."""
    rng = np.random.default_rng(5)
    n_envs, steps = 3, 60
    streams = [rng.random(20000) for _ in range(n_envs)]
    env = VecSchoolEnv(n_envs, school=SchoolSpec(p_ignore=0.3), switch_every=switch_every,
                       rngs=[FastRNG.from_stream(s) for s in streams])
    sims = [ref.ReferenceSim(AgentParams(), SchoolParams(p_ignore=0.3), rng=ref.UniformStream(s))
            for s in streams]
    direction = 1
    for n in range(steps):
        actions = rng.integers(-1, 5, size=n_envs)
        _, r, info = env.step(actions)
        for i, sim in enumerate(sims):
            r_ref, _ = sim.step(None if actions[i] == NO_STIMULUS else int(actions[i]))
            assert r[i] == r_ref
            assert info['direction'][i] == direction
        if switch_every and (n + 1) % switch_every == 0:
            for sim in sims:
                sim.mirror()
            direction = -direction
        for i, sim in enumerate(sims):
            assert tuple(env.batch.sims[i, 0:4]) == sim.school.position + sim.virtual.position
            x = sim.school.position[0]          # the absolute x: the mirrored one under the direction
            assert info['x_real'][i] == (x if direction == 1 else 1.0 - x)


def test_observation_layout_and_scale():
    env = VecSchoolEnv(2, seed=1, switch_every=4)
    obs = env.reset()
    assert obs.shape == (2, obs_size(5)) == (2, len(observation_fields(5)))
    assert obs.dtype == np.float32
    np.testing.assert_array_equal(obs[:, :6], 0.0)          # (0.5, 0.5) three times, 2v - 1
    np.testing.assert_array_equal(obs[:, 12], 1.0)          # guiding right
    np.testing.assert_array_equal(obs[:, 16:], 0.0)         # no action yet
    for _ in range(4):
        obs, _, info = env.step(np.array([4, 0]))
    fields = observation_fields(5)
    np.testing.assert_array_equal(obs[:, fields.index('direction')], -1.0)   # switched after step 4
    assert obs[0, fields.index('last_action_4')] == 1.0 and obs[1, fields.index('last_action_0')] == 1.0
    x = info['x_real']
    np.testing.assert_allclose(obs[:, 0], 2 * (1 - x) - 1, atol=1e-6)      # mirrored, guiding left
    assert np.all(np.abs(obs) <= 5.0)


def test_seeded_runs_repeat_and_differ_by_seed():
    def run(seed):
        env = VecSchoolEnv(4, seed=seed, switch_every=60)
        return np.array([env.step(np.full(4, 4))[1] for _ in range(50)])
    np.testing.assert_array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


def test_rewards_and_the_ibm_school():
    env = VecSchoolEnv(2, seed=0, school=SchoolSpec('ibm', n_fish=5), reward='cohesion')
    for _ in range(5):
        obs, r, info = env.step(np.array([4, NO_STIMULUS]))
    spread = obs[:, 8:10].astype(float) * 0.25
    assert np.all(spread > 0)                                 # five fish have a spread
    assert np.all(r < info['guidance'])
    np.testing.assert_allclose(r, shaped_reward(info['guidance'], spread, 'cohesion'), atol=1e-6)
    np.testing.assert_allclose(info['guidance'] - r,
                               COHESION_WEIGHT * np.minimum(np.hypot(*spread.T) / 0.25, 1), atol=1e-6)


def test_bad_input_is_refused_with_the_name():
    with pytest.raises(ParameterError, match='reward'):
        VecSchoolEnv(1, reward='speed')
    with pytest.raises(ParameterError, match='school model'):
        SchoolSpec('fluid')
    env = VecSchoolEnv(2)
    with pytest.raises(ParameterError, match='actions'):
        env.step(np.array([5, 0]))
    with pytest.raises(ParameterError, match='one index per env'):
        env.step(np.array([1]))


def test_policy_file_round_trip_and_hostile_files(tmp_path):
    from fish_core.policy_net import PolicyError, load_policy, save_policy
    rng = np.random.default_rng(0)
    layers = [(rng.normal(size=(8, obs_size(5))), rng.normal(size=8)), (rng.normal(size=(5, 8)), np.zeros(5))]
    path = save_policy(tmp_path / 'p.npz', layers, {'seed': 1})
    net = load_policy(path)
    obs = VecSchoolEnv(2).reset()
    expected = np.tanh(obs @ layers[0][0].T + layers[0][1]) @ layers[1][0].T
    np.testing.assert_allclose(net.logits(obs), expected)
    np.testing.assert_allclose(net.probabilities(obs).sum(axis=1), 1.0)
    assert net.meta['seed'] == 1 and net.greedy(obs).shape == (2,)
    data = path.read_bytes()
    (tmp_path / 'cut.npz').write_bytes(data[:len(data) // 2])
    np.savez(tmp_path / 'pickled.npz', w0=np.array([object()], dtype=object), meta=np.array('{}'))
    save_policy(tmp_path / 'bad_shape.npz', [(np.zeros((5, 3)), np.zeros(5))], {})
    save_policy(tmp_path / 'nan.npz', [(np.full((5, obs_size(5)), np.nan), np.zeros(5))], {})
    for name, message in (('cut.npz', 'unreadable'), ('pickled.npz', 'unreadable'),
                          ('bad_shape.npz', 'does not fit'), ('nan.npz', 'non-finite'),
                          ('absent.npz', 'does not exist')):
        with pytest.raises(PolicyError, match=message) as err:
            load_policy(tmp_path / name)
        assert str(tmp_path / name) in str(err.value) and '\n' not in str(err.value)
