"""tools/rl_study's tasks, run by the sweep engine's workers: train a policy (the table or PPO) on
its school, then the protocol evaluation of it on every evaluation school (the centroid model and
individual-based schools of 1, 5, 8 fish). Plain functions of a task dict; training seeded by (seed,
learner, school) only, the evaluation by (seed, evaluation school): every policy of a seed meets
the same draws on a school."""

from __future__ import annotations

import os
import socket
import time
from dataclasses import asdict

import numpy as np

from fish_core import AgentParams, SchoolParams, VirtualParams
from fish_core.rl_env import NO_STIMULUS, SchoolSpec, VecSchoolEnv

EVAL_SEED = 20_000


def school_of(task):
    """The task's training school: the centroid model, or the individual-based one of ``n_fish``."""
    if task.get('school', 'centroid') == 'ibm':
        return SchoolSpec('ibm', p_ignore=task['p'], n_fish=task['n_fish'])
    return SchoolSpec(p_ignore=task['p'])


def policy_name(task):
    """A trained policy by what it learned on (``ppo_centroid_trained``); a baseline by itself."""
    if task['policy'] in ('q_table', 'ppo'):
        return f'{task["policy"]}_{task.get("school", "centroid")}_trained'
    return task['policy']


def train_table(task):
    """Q-learning by the fast trainer (of the task's school), in ``curve_points`` chunks (the curve:
    mean training reward of each chunk, epsilon-greedy as it trains) -> (q, curve)."""
    from fish_core.fast import FastRNG, FastSim
    agent = AgentParams()
    rng = FastRNG.from_seed([task['seed'], 1])
    if task.get('school', 'centroid') == 'ibm':
        from fish_core.ibm import IBMParams
        from fish_core.ibm_fast import FastIBM
        sim = FastIBM(IBMParams(n_fish=task['n_fish'], p_ignore=task['p']), agent, VirtualParams(), rng)
    else:
        sim = FastSim(agent, SchoolParams(p_ignore=task['p']), VirtualParams(), rng)
    q = sim.new_q()
    N, chunks = task['q_steps'], max(1, min(task['curve_points'], task['q_steps']))
    edges = np.linspace(0, N, chunks + 1).astype(int)
    curve, t0 = [], time.perf_counter()
    for a, b in zip(edges[:-1], edges[1:]):
        R = sim.run('train', int(b - a), q, n_start=int(a), n_total=N, switch_every=task['switch_every'])
        curve.append({'env_steps': int(b), 'wall_s': time.perf_counter() - t0, 'reward': R, 'guidance': R})
    return q, curve


def train_ppo(task):
    """PPO (tools/fishrig_tools/ppo.py) -> (policy layers, curve, config)."""
    from . import ppo
    cfg = ppo.PPOConfig(total_steps=task['ppo_steps'])
    if task['preset'] == 'quick':
        cfg = ppo.PPOConfig(total_steps=task['ppo_steps'], n_envs=16, rollout=64, epochs=2, hidden=16)
    env = VecSchoolEnv(cfg.n_envs, seed=10_000 + task['seed'], school=school_of(task),
                       reward=task['reward'], switch_every=task['switch_every'])
    nets, curve = ppo.train(env, cfg, task['seed'])
    return ppo.policy_layers(nets), curve, ppo.config_dict(cfg)


def chooser(policy, q=None, net=None):
    """actions(env, obs) of a policy for the evaluation (greedy table and PPO, the two baselines)."""
    A = AgentParams().num_actions
    if policy == 'stay_at_edge':
        return lambda env, obs: np.full(env.n_envs, A - 1)
    if policy == 'no_stimulus':
        return lambda env, obs: np.full(env.n_envs, NO_STIMULUS)
    if policy == 'ppo':
        return lambda env, obs: net.greedy(obs)

    def table(env, obs):
        wr, wv = env.mirrored_cells()
        return np.argmax(q[wr, wv], axis=-1)
    return table


def protocol_eval(task, choose, school, n_fish):
    """E steps from a fresh start on one school, target switched every K; the paper's statistics of
    x_real by direction (tools/transfer's cell_stats: its table layout) and R (mean guidance)."""
    from .transfer import cell_stats
    spec = (SchoolSpec(p_ignore=task['p']) if school == 'centroid'
            else SchoolSpec('ibm', p_ignore=task['p'], n_fish=n_fish))
    env = VecSchoolEnv(1, seed=EVAL_SEED + task['seed'], school=spec, switch_every=task['switch_every'])
    obs = env.reset()
    xs, ds, rs = [], [], []
    for _ in range(task['eval_steps']):
        obs, _, info = env.step(choose(env, obs))
        xs.append(info['x_real'][0])
        ds.append(info['direction'][0])
        rs.append(info['guidance'][0])
    st = cell_stats({'x_real': np.array(xs), 'direction': np.array(ds), 'reward': np.array(rs)},
                    task['seed'])
    return dict(st, R=st['mean_reward'])


def run(task):
    """One (policy, seed): train, evaluate; the result dict (``layers``/``q``: the trained policy)."""
    from fish_core.policy_net import PolicyNet
    t0 = time.perf_counter()
    policy = task['policy']
    out = dict(task, policy=policy_name(task), learner=policy, worker=socket.gethostname(),
               pid=os.getpid(), curve=[], train_wall_s=0.0)
    meta = {'seed': task['seed'], 'p_ignore': task['p'], 'switch_every': task['switch_every'],
            'source': 'tools/rl_study', 'school': task.get('school', 'centroid'),
            'n_fish': task['n_fish'] if task.get('school') == 'ibm' else None}
    net = q = None
    if policy == 'q_table':
        q, out['curve'] = train_table(task)
        out['q'], out['policy_meta'] = q, dict(meta, N=task['q_steps'], agent=asdict(AgentParams()))
    elif policy == 'ppo':
        layers, out['curve'], out['ppo'] = train_ppo(task)
        net = PolicyNet(layers, {})
        out['layers'], out['policy_meta'] = layers, dict(meta, steps=task['ppo_steps'], ppo=out['ppo'],
                                                         reward=task['reward'])
    out['train_wall_s'] = time.perf_counter() - t0
    choose = chooser(policy, q, net)
    out['evals'] = [dict(protocol_eval(task, choose, school, n), policy=out['policy'], school_model=school,
                         n_fish=n, seed=task['seed']) for school, n in task['eval_schools']]
    return out
