"""tools/rl_study: tabular Q-learning against PPO on the simulated school (issue 19, first slice).

For each seed: the table is trained by the fast trainer (epsilon 1 -> 0 over N steps) and PPO
(tools/fishrig_tools/ppo.py, JAX) on the same task, the target switching every K steps as in the rig
protocol; then every policy, with the two baselines (stay at edge, no stimulus), runs the paper's
protocol evaluation: E steps from a fresh start, target switched every K steps, the same draws for
every policy of a seed; the paper's statistics of x_real by direction (tools/fishrig_tools/stats:
left/right means, difference, Welch p, Bhattacharyya distance) and, over seeds, Welch's test of each
policy's differences against each baseline's. The table acts greedily on its cells, PPO greedily on
its observation (fish_core.policy_net, numpy: what the rig would run).

Each (policy, seed) is one task on dask.distributed: ``--cluster local:N`` (default local:2, worker
processes, everything on 127.0.0.1, the scheduler's HTTP endpoint on a free port) or
``--scheduler tcp://HOST:PORT`` (an existing cluster). A task is seeded by (seed, policy) only, so
results do not depend on the engine or the workers.

Writes to --out DIR: results.json, report.md, fig_learning_steps.png, fig_learning_wall.png,
ppo_policy.npz and q_table.npz (seed 0's).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from fish_core import AgentParams, ParameterError, SchoolParams, save_q
from fish_core.atomic import atomic_write

from .cli import OneLineParser, RunFailure, UsageError, run_tool

PROG = 'rl_study'
ROOT = Path(__file__).resolve().parents[2]
POLICIES = ('q_table', 'ppo', 'stay_at_edge', 'no_stimulus')
BASELINES = ('stay_at_edge', 'no_stimulus')
PRESETS = {
    'full': dict(seeds=5, q_steps=10 ** 6, ppo_steps=500_000, eval_steps=900, curve_points=40),
    'quick': dict(seeds=2, q_steps=10 ** 4, ppo_steps=2048, eval_steps=120, curve_points=4),
}
EVAL_SEED, TRAIN_SEED = 20_000, 10_000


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
    ap.add_argument('--school', choices=('centroid', 'ibm'), default='centroid',
                    help="simulated school: the paper's centroid model (default) or the individual-based one")
    ap.add_argument('--n-fish', type=int, default=5, help='--school ibm: number of fish (default 5)')
    ap.add_argument('--cluster', default='local:2', help='local:N worker processes (default local:2)')
    ap.add_argument('--scheduler', default=None, help='tcp://HOST:PORT of a running dask scheduler')
    ap.add_argument('--no-progress', action='store_true', help='no progress bar')
    return ap


def _workers(spec):
    kind, _, n = spec.partition(':')
    if kind != 'local' or not n.isdigit() or int(n) < 1:
        raise UsageError(f'--cluster {spec!r}: expected local:N with N >= 1')
    return int(n)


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
    if not 1 <= args.n_fish <= 64:
        raise UsageError(f'--n-fish must be 1..64, got {args.n_fish}')
    workers = None if args.scheduler else _workers(args.cluster)
    out = Path(args.out) if args.out else ROOT / 'runs' / 'rl_study'
    return dict(cfg, preset='quick' if args.quick else 'full', switch_every=args.switch_every, p=args.p,
                reward=args.reward, workers=workers, scheduler=args.scheduler, out=out, school=args.school,
                n_fish=args.n_fish)


def make_tasks(cfg):
    keep = ('q_steps', 'ppo_steps', 'eval_steps', 'switch_every', 'p', 'reward', 'curve_points', 'preset',
            'school', 'n_fish')
    return [dict({k: cfg[k] for k in keep}, policy=policy, seed=seed)
            for seed in range(cfg['seeds']) for policy in POLICIES]


def run_task(task):
    """One (policy, seed): train it (the table, PPO) and run the protocol evaluation. In a worker."""
    from . import rl_tasks
    return rl_tasks.run(task)


def open_client(cfg):
    """(client, cluster or None): a LocalCluster of worker processes on loopback, or the scheduler's."""
    from distributed import Client, LocalCluster
    if cfg['scheduler']:
        try:
            return Client(cfg['scheduler'], timeout=20), None
        except (OSError, TimeoutError) as err:
            raise RunFailure(f'--scheduler {cfg["scheduler"]}: cannot connect ({err})') from None
    cluster = LocalCluster(n_workers=cfg['workers'], threads_per_worker=1, processes=True, host='127.0.0.1',
                           dashboard_address='127.0.0.1:0', silence_logs=logging.ERROR)
    return Client(cluster), cluster


