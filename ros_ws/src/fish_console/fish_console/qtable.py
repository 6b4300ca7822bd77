"""The agent's Q table for the page (no rclpy): its values for the current state, and the whole table
as a heat map; or, when the agent runs a PPO policy (``policy:=ppo``), that policy's file (its
probabilities come live with each step, on agent/policy, in the page's state).

The agent keeps its table in memory and writes it atomically to its ``checkpoint`` file (when it starts
and every ``checkpoint_every`` steps; tools/graph and the protocol set one) and starts from its
``q_table`` file. The console reads the newer of the two that exists, with the core's loader
``fish_core.learner.load_q`` (.npz read with allow_pickle=False, headers checked before anything is
allocated: no pickles), and says which file and how old it is. File names come from the agent's
parameters, never from a request.
"""

from __future__ import annotations

import os

import numpy as np

from fish_core.learner import QTableError, load_q
from fish_core.policy_net import PolicyError, load_policy


def newest_table(paths):
    """The existing path with the newest modification time among ``paths`` ('' entries ignored)."""
    best = None
    for p in paths:
        if p and os.path.isfile(p):
            t = os.path.getmtime(p)
            if best is None or t > best[1]:
                best = (p, t)
    return best


def table_view(q: np.ndarray, meta: dict, path: str, mtime: float, state=None) -> dict:
    """JSON-able view: shape, actions (delta w, mirrored cells), per-state max and argmax (heat map over
    w_real x w_virtual; the heading variant is shown per heading), and Q(state, .) if a state is given."""
    q = np.asarray(q, float)
    n_actions = q.shape[-1]
    dw_max = (n_actions - 1) // 2
    out = {
        'kind': 'table',
        'path': path,
        'mtime': mtime,
        'shape': list(q.shape),
        'actions': list(range(-dw_max, dw_max + 1)),
        'source': meta.get('source'),
        'step': meta.get('step', meta.get('train_steps_done')),
        'variant': 'heading' if q.ndim == 4 else 'paper',
    }
    planes = [q] if q.ndim == 3 else [q[:, :, h, :] for h in range(q.shape[2])]
    out['max'] = [np.round(p.max(axis=-1), 5).tolist() for p in planes]
    out['argmax'] = [(p.argmax(axis=-1) - dw_max).tolist() for p in planes]
    out['range'] = [float(q.min()), float(q.max())]
    out['q'] = np.round(q, 5).tolist()
    out['state_q'] = None
    if state is not None:
        idx = tuple(int(s) for s in state)
        if len(idx) == q.ndim - 1 and all(0 <= i < n for i, n in zip(idx, q.shape)):
            out['state_q'] = np.round(q[idx], 5).tolist()
    return out


def read_table(paths, state=None):
    """table_view of the newest existing file among ``paths``; None if there is none.
    QTableError (naming the file) if it is unreadable."""
    best = newest_table(paths)
    if best is None:
        return None
    q, meta = load_q(best[0])
    return table_view(q, meta, best[0], best[1], state)


def policy_view(path: str) -> dict:
    """JSON-able view of the agent's PPO policy file (``fish_core.policy_net.load_policy``: checked, no
    pickles): its actions (delta w, mirrored cells), layer sizes and where it came from. PolicyError
    (naming the file) if it is unreadable."""
    net = load_policy(path)
    n_actions = int(net.meta['num_actions'])
    dw_max = (n_actions - 1) // 2
    meta = net.meta
    return {'kind': 'ppo', 'path': path, 'mtime': os.path.getmtime(path),
            'actions': list(range(-dw_max, dw_max + 1)),
            'layers': [int(net.layers[0][0].shape[1])] + [int(w.shape[0]) for w, _ in net.layers],
            'source': meta.get('source'), 'steps': meta.get('steps'), 'seed': meta.get('seed'),
            'school': meta.get('school'), 'switch_every': meta.get('switch_every')}


__all__ = ['PolicyError', 'QTableError', 'newest_table', 'policy_view', 'read_table', 'table_view']
