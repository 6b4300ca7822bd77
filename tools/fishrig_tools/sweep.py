"""The sweep engine of tools/sim_study, tools/transfer and tools/rl_study: a list of independent tasks
(plain dicts, each seeded by its own fields only) run by one function, the results in task order.

Engines:
- ``--cluster local:N`` (the default, N = 2): a dask.distributed LocalCluster of N worker processes,
  one thread each; every socket (scheduler, workers, the dashboard) on 127.0.0.1.
- ``--scheduler tcp://HOST:PORT``: an existing dask cluster (``dask scheduler`` / ``dask worker``;
  the workers need this tree's ``env.sh``: they import fish_core and fishrig_tools).
- ``--jobs N`` (sim_study and transfer): the forked process pool those tools had before dask, kept
  as it was (N = 1: in this process); a worker lost there is not re-run.

On dask the small tasks go in units together (``batches``: fewer round trips, which a loaded host
makes slow); a unit is what the scheduler runs, moves and retries. A worker that dies loses nothing:
the scheduler runs the units it held again elsewhere (up to ``distributed.scheduler.allowed-failures``
losses per unit); a unit that raises is retried ``RETRIES`` times. Every attempt logs an event (the
task indices, worker, pid) on the scheduler before it starts, and the scheduler logs the units it
had to move when it removed a worker; ``Sweep.record`` names every task that started more than once,
and the workers it was lost with. The same seeds give
the same numbers whatever the engine and the number of workers: a task's result depends on its
dict only.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import sys
import uuid
from dataclasses import dataclass, field

from .cli import RunFailure, UsageError

DEFAULT_CLUSTER = 'local:2'
RETRIES = 2          # a task that raised (not a lost worker: the scheduler re-runs those by itself)
CONNECT_TIMEOUT_S = 20
BATCH_SHARE = 64     # on dask, tasks smaller than a worker's share / this go in units together (batches)


@dataclass
class Sweep:
    results: list
    record: dict = field(default_factory=dict)


def add_arguments(ap, jobs: bool = False) -> None:
    """--cluster / --scheduler (and --jobs, the forked pool) on a tool's parser."""
    ap.add_argument('--cluster', default=None, metavar='local:N',
                    help=f'a local dask cluster of N worker processes on 127.0.0.1 '
                         f'(default {DEFAULT_CLUSTER})')
    ap.add_argument('--scheduler', default=None, metavar='tcp://HOST:PORT',
                    help='the address of a running dask scheduler')
    if jobs:
        ap.add_argument('--jobs', type=int, default=None,
                        help='N forked worker processes instead of dask (1: in this process)')


def resolve(args) -> dict:
    """The engine the options name: {'kind': 'local'|'scheduler'|'pool', 'workers', 'address'}."""
    jobs = getattr(args, 'jobs', None)
    given = [name for name, v in (('--cluster', args.cluster), ('--scheduler', args.scheduler),
                                  ('--jobs', jobs)) if v is not None]
    if len(given) > 1:
        raise UsageError(f'{" and ".join(given)}: give one engine')
    if jobs is not None:
        if jobs < 1:
            raise UsageError(f'--jobs must be >= 1, got {jobs}')
        return {'kind': 'pool', 'workers': jobs, 'address': None}
    if args.scheduler is not None:
        if not args.scheduler.startswith(('tcp://', 'tls://')) or ':' not in args.scheduler[6:]:
            raise UsageError(f'--scheduler {args.scheduler!r}: expected tcp://HOST:PORT')
        return {'kind': 'scheduler', 'workers': None, 'address': args.scheduler}
    spec = args.cluster or DEFAULT_CLUSTER
    kind, _, n = spec.partition(':')
    if kind != 'local' or not n.isdigit() or int(n) < 1:
        raise UsageError(f'--cluster {spec!r}: expected local:N with N >= 1')
    return {'kind': 'local', 'workers': int(n), 'address': None}


def describe(engine: dict) -> str:
    if engine['kind'] == 'pool':
        return f'--jobs {engine["workers"]} (forked pool)'
    if engine['kind'] == 'scheduler':
        return f'dask scheduler {engine["address"]}'
    return f'dask local:{engine["workers"]}'


