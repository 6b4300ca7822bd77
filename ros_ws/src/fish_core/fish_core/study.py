"""The simulation study of section 4.2 (grid of p x N, trials, heuristic baseline) on the fast
trainer, as plain functions: seeding, one trial, the warm-start Q table for the rig.

Seeding: every trial has its own generator, ``FastRNG.from_seed(trial_key(...))``, keyed by
(seed, kind, state variant, p, N, trial) only — so a trial's result does not depend on which other
trials run, in which order, or on how many worker processes (``tools/sim_study --jobs``). The same
holds for the ``lanes`` stream (``run_trial_group``: a lane's numbers are its own).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from .learner import QTableError, load_q, save_q
from .params import (
    EVAL_STEPS,
    STATE_VARIANTS,
    AgentParams,
    ParameterError,
    SchoolParams,
    VirtualParams,
    check_int,
)

GRID_P = (0.0, 0.3, 0.6, 0.9)
GRID_N = tuple(10 ** k for k in range(2, 8))
TRIALS = 10
HEURISTIC_TRIALS = 10
WARM_START_P = 0.6
WARM_START_N = 10 ** 6
KIND_LEARNED, KIND_HEURISTIC = 0, 1


def p_key(p: float) -> int:
    return int(round(float(p) * 1000))


def trial_key(seed: int, kind: int, variant: str, p: float, N: int, trial: int) -> list[int]:
    """Entropy for numpy.random.SeedSequence of one trial."""
    return [int(seed), int(kind), STATE_VARIANTS.index(variant), p_key(p), int(N), int(trial)]


def q_table_name(p: float, N: int, variant: str = 'paper') -> str:
    """File name of the trial-0 Q table of (p, N): q_p0.6_N1000000.npz (heading: q_heading_p...)."""
    prefix = 'q' if variant == 'paper' else f'q_{variant}'
    return f'{prefix}_p{float(p):g}_N{int(N)}.npz'


def school_fields(school_model: str = 'centroid', n_fish: int = 5, k_neighbours: int = 2) -> dict[str, Any]:
    """What a task adds to run on the individual-based school (``{}`` for the centroid model):
    the school's parameters (fish_core.ibm.IBMParams; its p is the task's p)."""
    if school_model == 'centroid':
        return {}
    if school_model != 'ibm':
        raise ParameterError(f'school_model must be centroid or ibm, got {school_model!r}')
    from .ibm import IBMParams
    return {'school_model': 'ibm', 'ibm': asdict(IBMParams(n_fish=n_fish, k_neighbours=k_neighbours))}


def school_metadata(task: dict[str, Any]) -> dict[str, Any]:
    """The school a task trained on, for its Q table's metadata."""
    if task.get('school_model', 'centroid') == 'centroid':
        return {'school_model': 'centroid'}
    return {'school_model': 'ibm', 'ibm': {k: v for k, v in task['ibm'].items() if k != 'virtual_offsets'}}


def _school_runs(task: dict[str, Any], agent: AgentParams, virtual: VirtualParams,
                 key: list[int]) -> tuple[Callable[[], tuple[float, np.ndarray]], Callable[[], float]]:
    """(train and evaluate, evaluate the heuristic) of a task on its school: the centroid model
    (fast trainer, stream keyed by ``key``) or the individual-based one (``key`` + (1, number of
    fish, k): a centroid trial's stream is unchanged)."""
    from .fast import FastRNG
    N, M, switch = task['N'], task['M'], task.get('switch_every', 0)
    if task.get('school_model', 'centroid') == 'ibm':
        from .ibm import IBMParams
        from .ibm_fast import evaluate_ibm, train_and_evaluate_ibm
        ibm = IBMParams(**{**task['ibm'], 'p_ignore': task['p']})
        rng = FastRNG.from_seed(key + [1, ibm.n_fish, ibm.k_neighbours])
        return (lambda: train_and_evaluate_ibm(N, M, ibm, agent, virtual, rng, switch_every=switch),
                lambda: evaluate_ibm('heuristic', M, ibm, agent, virtual, rng))
    from .fast import evaluate_fast, train_and_evaluate_fast
    school = SchoolParams(**task['school'])
    rng = FastRNG.from_seed(key)
    return (lambda: train_and_evaluate_fast(N, M, agent, school, virtual, rng, switch_every=switch),
            lambda: evaluate_fast('heuristic', M, agent, school, virtual, rng))


