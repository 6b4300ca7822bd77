"""PPO on CPU with JAX (issue 19): a policy and a value network (equinox MLPs), optax's Adam, clipped
surrogate, generalised advantage estimation, on the vectorised envs of ``fish_core.rl_env``.

Offline only (tools/rl_study): the rig runs the trained policy through ``fish_core.policy_net`` in
numpy, so no node ever imports JAX. Deterministic per seed: the networks' initial weights and the
action draws come from ``jax.random.PRNGKey(seed)``, the minibatch order from numpy's generator of the
seed, the envs' streams from their own seed; XLA runs on one thread (set before JAX is imported),
which also keeps two dask workers on a 2-core machine from fighting over the cores.

The task is continuing (the envs never end), so the advantages bootstrap from the value of the
state after each rollout and no step is a terminal one.
"""

from __future__ import annotations

import functools
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

os.environ.setdefault('XLA_FLAGS', '--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1')
os.environ.setdefault('JAX_PLATFORMS', 'cpu')

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

# compiled XLA programs are kept on disk (as numba's caches are): a worker that starts later loads them
# instead of compiling the update again (~5 CPU s)
JAX_CACHE = Path(__file__).resolve().parents[2] / 'runs' / 'cache' / 'jax'
jax.config.update('jax_compilation_cache_dir', str(JAX_CACHE))
jax.config.update('jax_persistent_cache_min_compile_time_secs', 0.5)


@dataclass(frozen=True)
class PPOConfig:
    """PPO's hyperparameters (defaults: the usual ones for small discrete tasks; gamma 0.95 looks
    about 20 steps ahead, the school's reaction to the virtual fish takes a few)."""
    total_steps: int = 1_000_000     # environment steps (all envs together)
    n_envs: int = 64
    rollout: int = 32                # steps per env between updates (64 x 32 = 2048 per update)
    epochs: int = 4
    minibatches: int = 4
    learning_rate: float = 3e-4
    gamma: float = 0.95
    gae_lambda: float = 0.95
    clip: float = 0.2
    entropy: float = 0.01
    value_coef: float = 0.5
    max_grad_norm: float = 0.5
    hidden: int = 64
    depth: int = 2


class Networks(eqx.Module):
    policy: eqx.nn.MLP
    value: eqx.nn.MLP


def make_networks(obs_size: int, num_actions: int, cfg: PPOConfig, key: jax.Array) -> Networks:
    kp, kv = jax.random.split(key)
    return Networks(eqx.nn.MLP(obs_size, num_actions, cfg.hidden, cfg.depth, activation=jnp.tanh, key=kp),
                    eqx.nn.MLP(obs_size, 'scalar', cfg.hidden, cfg.depth, activation=jnp.tanh, key=kv))


def policy_layers(nets: Networks) -> list[tuple[np.ndarray, np.ndarray]]:
    """The policy MLP's (w, b) per layer, for fish_core.policy_net (tanh between layers)."""
    return [(np.asarray(lin.weight), np.asarray(lin.bias)) for lin in nets.policy.layers]


@eqx.filter_jit
def _act(nets, obs, key):
    logits = jax.vmap(nets.policy)(obs)
    action = jax.random.categorical(key, logits)
    logp = jax.nn.log_softmax(logits)[jnp.arange(obs.shape[0]), action]
    return action, logp, jax.vmap(nets.value)(obs)


@eqx.filter_jit
def _values(nets, obs):
    return jax.vmap(nets.value)(obs)


def _loss(nets, obs, actions, old_logp, adv, returns, clip, entropy, value_coef):
    logits = jax.vmap(nets.policy)(obs)
    logp_all = jax.nn.log_softmax(logits)
    logp = logp_all[jnp.arange(obs.shape[0]), actions]
    ratio = jnp.exp(logp - old_logp)
    surrogate = jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - clip, 1 + clip) * adv).mean()
    ent = -(jnp.exp(logp_all) * logp_all).sum(axis=-1).mean()
    v_loss = ((jax.vmap(nets.value)(obs) - returns) ** 2).mean()
    return -surrogate - entropy * ent + value_coef * v_loss


@eqx.filter_jit
def _update(nets, opt_state, optimiser, batch, clip, entropy, value_coef):
    grads = eqx.filter_grad(_loss)(nets, *batch, clip, entropy, value_coef)
    updates, opt_state = optimiser.update(grads, opt_state, nets)
    return eqx.apply_updates(nets, updates), opt_state