def run(fn, tasks: list, engine: dict, *, desc: str, progress: bool = True, cost=None, unit='task',
        label=None, warm_up=None) -> Sweep:
    """fn(task) for every task, the costliest first (``cost(task)``, default 1: also what the
    progress bar counts, in ``unit``), results in task order. ``label(task)`` names a task in the
    record; ``warm_up()`` runs here before local workers fork (they inherit what it compiled)."""
    cost = cost or (lambda task: 1)
    order = sorted(range(len(tasks)), key=lambda i: -cost(tasks[i]))
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=sum(cost(t) for t in tasks), desc=desc, file=sys.stderr, dynamic_ncols=True,
                   unit=unit, unit_scale=unit != 'task', smoothing=0.1)
    tick = (lambda i: bar.update(cost(tasks[i]))) if bar is not None else (lambda i: None)
    try:
        if warm_up is not None and engine['kind'] != 'scheduler':
            warm_up()
        if engine['kind'] == 'pool':
            results = _pool(fn, tasks, order, engine['workers'], tick)
            record = {'engine': describe(engine), 'tasks': len(tasks), 'retried': []}
        else:
            results, record = _dask(fn, tasks, order, [cost(t) for t in tasks], engine, tick, desc)
    finally:
        if bar is not None:
            bar.close()
    if label is not None:
        for r in record['retried']:
            r['task'] = label(tasks[r['index']])
    return Sweep(results, record)


# -- the forked pool (--jobs) ----------------------------------------------------------------------

def _pool(fn, tasks, order, jobs, tick) -> list:
    results: list = [None] * len(tasks)
    items = [(fn, i, tasks[i]) for i in order]
    if jobs == 1:
        for item in items:
            i, res = _indexed(item)
            results[i] = res
            tick(i)
        return results
    ctx = mp.get_context('fork') if 'fork' in mp.get_all_start_methods() else mp.get_context()
    pool = ctx.Pool(jobs)
    try:
        for i, res in pool.imap_unordered(_indexed, items, chunksize=1):
            results[i] = res
            tick(i)
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.close()
        pool.join()
    return results


def _indexed(item):
    fn, i, task = item
    return i, fn(task)


# -- dask.distributed ------------------------------------------------------------------------------

def open_client(engine: dict):
    """(client, cluster or None): a LocalCluster of worker processes on loopback, or the scheduler's."""
    from distributed import Client, LocalCluster
    if engine['kind'] == 'scheduler':
        try:
            return Client(engine['address'], timeout=CONNECT_TIMEOUT_S), None
        except (OSError, TimeoutError) as err:
            raise RunFailure(f'--scheduler {engine["address"]}: cannot connect ({err})') from None
    import dask
    dask.config.set({
        # no statistical profiler in the workers: its thread walks the task's stack every 10 ms
        'distributed.worker.profile.enabled': False,
        # the servers' bookkeeping on their event loops (the loop's own tick every 20 ms, host
        # metrics for the dashboard every 500 ms, the nanny's memory check every 100 ms) took 0.028
        # cores in this process and 0.014 in each worker while idle, 0.007 and 0.003 at these
        # intervals; on a loaded host a sweep's wall time grows and that cost with it
        'distributed.admin.tick.interval': '1s',
        'distributed.admin.system-monitor.interval': '5s',
        'distributed.worker.memory.monitor-interval': '1s',
    })
    if 'fork' in mp.get_all_start_methods():
        # forked workers inherit what warm_up() compiled and imported: spawned ones took ~50 s at
        # load 28 to start and load the numba caches, against ~1 s (process-wide: a worker the
        # nanny restarts forks too)
        dask.config.set({'distributed.worker.multiprocessing-method': 'fork'})
    cluster = LocalCluster(n_workers=engine['workers'], threads_per_worker=1, processes=True,
                           host='127.0.0.1', dashboard_address='127.0.0.1:0', silence_logs=logging.ERROR)
    return Client(cluster), cluster


