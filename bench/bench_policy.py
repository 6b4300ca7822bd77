"""The agent's step with a PPO policy (q_agent policy:=ppo, issue 19): the time of one step's
inference (the observation from fish_core.rl_obs and the numpy MLP of fish_core.policy_net) and of
the agent core's whole step (AgentCore.on_centroid: state, observation, policy, target), p50 and p99
per step, against the target of 1 ms at p99. The policy is rl_study's shape (2 tanh layers of 64;
--policy FILE: a saved one, e.g. runs/rl_study/ppo_policy.npz).

    source env.sh && python bench/bench_policy.py [--steps 5000] [--policy FILE]
"""

import argparse
import time

import numpy as np

from fish_core.params import AgentParams
from fish_core.policy_net import PolicyNet, load_policy
from fish_core.rl_obs import obs_size
from q_agent.agent_core import AgentConfig, AgentCore

TARGET_P99_MS = 1.0


def rl_study_shaped(hidden=64, seed=0):
    A = AgentParams().num_actions
    rng = np.random.default_rng(seed)
    sizes = [obs_size(A), hidden, hidden, A]
    return PolicyNet([(rng.normal(0, 0.3, (o, i)), rng.normal(0, 0.1, o))
                      for i, o in zip(sizes[:-1], sizes[1:])], {'num_actions': A})


def percentiles(seconds):
    ms = np.asarray(seconds) * 1e3
    return float(np.percentile(ms, 50)), float(np.percentile(ms, 99))


def time_steps(net, steps, clock=time.perf_counter):
    """(inference times, whole-step times) of ``steps`` learned steps of the core, in seconds of
    ``clock``."""
    core = AgentCore(AgentConfig(mode='learned', policy='ppo', switch_every=60), np.random.default_rng(0),
                     policy_net=net)
    rng = np.random.default_rng(1)
    infer, whole = [], []
    for k in range(steps):
        x, y, xv = rng.random(3)
        core.on_virtual(xv, 0.5, float(k))
        t0 = clock()
        core.on_centroid(x, y, float(k), float(k))
        whole.append(clock() - t0)
        t0 = clock()
        core.actor.act(core.actor.builder.observe())
        infer.append(clock() - t0)
    return infer, whole


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--steps', type=int, default=5000)
    ap.add_argument('--policy', default=None, help='a saved policy file (default: rl_study-shaped, random)')
    args = ap.parse_args()
    net = load_policy(args.policy) if args.policy else rl_study_shaped()
    shape = ' x '.join(str(w.shape[1]) for w, _ in net.layers) + f' x {net.layers[-1][0].shape[0]}'
    time_steps(net, 200)                     # warm caches
    print(f'policy {args.policy or "rl_study-shaped (random weights)"}: MLP {shape}, {args.steps} steps')
    # wall time includes the host's preemptions (a loaded machine's p99); CPU time is the step's own
    for name, clock in (('wall', time.perf_counter), ('CPU', time.thread_time)):
        infer, whole = time_steps(net, args.steps, clock)
        (i50, i99), (w50, w99) = percentiles(infer), percentiles(whole)
        print(f'{name:>4}: inference (observation + MLP + softmax) p50 {i50:.3f} ms  p99 {i99:.3f} ms; '
              f'agent core step (AgentCore.on_centroid) p50 {w50:.3f} ms  p99 {w99:.3f} ms')
    print(f'p99 CPU of the whole step against the {TARGET_P99_MS} ms target: {w99 / TARGET_P99_MS:.2f}x '
          f'({"within" if w99 < TARGET_P99_MS else "OVER"})')


if __name__ == '__main__':
    main()