def run_trial(task: dict[str, Any]) -> dict[str, Any]:
    """One task (a dict): kind 'learned' (train N steps then R of the greedy policy over M steps,
    returns Q too) or 'heuristic' (R of pi-hat over M steps). Runs in worker processes.
    ``task['school_model'] == 'ibm'``: on the individual-based school (``school_fields``)."""
    agent = AgentParams(**task['agent'])
    virtual = VirtualParams(**task['virtual'])
    kind = task['kind']
    p = SchoolParams(**task['school']).p_ignore
    key = trial_key(task['seed'], KIND_LEARNED if kind == 'learned' else KIND_HEURISTIC,
                    agent.state_variant, p, task['N'], task['trial'])
    train_and_evaluate, heuristic = _school_runs(task, agent, virtual, key)
    out = dict(task)
    if kind == 'learned':
        R, q = train_and_evaluate()
        out['q'] = q if task.get('return_q', True) else None
    else:
        R = heuristic()
    out['R'] = float(R)
    return out


#: Random streams (and kernels) of the centroid model's trials: ``xoshiro`` (fast.py, one trial at a
#: time, bit-identical to the reference for one stream; the golden files' stream) and ``lanes``
#: (fast_lanes, up to LANES trials in one vectorised kernel call: the same statistics, other numbers).
STREAMS = ('xoshiro', 'lanes')


def _group_key(task: dict[str, Any]) -> tuple:
    school = {k: v for k, v in task['school'].items() if k != 'p_ignore'}
    return (task['kind'], task['N'], task['M'], task['variant'], repr(sorted(task['agent'].items())),
            repr(sorted(task['virtual'].items())), repr(sorted(school.items())))