def batches(order, costs, workers) -> list[list[int]]:
    """The task indices (``order``: costliest first) in the units sent to dask: a task alone when it
    costs more than 1/BATCH_SHARE of a worker's share of the sweep, smaller ones together up to that
    (in order). Every unit is a few scheduler-worker round trips, each a wake-up of the worker's
    event loop and executor threads; on a loaded host each wake-up waits its turn for a core (tens of
    ms at load 10), which a forked pool, reading its next task from a pipe, never does. Units that
    small keep the tail as balanced as the pool's one-at-a-time (at most 1/BATCH_SHARE of a share)."""
    limit = sum(costs[i] for i in order) / (max(1, workers) * BATCH_SHARE)
    units: list[list[int]] = []
    cost = 0.0
    for i in order:
        if units and cost + costs[i] <= limit:
            units[-1].append(i)
            cost += costs[i]
        else:
            units.append([i])
            cost = costs[i]
    return units


def attempt(fn, tasks, topic, indices):
    """One attempt of a unit of tasks in a worker: logged on the scheduler (``topic``) before it starts."""
    from distributed import get_worker
    worker = get_worker()
    worker.log_event(topic, {'indices': indices, 'worker': worker.address, 'pid': os.getpid()})
    return [fn(task) for task in tasks]


def _dask(fn, tasks, order, costs, engine, tick, desc):
    from distributed import KilledWorker, as_completed
    client, cluster = open_client(engine)
    token = uuid.uuid4().hex[:12]           # keys of their own on a shared scheduler
    topic = f'fishrig-sweep-{token}'
    try:
        workers = engine['workers'] or sum(client.nthreads().values())
        units = {}
        for rank, unit in enumerate(batches(order, costs, workers)):
            fut = client.submit(attempt, fn, [tasks[i] for i in unit], topic, unit,
                                key=f'{desc}-{token}-{unit[0]}', pure=False, retries=RETRIES,
                                priority=len(order) - rank)
            units[fut.key] = (unit, fut)
        results: list = [None] * len(tasks)
        for fut in as_completed([f for _, f in units.values()]):
            unit = units[fut.key][0]
            try:
                results_of_unit = fut.result()
            except KilledWorker as err:      # lost with more workers than the scheduler allows
                raise RunFailure(f'{desc}: task {unit[0]} lost with every worker that ran it '
                                 f'({err})') from None
            fut.release()          # a gathered result must not be recomputed if its worker dies later
            for i, res in zip(unit, results_of_unit):
                results[i] = res
                tick(i)
        record = _record(client, engine, topic, {k: u for k, (u, _) in units.items()}, len(tasks))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return results, record


def report_lines(record) -> list[str]:
    """The engine and every task it had to run again (a lost worker, or an exception), for report.md."""
    L = [f'Engine: {record["engine"]}, {record["tasks"]} tasks.']
    if not record['retried']:
        return L + ['No task was re-run.']
    L.append('Tasks re-run:')
    for r in record['retried']:
        lost = f', lost with {", ".join(r["lost_with"])}' if r['lost_with'] else ''
        L.append(f'- {r.get("task", r["index"])}: {r["attempts"]} attempts on '
                 f'{", ".join(r["workers"])}{lost}')
    return L


def _record(client, engine, topic, unit_of, n_tasks) -> dict:
    """Which tasks started more than once (their attempts' workers) and which workers were lost."""
    starts: dict[int, list] = {}
    for _, msg in client.get_events(topic):
        for i in msg['indices']:
            starts.setdefault(i, []).append(msg['worker'])
    lost_with: dict[int, list] = {}
    for _, msg in client.get_events('all'):
        if isinstance(msg, dict) and msg.get('action') == 'remove-worker':
            for key in list(msg.get('processing-tasks', ())) + list(msg.get('lost-computed-tasks', ())):
                for i in unit_of.get(key, ()):
                    lost_with.setdefault(i, []).append(msg['worker'])
    retried = [{'index': i, 'attempts': len(starts[i]), 'workers': starts[i],
                'lost_with': sorted(set(lost_with.get(i, [])))}
               for i in sorted(starts) if len(starts[i]) > 1]
    return {'engine': describe(engine), 'tasks': n_tasks, 'workers_used': len({w for ws in starts.values()
                                                                               for w in ws}),
            'retried': retried}
