"""The rig's warm start: the offline-trained Q table a protocol's training starts from (cached)."""

from __future__ import annotations

import time
from pathlib import Path


def warm_start_path(cache_dir, p_ignore, n_train, seed, switch_every=0) -> Path:
    k = f'_K{switch_every:d}' if switch_every else ''
    return Path(cache_dir) / f'warm_start_q_p{p_ignore:g}_N{n_train:d}_seed{seed}{k}.npz'


def ensure_warm_start(path, p_ignore=0.6, n_train=1_000_000, seed=0, log=print, switch_every=0):
    """The offline-trained warm-start Q table at ``path`` -> (path, how).

    The science core's ``fish_core.study.ensure_warm_start_q`` does the work: it reuses the file
    when its metadata matches (p, N, seed, switch_every), else trains trial 0 of the study's (p, N)
    cell with the fast trainer (paper Table 1 sim parameters, 1/tau_virtual = 3 1/s) and saves it
    atomically. switch_every = 0 guides right only: the table `tools/sim_study --seed SEED` saves.
    K > 0 (the protocol's default, its own K) switches the target every K steps during training, so
    the table has also learned the states right after a switch (school at the far end), which a
    one-way training rarely visits; see tools/README.md for the measured difference.
    """
    from fish_core.learner import QTableError, load_q
    from fish_core.study import ensure_warm_start_q

    path = Path(path)
    before = None
    if path.exists():
        try:
            before = load_q(path)[1]
        except QTableError:
            before = None
    t0 = time.monotonic()
    log(f'protocol: warm start (p = {p_ignore:g}, N = {n_train:g}, seed {seed}, target switched every '
        f'{switch_every or "- (never)"} steps): {path}')
    _, meta = ensure_warm_start_q(path, p=p_ignore, N=int(n_train), seed=seed, switch_every=switch_every)
    how = 'cached' if before == meta else f'trained offline in {time.monotonic() - t0:.1f} s'
    return path, how