def group_tasks(tasks: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The ``lanes`` stream's work units: ``{'group': [task, ...]}`` of up to LANES tasks that one
    kernel call runs together (same kind, N, M, variant, agent, virtual fish, and school but for p),
    in the order given. Only the centroid model's one-way trials (ParameterError otherwise)."""
    from .fast_lanes import LANES
    by_key: dict[tuple, list[dict[str, Any]]] = {}
    for task in tasks:
        if task.get('school_model', 'centroid') != 'centroid' or task.get('switch_every', 0):
            raise ParameterError('the lanes stream runs the centroid model one way only '
                                 '(no school_model ibm, no switch_every)')
        by_key.setdefault(_group_key(task), []).append(task)
    return [{'group': same[k:k + LANES]} for same in by_key.values() for k in range(0, len(same), LANES)]


def run_trial_group(unit: dict[str, Any]) -> list[dict[str, Any]]:
    """The tasks of one :func:`group_tasks` unit on the lanes kernel, each seeded by its own
    ``trial_key`` (so a trial's result does not depend on its group) -> run_trial's outputs."""
    from .fast_lanes import evaluate_lanes, train_and_evaluate_lanes
    tasks = unit['group']
    t0 = tasks[0]
    agent, virtual = AgentParams(**t0['agent']), VirtualParams(**t0['virtual'])
    schools = [SchoolParams(**t['school']) for t in tasks]
    learned = t0['kind'] == 'learned'
    seeds = [trial_key(t['seed'], KIND_LEARNED if learned else KIND_HEURISTIC, agent.state_variant,
                       school.p_ignore, t['N'], t['trial']) for t, school in zip(tasks, schools)]
    runs: list[tuple[float, np.ndarray | None]]
    if learned:
        runs = list(train_and_evaluate_lanes(t0['N'], t0['M'], agent, schools, virtual, seeds))
    else:
        runs = [(R, None) for R in evaluate_lanes('heuristic', t0['M'], agent, schools, virtual, seeds)]
    out = []
    for task, (R, q) in zip(tasks, runs):
        res = dict(task, R=float(R))
        if learned:
            res['q'] = q if task.get('return_q', True) else None
        out.append(res)
    return out


def make_task(kind: str, p: float, N: int, trial: int, seed: int, M: int = EVAL_STEPS,
              agent: AgentParams = AgentParams(), school: SchoolParams = SchoolParams(),
              virtual: VirtualParams = VirtualParams(), return_q: bool = True,
              switch_every: int = 0) -> dict[str, Any]:
    school_d = asdict(school)
    school_d['p_ignore'] = float(p)
    SchoolParams(**school_d)   # validate
    switch_every = check_int('switch_every', switch_every, 0)
    return {'kind': kind, 'p': float(p), 'N': int(N), 'trial': int(trial), 'seed': int(seed), 'M': int(M),
            'agent': asdict(agent), 'school': school_d, 'virtual': asdict(virtual), 'return_q': return_q,
            'variant': agent.state_variant, 'switch_every': switch_every}


def warm_start_metadata(p: float, N: int, seed: int, R: float, agent: AgentParams, school: SchoolParams,
                        virtual: VirtualParams, M: int, trial: int = 0,
                        switch_every: int = 0) -> dict[str, Any]:
    return {'source': 'fish_core.study (fast trainer)', 'p': float(p), 'N': int(N), 'seed': int(seed),
            'trial': int(trial), 'R': float(R), 'M': int(M), 'state_variant': agent.state_variant,
            'switch_every': int(switch_every),
            'agent': asdict(agent), 'school': asdict(school), 'virtual': asdict(virtual),
            'q_index': '[w_real, w_virtual, (heading,) action_index]; action_index = dw + dw_max; '
                       'mirrored frame (cell W-1 = target end)'}


def ensure_warm_start_q(path: str | os.PathLike[str], p: float = WARM_START_P, N: int = WARM_START_N,
                        seed: int = 0, agent: AgentParams = AgentParams(),
                        school: SchoolParams = SchoolParams(), virtual: VirtualParams = VirtualParams(),
                        M: int = EVAL_STEPS,
                        switch_every: int = 0) -> tuple[np.ndarray, dict[str, Any]]:
    """Return (q, metadata) of the rig's warm-start table at ``path``; if the file is absent or
    does not match (shape, p, N, seed, switch_every), train it with the fast trainer and save it
    atomically. ``switch_every`` = 0: trial 0 of the study's (p, N) cell, identical to what
    ``tools/sim_study --seed SEED`` saves; K > 0: the same training with the target switched every
    K steps, the task the rig protocol then runs (R is still the study's one-way evaluation)."""
    path = Path(path)
    N = int(N)
    if N < 1 or not math.isfinite(float(p)):
        raise ParameterError(f'N must be >= 1 and p finite, got N={N}, p={p}')
    try:
        q, meta = load_q(path, expected_shape=agent.q_shape)
        if (meta.get('p') == float(p) and meta.get('N') == N and meta.get('seed') == int(seed)
                and meta.get('state_variant', 'paper') == agent.state_variant
                and meta.get('switch_every', 0) == int(switch_every)):
            return q, meta
    except QTableError:
        pass
    task = make_task('learned', p, N, 0, seed, M, agent, school, virtual, switch_every=switch_every)
    res = run_trial(task)
    school_p = SchoolParams(**task['school'])
    meta = warm_start_metadata(p, N, seed, res['R'], agent, school_p, virtual, M, switch_every=switch_every)
    save_q(path, res['q'], meta)
    return res['q'], meta
