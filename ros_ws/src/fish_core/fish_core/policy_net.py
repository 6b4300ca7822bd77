"""A trained deep-RL policy as a file, and its inference in numpy (no JAX: what the rig would run).

The policy is a multilayer perceptron from the observation of ``rl_obs`` to the logits of the |A|
actions: layers ``w0, b0, w1, b1, ...`` (``w_i`` of shape (out, in)), tanh between layers, none
after the last. The file (.npz) holds those arrays and ``meta``, a JSON string with at least
``obs_size``, ``num_actions`` and ``observation`` (the field names, which must be those of
``rl_obs.observation_fields``: a policy trained on another observation is refused).

Loading checks everything before anything runs (``npzfile.read_npz``: headers first, no pickles): a
missing, truncated or hostile file, shapes that do not chain, non-finite weights or another
observation are one :class:`PolicyError` naming the file.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .atomic import atomic_write
from .npzfile import NpzError, read_npz
from .rl_obs import obs_size, observation_fields

MAX_POLICY_BYTES = 16 * 1024 * 1024
MAX_LAYERS = 16


class PolicyError(ValueError):
    """A policy file that cannot be used (names the file)."""


def softmax(z: np.ndarray) -> np.ndarray:
    z = np.exp(z - z.max(axis=-1, keepdims=True))
    return z / z.sum(axis=-1, keepdims=True)


class PolicyNet:
    """The policy's layers [(w, b), ...] and metadata; ``probabilities(obs)``, ``greedy(obs)``."""

    def __init__(self, layers: Sequence[tuple[np.ndarray, np.ndarray]], meta: Mapping[str, Any]) -> None:
        self.layers = [(np.asarray(w, dtype=np.float64), np.asarray(b, dtype=np.float64)) for w, b in layers]
        self.meta = dict(meta)

    def logits(self, obs: np.ndarray) -> np.ndarray:
        h = np.asarray(obs, dtype=np.float64)
        for i, (w, b) in enumerate(self.layers):
            h = h @ w.T + b
            if i < len(self.layers) - 1:
                h = np.tanh(h)
        return h

    def probabilities(self, obs: np.ndarray) -> np.ndarray:
        return softmax(self.logits(obs))

    def greedy_and_probabilities(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(:meth:`greedy`, :meth:`probabilities`) from one pass through the layers (the agent's step)."""
        z = self.logits(obs)
        return np.argmax(z, axis=-1), softmax(z)

    def greedy(self, obs: np.ndarray) -> np.ndarray:
        """The most probable action index per observation (ties: the lowest index)."""
        return np.argmax(self.logits(obs), axis=-1)


def save_policy(path: str | os.PathLike[str], layers: Sequence[tuple[np.ndarray, np.ndarray]],
                meta: Mapping[str, Any]) -> Path:
    """Write the layers and ``meta`` (JSON-able; obs_size, num_actions, observation added) atomically."""
    num_actions = int(np.asarray(layers[-1][0]).shape[0])
    full = {**dict(meta), 'obs_size': obs_size(num_actions), 'num_actions': num_actions,
            'observation': list(observation_fields(num_actions)), 'activation': 'tanh'}
    arrays: dict[str, Any] = {}
    for i, (w, b) in enumerate(layers):
        arrays[f'w{i}'] = np.asarray(w, dtype=np.float64)
        arrays[f'b{i}'] = np.asarray(b, dtype=np.float64)
    arrays['meta'] = np.array(json.dumps(full, sort_keys=True))
    return atomic_write(path, lambda f: np.savez(f, **arrays))


def _meta(path: Path, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    raw = arrays.get('meta')
    if raw is None or raw.shape != () or raw.dtype.kind != 'U':
        raise PolicyError(f'policy file {path} has no metadata string "meta"')
    try:
        meta = json.loads(str(raw))
    except ValueError:
        meta = None
    if not isinstance(meta, dict):
        raise PolicyError(f'policy file {path}: "meta" is not a JSON mapping')
    return meta


def _layers(path: Path, arrays: dict[str, np.ndarray], n_in: int) -> list[tuple[np.ndarray, np.ndarray]]:
    layers = []
    for i in range(MAX_LAYERS + 1):
        if f'w{i}' not in arrays:
            break
        w, b = arrays[f'w{i}'], arrays.get(f'b{i}')
        if (b is None or w.ndim != 2 or b.shape != (w.shape[0],) or w.shape[1] != n_in
                or w.dtype.kind != 'f' or b.dtype.kind != 'f'):
            raise PolicyError(f'policy file {path}: layer {i} does not fit (w{i} {w.shape}, '
                              f'b{i} {None if b is None else b.shape}, {n_in} inputs)')
        if not (np.isfinite(w).all() and np.isfinite(b).all()):
            raise PolicyError(f'policy file {path}: layer {i} holds non-finite weights')
        layers.append((w, b))
        n_in = w.shape[0]
    if not layers or len(layers) > MAX_LAYERS:
        raise PolicyError(f'policy file {path} holds no layers w0, b0, ... (or more than {MAX_LAYERS})')
    return layers


def load_policy(path: str | os.PathLike[str]) -> PolicyNet:
    """Read and check a policy written by :func:`save_policy` (PolicyError naming the file)."""
    path = Path(path)
    try:
        arrays = read_npz(path, max_bytes=MAX_POLICY_BYTES)
    except NpzError as err:
        raise PolicyError(f'policy file {path} is unreadable: {err}') from None
    meta = _meta(path, arrays)
    num_actions = meta.get('num_actions')
    if not isinstance(num_actions, int) or not 2 <= num_actions <= 201:
        raise PolicyError(f'policy file {path}: meta num_actions must be an integer 2..201')
    if meta.get('observation') != list(observation_fields(num_actions)):
        raise PolicyError(f'policy file {path} was trained on another observation than fish_core.rl_obs')
    layers = _layers(path, arrays, obs_size(num_actions))
    if layers[-1][0].shape[0] != num_actions:
        raise PolicyError(f'policy file {path}: the last layer has {layers[-1][0].shape[0]} outputs, '
                          f'meta says {num_actions} actions')
    return PolicyNet(layers, meta)