@functools.lru_cache(maxsize=8)
def optimiser_for(learning_rate: float, max_grad_norm: float) -> optax.GradientTransformation:
    """One optimiser object per setting: the jitted update takes it as a static argument, so a new
    object would compile the update again."""
    return optax.chain(optax.clip_by_global_norm(max_grad_norm), optax.adam(learning_rate))


def advantages(rewards: np.ndarray, values: np.ndarray, last_value: np.ndarray, gamma: float,
               lam: float) -> tuple[np.ndarray, np.ndarray]:
    """GAE over a rollout (T, n) of a continuing task -> (advantages, returns)."""
    adv = np.zeros_like(rewards)
    running = np.zeros(rewards.shape[1])
    for t in range(rewards.shape[0] - 1, -1, -1):
        nxt = last_value if t == rewards.shape[0] - 1 else values[t + 1]
        delta = rewards[t] + gamma * nxt - values[t]
        running = delta + gamma * lam * running
        adv[t] = running
    return adv, adv + values


def _rollout(env, nets, obs, key, T):
    n = env.n_envs
    buf = {'obs': np.zeros((T, n, env.obs_size), np.float32), 'actions': np.zeros((T, n), np.int32),
           'logp': np.zeros((T, n), np.float32), 'values': np.zeros((T, n), np.float32),
           'rewards': np.zeros((T, n)), 'guidance': np.zeros((T, n))}
    for t in range(T):
        key, k = jax.random.split(key)
        a, logp, v = _act(nets, jnp.asarray(obs), k)
        a = np.asarray(a)
        buf['obs'][t], buf['actions'][t], buf['logp'][t], buf['values'][t] = obs, a, logp, v
        obs, r, info = env.step(a)
        buf['rewards'][t], buf['guidance'][t] = r, info['guidance']
    return buf, obs, key


def _learn(nets, opt_state, optimiser, buf, last_value, cfg, rng):
    adv, ret = advantages(buf['rewards'], buf['values'].astype(np.float64), last_value, cfg.gamma,
                          cfg.gae_lambda)
    flat = [buf['obs'].reshape(-1, buf['obs'].shape[-1]), buf['actions'].reshape(-1),
            buf['logp'].reshape(-1), adv.reshape(-1).astype(np.float32), ret.reshape(-1).astype(np.float32)]
    flat[3] = (flat[3] - flat[3].mean()) / (flat[3].std() + 1e-8)
    size = flat[0].shape[0] // cfg.minibatches
    for _ in range(cfg.epochs):
        order = rng.permutation(flat[0].shape[0])
        for m in range(cfg.minibatches):
            idx = order[m * size:(m + 1) * size]
            batch = tuple(jnp.asarray(x[idx]) for x in flat)
            nets, opt_state = _update(nets, opt_state, optimiser, batch, cfg.clip, cfg.entropy,
                                      cfg.value_coef)
    return nets, opt_state


def train(env, cfg: PPOConfig, seed: int, progress=None) -> tuple[Networks, list[dict]]:
    """PPO on ``env`` (a fish_core.rl_env.VecSchoolEnv with cfg.n_envs envs) for cfg.total_steps
    steps -> (networks, learning curve: one row per update with env_steps, wall_s, the mean reward
    and the mean guidance reward r_n of its rollout). ``progress(steps)`` after each update."""
    if env.n_envs != cfg.n_envs:
        raise ValueError(f'the env has {env.n_envs} envs, the config {cfg.n_envs}')
    key = jax.random.PRNGKey(seed)
    key, k = jax.random.split(key)
    nets = make_networks(env.obs_size, env.num_actions, cfg, k)
    optimiser = optimiser_for(cfg.learning_rate, cfg.max_grad_norm)
    opt_state = optimiser.init(eqx.filter(nets, eqx.is_array))
    rng = np.random.default_rng(seed)
    obs = env.reset()
    curve, steps, t0 = [], 0, time.perf_counter()
    per_update = cfg.n_envs * cfg.rollout
    for _ in range(max(1, cfg.total_steps // per_update)):
        buf, obs, key = _rollout(env, nets, obs, key, cfg.rollout)
        last_value = np.asarray(_values(nets, jnp.asarray(obs)), dtype=np.float64)
        nets, opt_state = _learn(nets, opt_state, optimiser, buf, last_value, cfg, rng)
        steps += per_update
        curve.append({'env_steps': steps, 'wall_s': time.perf_counter() - t0,
                      'reward': float(buf['rewards'].mean()), 'guidance': float(buf['guidance'].mean())})
        if progress is not None:
            progress(per_update)
    return nets, curve


def config_dict(cfg: PPOConfig) -> dict:
    return asdict(cfg)
