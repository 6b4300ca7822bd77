"""tools/rl_study: tabular Q-learning against PPO on the simulated schools (issue 19).

For each seed: the table (the fast trainer, epsilon 1 -> 0 over N steps) and PPO
(tools/fishrig_tools/ppo.py, JAX) each learn on the centroid school and on the individual-based
school of --train-fish fish, the target switching every K steps as in the rig protocol. Every trained
policy, with the two baselines (stay at edge, no stimulus), then runs the paper's protocol
evaluation on the centroid school and on individual-based schools of --n-fish fish (1, 5, 8): E
steps from a fresh start, target switched every K steps, the same draws for every policy of a seed
on a school; the paper's statistics of x_real by direction (tools/transfer's cell_stats: means,
difference, Welch p, Bhattacharyya distance) in tools/transfer's table layout and, over seeds,
Welch's test of each policy's differences against each baseline's on the same school. The table
acts greedily on its cells, PPO greedily on its observation (fish_core.policy_net, numpy: what the
rig would run).

Each (policy, training school, seed) is one task of the sweep engine (fishrig_tools.sweep:
``--cluster local:N``, default local:2, or ``--scheduler tcp://HOST:PORT``). A task is seeded by its
own fields only, so results do not depend on the engine or the workers.

Writes to --out DIR: results.json, report.md, fig_learning_steps.png, fig_learning_wall.png,
ppo_policy.npz and q_table.npz (seed 0's, centroid-trained), ppo_policy_ibm.npz (seed 0's,
IBM-trained).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from fish_core import AgentParams, ParameterError, SchoolParams, save_q
from fish_core.atomic import atomic_write

from . import sweep
from .cli import OneLineParser, RunFailure, UsageError, run_tool

PROG = 'rl_study'
ROOT = Path(__file__).resolve().parents[2]
LEARNERS = ('q_table', 'ppo')
TRAIN_SCHOOLS = ('centroid', 'ibm')
BASELINES = ('stay_at_edge', 'no_stimulus')
POLICIES = tuple(f'{learner}_{school}_trained' for learner in LEARNERS
                 for school in TRAIN_SCHOOLS) + BASELINES
PRESETS = {
    'full': dict(seeds=5, q_steps=10 ** 6, ppo_steps=500_000, eval_steps=900, curve_points=40),
    'quick': dict(seeds=2, q_steps=10 ** 4, ppo_steps=2048, eval_steps=120, curve_points=4),
}


def build_parser():
    ap = OneLineParser(prog='tools/rl_study', description=__doc__,
                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--quick', action='store_true', help='a few seconds: 2 seeds, tiny budgets')
    ap.add_argument('--out', default=None, help='output folder (default runs/rl_study)')
    ap.add_argument('--seeds', type=int, default=None, help='seeds 0..S-1 (default 5; quick 2)')
    ap.add_argument('--q-steps', type=int, default=None, help='Q-learning steps N (default 1e6)')
    ap.add_argument('--ppo-steps', type=int, default=None, help='PPO env steps (default 500000)')
    ap.add_argument('--eval-steps', type=int, default=None, help='protocol evaluation steps (default 900)')
    ap.add_argument('--switch-every', type=int, default=60, help='target switch period K (default 60)')
    ap.add_argument('--p', type=float, default=0.6, help='ignore probability p (default 0.6)')
    ap.add_argument('--reward', choices=('guidance', 'cohesion'), default='guidance',
                    help="PPO's reward: the paper's r_n (default) or r_n with a cohesion penalty")
    ap.add_argument('--train-fish', type=int, default=5,
                    help='fish of the individual-based school the IBM-trained policies learn on (default 5)')
    ap.add_argument('--n-fish', default='1,5,8',
                    help='fish of the individual-based schools every policy is evaluated on (default 1,5,8)')
    sweep.add_arguments(ap)
    ap.add_argument('--no-progress', action='store_true', help='no progress bar')
    return ap


def resolve_config(args):
    cfg = dict(PRESETS['quick' if args.quick else 'full'])
    for name in ('seeds', 'q_steps', 'ppo_steps', 'eval_steps'):
        value = getattr(args, name)
        if value is not None:
            if value < 1:
                raise UsageError(f'--{name.replace("_", "-")} must be >= 1, got {value}')
            cfg[name] = value
    if args.switch_every < 0:
        raise UsageError(f'--switch-every must be >= 0, got {args.switch_every}')
    try:
        SchoolParams(p_ignore=args.p)
    except ParameterError as err:
        raise UsageError(f'--p: {err}') from None
    if not 1 <= args.train_fish <= 64:
        raise UsageError(f'--train-fish must be 1..64, got {args.train_fish}')
    from .transfer import _fish_list
    n_fish = _fish_list(args.n_fish)                # UsageError names --n-fish
    if n_fish[-1] > 64:
        raise UsageError(f'--n-fish must be 1..64, got {args.n_fish}')
    out = Path(args.out) if args.out else ROOT / 'runs' / 'rl_study'
    return dict(cfg, preset='quick' if args.quick else 'full', switch_every=args.switch_every, p=args.p,
                reward=args.reward, engine=sweep.resolve(args), out=out, train_fish=args.train_fish,
                n_fish=n_fish)


def eval_schools(cfg):
    """(school model, number of fish) of every evaluation: tools/transfer's columns."""
    return [('centroid', None)] + [('ibm', n) for n in cfg['n_fish']]


