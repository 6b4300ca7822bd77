"""Tabular Q-learning (paper section 3.2): epsilon-greedy with eps_n = 1 - n/(N-1), greedy policy
with uniform random tie-breaking, and Q-table files (.npz, atomic write, no pickles).

Random draws (shared order with the fast trainer), from ``rng.random()`` (u in [0, 1)):
  - ``select``: u; explore if u < epsilon, then u -> action index int(u * |A|);
    otherwise ``greedy``.
  - ``greedy``: if k > 1 actions tie for the max, u -> the int(u * k)-th of them (in index order);
    no draw when the max is unique.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from .atomic import atomic_write
from .npzfile import MAX_BYTES, NpzError, read_npz
from .params import AgentParams, ParameterError, UniformRNG


class QTableError(ValueError):
    """A Q-table file is missing, unreadable or has the wrong shape (message names the file)."""


class QLearner:
    def __init__(self, params: AgentParams = AgentParams(), rng: UniformRNG | None = None,
                 q: npt.ArrayLike | None = None) -> None:
        self.params = params
        self.rng: UniformRNG = rng if rng is not None else np.random.default_rng()
        shape = params.q_shape
        if q is None:
            self.q = np.zeros(shape, dtype=np.float64)
        else:
            q = np.array(q, dtype=np.float64)
            if q.shape != shape:
                raise ParameterError(f'q must have shape {shape} for these parameters, got {q.shape}')
            self.q = q

    @staticmethod
    def epsilon(n: int, n_total: int) -> float:
        """eps_n = 1 - n/(N-1), clipped to [0, 1]; N <= 1 -> 0 (pure greedy)."""
        if n_total <= 1:
            return 0.0
        e = 1.0 - n / (n_total - 1)
        return min(max(e, 0.0), 1.0)

    def greedy(self, state: tuple[int, ...]) -> int:
        """Index of a maximal action in ``state``, ties broken uniformly at random."""
        row = self.q[tuple(state)]
        best = row[0]
        ties = [0]
        for a in range(1, row.shape[0]):
            v = row[a]
            if v > best:
                best = v
                ties = [a]
            elif v == best:
                ties.append(a)
        if len(ties) == 1:
            return ties[0]
        return ties[int(self.rng.random() * len(ties))]

    def select(self, state: tuple[int, ...], epsilon: float) -> int:
        """epsilon-greedy action index (paper's pi_n)."""
        if self.rng.random() < epsilon:
            return int(self.rng.random() * self.params.num_actions)
        return self.greedy(state)

    def update(self, state: tuple[int, ...], action_index: int, reward: float,
               next_state: tuple[int, ...]) -> float:
        """Q(s,a) <- Q(s,a) + alpha [r + gamma max_a' Q(s',a') - Q(s,a)]; returns the new Q(s,a)."""
        p = self.params
        idx = tuple(state) + (int(action_index),)
        q_sa = self.q[idx]
        m = self.q[tuple(next_state)].max()
        new = q_sa + p.alpha * (reward + p.gamma * m - q_sa)
        self.q[idx] = new
        return new


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def save_q(path: str | os.PathLike[str], q: npt.ArrayLike, metadata: Mapping[str, Any] | None = None,
           check: Callable[[Path], object] | None = None) -> Path:
    """Write ``q`` and ``metadata`` (JSON-able dict, stored as the string array ``meta``) to ``path``
    atomically (temp file in the same folder, fsync, os.replace). ``check(temp_path)`` may refuse the
    new file before it replaces the old one (see atomic_write)."""
    meta = json.dumps(_jsonable(dict(metadata or {})), sort_keys=True)
    q = np.asarray(q, dtype=np.float64)
    return atomic_write(path, lambda f: np.savez(f, q=q, meta=np.array(meta)), check=check)


def load_q(path: str | os.PathLike[str],
           expected_shape: Sequence[int] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
    """Read a Q table written by :func:`save_q` -> (q, metadata). Raises QTableError naming the file
    (missing, truncated, corrupt, pickled objects, wrong shape or dtype, non-finite values, metadata
    that is not a JSON mapping); headers are checked before any array is allocated
    (:func:`fish_core.npzfile.read_npz`), and never more than the expected table is read."""
    path = Path(path)
    if not path.is_file():
        raise QTableError(f'Q table file {path} does not exist')
    limit = MAX_BYTES if expected_shape is None else 8 * math.prod(expected_shape) + 1024 * 1024
    try:
        arrays = read_npz(path, max_bytes=limit)
    except NpzError as err:
        raise QTableError(f'Q table file {path} is unreadable or corrupt: {err}') from None
    if 'q' not in arrays:
        raise QTableError(f'Q table file {path} has no array "q"')
    raw = arrays['q']
    if raw.dtype.kind not in 'fiu':
        raise QTableError(f'Q table file {path}: array "q" must hold real numbers, got dtype {raw.dtype}')
    q = np.array(raw, dtype=np.float64)
    meta: Any = {}
    if 'meta' in arrays:
        try:
            meta = json.loads(str(arrays['meta'][()]) if arrays['meta'].ndim == 0 else '')
        except (ValueError, TypeError) as err:
            raise QTableError(f'Q table file {path}: metadata "meta" is not a JSON string ({err})') from None
        if not isinstance(meta, dict):
            raise QTableError(f'Q table file {path}: metadata "meta" must be a JSON mapping, got '
                              f'{type(meta).__name__}')
    if expected_shape is not None and q.shape != tuple(expected_shape):
        raise QTableError(f'Q table file {path} has shape {q.shape}, expected {tuple(expected_shape)}')
    if not np.all(np.isfinite(q)):
        raise QTableError(f'Q table file {path} contains non-finite values')
    return q, meta
