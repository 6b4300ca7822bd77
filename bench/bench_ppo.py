"""PPO's training throughput on this machine (issue 19): environment steps per second of
tools/fishrig_tools/ppo.py (rollouts, network and updates together) and of the vectorised envs alone
(fish_core.rl_env, random actions), on the centroid school and the 5-fish individual-based one.

Rates are per CPU second of this process (time.process_time: the host's load does not halve them,
though a loaded host still slows them through caches) and per wall second. The first update of each
PPO run (JAX's compilation) is left out.

    source env.sh && python bench/bench_ppo.py [--updates 5]
"""

import argparse
import os
import time

import numpy as np

from fish_core.rl_env import SchoolSpec, VecSchoolEnv
from fishrig_tools import ppo


def env_rate(school, n_envs, steps):
    env = VecSchoolEnv(n_envs, seed=0, school=school, switch_every=60)
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 5, size=(steps, n_envs))
    env.step(actions[0])
    c0, w0 = time.process_time(), time.perf_counter()
    for a in actions[1:]:
        env.step(a)
    n = (steps - 1) * n_envs
    return n / (time.process_time() - c0), n / (time.perf_counter() - w0)


def ppo_rate(school, updates):
    cfg = ppo.PPOConfig()
    per_update = cfg.n_envs * cfg.rollout
    env = VecSchoolEnv(cfg.n_envs, seed=0, school=school, switch_every=60)
    ppo.train(env, ppo.PPOConfig(total_steps=per_update), seed=0)          # compile
    c0, w0 = time.process_time(), time.perf_counter()
    ppo.train(env, ppo.PPOConfig(total_steps=updates * per_update), seed=0)
    n = updates * per_update
    return n / (time.process_time() - c0), n / (time.perf_counter() - w0)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--updates', type=int, default=5, help='timed PPO updates per school (default 5)')
    args = ap.parse_args()
    print(f'host load (1 min): {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores')
    schools = {'centroid': SchoolSpec(), 'ibm 5 fish': SchoolSpec('ibm', n_fish=5)}
    for name, school in schools.items():
        cpu, wall = env_rate(school, 64, 200 if school.model == 'centroid' else 40)
        print(f'envs alone, {name}, 64 envs: {cpu:,.0f} steps per CPU s, {wall:,.0f} per wall s')
    for name, school in schools.items():
        cpu, wall = ppo_rate(school, args.updates)
        print(f'PPO training, {name}: {cpu:,.0f} env steps per CPU s, {wall:,.0f} per wall s')


if __name__ == '__main__':
    main()