def make_tasks(cfg):
    """Per seed: each learner on each training school, then the baselines (no training)."""
    keep = ('q_steps', 'ppo_steps', 'eval_steps', 'switch_every', 'p', 'reward', 'curve_points', 'preset')
    base = dict({k: cfg[k] for k in keep}, eval_schools=eval_schools(cfg), n_fish=cfg['train_fish'])
    tasks = []
    for seed in range(cfg['seeds']):
        tasks += [dict(base, policy=learner, school=school, seed=seed)
                  for learner in LEARNERS for school in TRAIN_SCHOOLS]
        tasks += [dict(base, policy=b, school=None, seed=seed) for b in BASELINES]
    return tasks


def run_task(task):
    """One (policy, training school, seed): train it (the table, PPO), evaluate it everywhere."""
    from . import rl_tasks
    return rl_tasks.run(task)


#: rough relative cost of a task (the progress bar's unit; the costliest start first)
TASK_COST = {'ppo': 20, 'q_table': 2}


def _cost(task):
    return TASK_COST.get(task['policy'], 1)


def _label(task):
    return f'{task["policy"]} school={task["school"]} seed={task["seed"]}'


def _warm_up():
    """The compiled school models, loaded here before local workers fork (JAX is not: it starts
    threads, and each worker compiles PPO's update itself, from runs/cache/jax once cached)."""
    from fish_core import fast, ibm_fast, rl_env
    fast.warm_up()
    ibm_fast.warm_up()
    rl_env.warm_up()


def run_tasks(cfg, tasks, progress=True):
    """Every task through the sweep engine: (results in task order, the engine's record)."""
    swept = sweep.run(run_task, tasks, cfg['engine'], desc=PROG, progress=progress, cost=_cost,
                      label=_label, warm_up=_warm_up)
    return swept.results, swept.record


def summarise(cfg, results):
    """Per policy and evaluation school over seeds: the protocol statistics, and Welch's test of
    its per-seed differences against each baseline's on the same school."""
    from . import stats
    cells = [e for r in results for e in r['evals']]
    rows = []
    for policy in POLICIES:
        train_s = float(np.mean([r['train_wall_s'] for r in results if r['policy'] == policy]))
        for school, n in eval_schools(cfg):
            rows.append(dict(_summary_row(stats, cells, policy, school, n), train_wall_s_mean=train_s))
    return rows, cells


def _pick(cells, policy, school, n):
    return sorted((c for c in cells if c['policy'] == policy and c['school_model'] == school
                   and c['n_fish'] == n), key=lambda c: c['seed'])


