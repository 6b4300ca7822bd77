"""policy:=ppo in the agent's core (no ROS): the observation is the env's (fish_core.rl_obs, one
definition), the learned mode acts greedily from the policy, the rig does not train it, and the
agent's logic never imports JAX."""

import math
import subprocess
import sys

import numpy as np
import pytest
from helpers.ppo_policy import A, random_net

from fish_core.params import AgentParams, ParameterError
from fish_core.policy_net import save_policy
from fish_core.rl_obs import obs_size
from q_agent.agent_core import AgentConfig, AgentCore


def ppo_core(net, **kw):
    return AgentCore(AgentConfig(policy='ppo', **{'mode': 'learned', **kw}), np.random.default_rng(0),
                     policy_net=net)


def test_the_agents_observation_and_actions_are_the_envs():
    """The core fed an env's trajectory (centroid, virtual group at each boundary) sees the env's
    observation and takes the policy's greedy action, across direction switches."""
    from fish_core.rl_env import VecSchoolEnv
    K = 7
    net = random_net()
    env = VecSchoolEnv(1, seed=5, switch_every=K)
    obs = env.reset()
    core = ppo_core(net, switch_every=K)
    for k in range(40):
        (x, y), (xv, yv) = env.obs.centroids[0, 0], env.obs.virtual[0]
        core.on_virtual(xv, yv, float(k))
        rec, _ = core.on_centroid(x, y, float(k), float(k))
        np.testing.assert_array_equal(core.actor.builder.observe(), obs)
        a = int(net.greedy(obs)[0])
        assert rec.action == a - AgentParams().dw_max and rec.direction == env.direction[0]
        np.testing.assert_allclose(core.actor.probabilities, net.probabilities(obs)[0])
        obs, _, _ = env.step(np.array([a]))


def test_the_agent_sees_the_individual_based_schools_spread_as_the_env_does():
    """On the individual-based school the core fed each boundary's centroid, virtual group and
    school/spread (the measured variances, what fish_sim publishes beside the centroid) sees the env's
    observation, its spread entries included."""
    from fish_core.rl_env import SchoolSpec, VecSchoolEnv
    K = 7
    net = random_net(1)
    env = VecSchoolEnv(1, seed=5, school=SchoolSpec(model='ibm'), switch_every=K)
    obs = env.reset()
    core = ppo_core(net, switch_every=K)
    for k in range(30):
        (x, y), (xv, yv) = env.obs.centroids[0, 0], env.obs.virtual[0]
        var_x, var_y = env.batch.sims[0].measured[2:4]
        core.on_virtual(xv, yv, float(k))
        core.on_spread(float(var_x), float(var_y), float(k), float(k))
        core.on_centroid(x, y, float(k), float(k))
        np.testing.assert_array_equal(core.actor.builder.observe(), obs)
        assert obs[0, 8] > 0 and obs[0, 9] > 0             # not the centroid model's point
        obs, _, _ = env.step(np.array([int(net.greedy(obs)[0])]))


def test_which_spread_a_step_takes_and_when_strict_lockstep_waits_for_it():
    core = ppo_core(random_net())
    core.on_spread(0.04, 0.01, 1.0, 1.0)
    core.on_centroid(0.5, 0.5, 1.0, 1.0)
    assert core.actor.builder.spread[0].tolist() == [0.2, 0.1]          # its own stamp
    core.on_spread(0.09, 0.0, 1.9, 1.9)
    core.on_centroid(0.5, 0.5, 2.0, 2.0)
    assert core.actor.builder.spread[0].tolist() == [0.3, 0.0]          # else the latest, if fresh
    core.on_centroid(0.5, 0.5, 3.0, 3.0)
    assert core.actor.builder.spread[0].tolist() == [0.0, 0.0]          # none within stale_timeout
    for bad in ((math.nan, 0.01), (0.01, math.inf), (2.0, 0.01)):
        core.on_spread(*bad, 4.0, 4.0)
        assert core.rejection is not None and 'school/spread' in core.rejection.message
    strict = ppo_core(random_net(), strict_lockstep=True)
    assert not strict.spread_pending(0.5, 0.5, 1.0)        # nothing publishes a spread (centroid model)
    strict.spread_source = True
    assert strict.spread_pending(0.5, 0.5, 1.0)            # a boundary's tick: waits for its spread
    assert not strict.spread_pending(0.5, 0.5, 1.1)        # between boundaries: no step, no wait
    assert not strict.spread_pending(math.nan, math.nan, 1.0)      # no school seen: no spread comes
    strict.on_spread(0.01, 0.01, 1.0, 1.0)
    assert not strict.spread_pending(0.5, 0.5, 1.0)
    table = AgentCore(AgentConfig(strict_lockstep=True, mode='learned'), np.random.default_rng(0))
    table.spread_source = True
    assert not table.spread_pending(0.5, 0.5, 2.0)         # the table ignores the spread


def test_other_modes_keep_the_history_and_publish_no_probabilities():
    core = ppo_core(random_net(), mode='stay_at_edge')
    rec, _ = core.on_centroid(0.3, 0.4, 0.0, 0.0)
    assert core.actor.probabilities is None and rec.action == AgentParams().dw_max
    assert core.actor.last_action == A - 1
    core.request_mode('no_stimulus')
    core.on_centroid(0.35, 0.4, 1.0, 1.0)
    assert core.actor.last_action == -1
    core.request_mode('learned')
    rec, _ = core.on_centroid(0.4, 0.4, 2.0, 2.0)
    obs = core.actor.builder.observe()[0]
    assert obs[0] == pytest.approx(2 * 0.4 - 1) and obs[2] == pytest.approx(2 * 0.35 - 1)
    assert core.actor.probabilities is not None and rec.q_max == 0.0


def test_the_rig_does_not_train_a_ppo_policy():
    with pytest.raises(ParameterError, match='mode train needs policy table'):
        AgentConfig(policy='ppo', mode='train')
    core = ppo_core(random_net())
    with pytest.raises(ParameterError, match='mode train'):
        core.request_mode('train')
    with pytest.raises(ParameterError, match='policy must be one of'):
        AgentConfig(policy='dqn')
    with pytest.raises(ParameterError, match='policy_file'):
        AgentCore(AgentConfig(policy='ppo', mode='learned'))


def test_a_saved_policy_acts_like_the_one_in_memory(tmp_path):
    from fish_core.policy_net import load_policy
    net = random_net(3)
    loaded = load_policy(save_policy(tmp_path / 'p.npz', net.layers, {'seed': 3}))
    obs = np.random.default_rng(1).normal(size=(50, obs_size(A))).astype(np.float32)
    np.testing.assert_array_equal(loaded.greedy(obs), net.greedy(obs))


def test_the_agents_logic_never_imports_jax():
    code = ('import sys; import q_agent.agent_core, q_agent.ppo_actor, fish_core.policy_net; '
            'from q_agent.agent_core import AgentConfig; AgentConfig(policy="ppo", mode="learned"); '
            'print(sorted(m for m in sys.modules if m.split(".")[0] in ("jax", "jaxlib", "optax")))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == '[]', out.stderr