def run_tasks(cfg, tasks, progress=True):
    """Every task on the cluster, results in task order; a task lost with its worker runs again
    (retries) and its result says on which worker it ended."""
    from distributed import as_completed
    client, cluster = open_client(cfg)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(tasks), unit='task', desc=PROG, file=sys.stderr, dynamic_ncols=True)
    try:
        futures = [client.submit(run_task, t, key=f'{PROG}-{t["policy"]}-{t["seed"]}-{i}', pure=False,
                                 retries=3) for i, t in enumerate(tasks)]
        index = {f.key: i for i, f in enumerate(futures)}
        results = [None] * len(tasks)
        for fut in as_completed(futures):
            results[index[fut.key]] = fut.result()
            if bar is not None:
                bar.update(1)
        return results
    finally:
        if bar is not None:
            bar.close()
        client.close()
        if cluster is not None:
            cluster.close()


def summarise(cfg, results):
    """Per policy over seeds: the protocol statistics, and Welch's test against each baseline."""
    from . import stats
    by = {p: [r for r in results if r['policy'] == p] for p in POLICIES}
    rows = []
    for policy in POLICIES:
        rs = sorted(by[policy], key=lambda r: r['seed'])
        diffs = [r['eval']['difference'] for r in rs]
        row = {'policy': policy, 'seeds': len(rs), 'difference_mean': float(np.mean(diffs)),
               'difference_std': float(np.std(diffs, ddof=1)) if len(diffs) > 1 else 0.0,
               'R_mean': float(np.mean([r['eval']['R'] for r in rs])),
               'welch_p_median': float(np.median([r['eval']['welch_p'] for r in rs])),
               'bhattacharyya_mean': float(np.mean([r['eval']['bhattacharyya'] for r in rs])),
               'train_wall_s_mean': float(np.mean([r['train_wall_s'] for r in rs])),
               'differences': diffs}
        for base in BASELINES:
            other = [r['eval']['difference'] for r in sorted(by[base], key=lambda r: r['seed'])]
            w = stats.welch(other, diffs)
            row[f'vs_{base}'] = {'difference': row['difference_mean'] - float(np.mean(other)),
                                 'welch_p': w['p']}
        rows.append(row)
    return rows


def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, float) and not np.isfinite(v):
        return None if np.isnan(v) else ('inf' if v > 0 else '-inf')
    return v


def write_outputs(cfg, results, rows, wall, argv):
    from fish_core.policy_net import save_policy

    from . import rl_report
    from .sim_study import git_revision, software_versions
    out = cfg['out']
    out.mkdir(parents=True, exist_ok=True)
    first = {r['policy']: r for r in results if r['seed'] == 0}
    save_policy(out / 'ppo_policy.npz', first['ppo']['layers'], first['ppo']['policy_meta'])
    save_q(out / 'q_table.npz', first['q_table']['q'], first['q_table']['policy_meta'])
    runs = [{k: v for k, v in r.items() if k not in ('layers', 'q')} for r in results]
    doc = {'params': {k: (str(v) if isinstance(v, Path) else v) for k, v in cfg.items()},
           'rows': rows, 'runs': runs, 'agent': asdict(AgentParams()),
           'software': software_versions(), 'git_revision': git_revision(),
           'command': ['tools/rl_study'] + list(argv), 'wall_time_s': wall}
    atomic_write(out / 'results.json', lambda f: f.write(json.dumps(_jsonable(doc), indent=1) + '\n'),
                 binary=False)
    files = ['results.json', 'ppo_policy.npz', 'q_table.npz'] + rl_report.plot_curves(results, out)
    atomic_write(out / 'report.md', lambda f: f.write(rl_report.markdown(cfg, rows, doc)), binary=False)
    return files + ['report.md']


def body(args):
    cfg = resolve_config(args)
    t0 = time.monotonic()
    try:
        results = run_tasks(cfg, make_tasks(cfg), progress=not args.no_progress)
        rows = summarise(cfg, results)
        files = write_outputs(cfg, results, rows, time.monotonic() - t0, args._argv)
    except OSError as err:
        raise RunFailure(str(err)) from None
    print(f'{PROG}: {cfg["seeds"]} seeds x {len(POLICIES)} policies in {time.monotonic() - t0:.1f} s')
    for r in rows:
        print(f'  {r["policy"]:13s} difference {r["difference_mean"]:+.3f} ± {r["difference_std"]:.3f}  '
              f'R {r["R_mean"]:+.3f}  D_B {r["bhattacharyya_mean"]:.3f}')
    print(f'{PROG}: wrote {cfg["out"]}/ ({", ".join(files)})')


def main(argv=None) -> int:
    """Exit codes: 0 done, 2 bad options, 1 the run failed, 130 Ctrl-C."""
    return run_tool(PROG, build_parser(), body, argv)


if __name__ == '__main__':
    sys.exit(main())