def _summary_row(stats, cells, policy, school, n):
    rs = _pick(cells, policy, school, n)
    diffs = [c['difference'] for c in rs]
    row = {'policy': policy, 'school_model': school, 'n_fish': n, 'seeds': len(rs),
           'difference_mean': float(np.mean(diffs)),
           'difference_std': float(np.std(diffs, ddof=1)) if len(diffs) > 1 else 0.0,
           'R_mean': float(np.mean([c['R'] for c in rs])),
           'welch_p_median': float(np.median([c['welch_p'] for c in rs])),
           'bhattacharyya_mean': float(np.mean([c['bhattacharyya'] for c in rs])),
           'differences': diffs}
    for base in BASELINES:
        other = [c['difference'] for c in _pick(cells, base, school, n)]
        row[f'vs_{base}'] = {'difference': row['difference_mean'] - float(np.mean(other)),
                             'welch_p': stats.welch(other, diffs)['p']}
    return row


def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, float) and not np.isfinite(v):
        return None if np.isnan(v) else ('inf' if v > 0 else '-inf')
    return v


def write_outputs(cfg, results, record, wall, argv):
    """results.json (``rows``: one per policy, evaluation school and seed, as tools/transfer's
    transfer.json; ``summary``: over seeds, against the baselines), the policy files, figures,
    report.md."""
    from fish_core.policy_net import save_policy

    from . import rl_report
    from .sim_study import git_revision, software_versions
    summary, cells = summarise(cfg, results)
    out = cfg['out']
    out.mkdir(parents=True, exist_ok=True)
    first = {r['policy']: r for r in results if r['seed'] == 0}
    for name, policy in (('ppo_policy.npz', 'ppo_centroid_trained'),
                         ('ppo_policy_ibm.npz', 'ppo_ibm_trained')):
        save_policy(out / name, first[policy]['layers'], first[policy]['policy_meta'])
    q = first['q_table_centroid_trained']
    save_q(out / 'q_table.npz', q['q'], q['policy_meta'])
    runs = [{k: v for k, v in r.items() if k not in ('layers', 'q', 'evals')} for r in results]
    doc = _jsonable({'params': {k: (str(v) if isinstance(v, Path) else v) for k, v in cfg.items()},
                     'policies': list(POLICIES), 'rows': cells, 'summary': summary, 'runs': runs,
                     'sweep': record, 'agent': asdict(AgentParams()), 'software': software_versions(),
                     'git_revision': git_revision(), 'command': ['tools/rl_study'] + list(argv),
                     'wall_time_s': wall})
    atomic_write(out / 'results.json', lambda f: f.write(json.dumps(doc, indent=1) + '\n'), binary=False)
    files = ['results.json', 'ppo_policy.npz', 'ppo_policy_ibm.npz', 'q_table.npz']
    files += rl_report.plot_curves(results, out)
    atomic_write(out / 'report.md', lambda f: f.write(rl_report.markdown(cfg, doc)), binary=False)
    return doc, files + ['report.md']


def body(args):
    cfg = resolve_config(args)
    # after the options: a bad one exits at once
    from .transfer_report import difference_table
    t0 = time.monotonic()
    try:
        results, record = run_tasks(cfg, make_tasks(cfg), progress=not args.no_progress)
        doc, files = write_outputs(cfg, results, record, time.monotonic() - t0, args._argv)
    except OSError as err:
        raise RunFailure(str(err)) from None
    print(f'{PROG}: {cfg["seeds"]} seeds x {len(POLICIES)} policies in {time.monotonic() - t0:.1f} s '
          f'({record["engine"]}, {len(record["retried"])} task(s) re-run); guidance (difference '
          'right - left):')
    for line in difference_table(doc):
        print('  ' + line)
    print(f'{PROG}: wrote {cfg["out"]}/ ({", ".join(files)})')


def main(argv=None) -> int:
    """Exit codes: 0 done, 2 bad options, 1 the run failed, 130 Ctrl-C."""
    return run_tool(PROG, build_parser(), body, argv)


if __name__ == '__main__':
    sys.exit(main())

