"""A sweep's wall time on the dask engine against the forked pool (issue 19: a local cluster of 2
workers no more than 10 % slower than ``--jobs 2``): the same tools/sim_study run, whole (start,
sweep, outputs), alternately on ``--jobs 2`` and ``--cluster local:2``; prints every wall time and
CPU time (user + system of the tool and every process it waited for: its workers), the median of
each and their ratios, and checks that both gave the same rows. On a host shared with other work the
wall times follow its load from one run to the next; the CPU times do not.

    source env.sh && python bench/bench_sweep.py [--repeats 3] [--N-max 1e7] [--trials 10]

By default the sweep is the paper's grid (tools/sim_study --paper: p x N up to 1e7, 10 trials, ~20 s on
2 cores); ``--trials 3`` is a short one, where dask's fixed ~0.9 s (importing distributed, the cluster's
start and stop) weighs more.
"""

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENGINES = {'jobs': ['--jobs', '2'], 'dask': ['--cluster', 'local:2']}


def one_run(engine, args, out):
    cmd = [str(ROOT / 'tools' / 'sim_study'), '--N-max', args.N_max, '--trials', str(args.trials),
           '--heuristic-trials', str(args.trials), '--no-q-tables', '--no-progress', '--out', str(out),
           *ENGINES[engine]]
    r0, t0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    wall, r1 = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime
    return wall, cpu, json.loads((out / 'results.json').read_text())['rows']


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--repeats', type=int, default=3, help='runs per engine, alternated (default 3)')
    ap.add_argument('--N-max', default='1e7', help="the grid's largest N (default 1e7: the paper's)")
    ap.add_argument('--trials', type=int, default=10,
                    help="trials per (p, N) (default 10: the paper's grid, tools/sim_study --paper)")
    args = ap.parse_args(argv)
    walls = {e: [] for e in ENGINES}
    cpus = {e: [] for e in ENGINES}
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            for engine in ENGINES:
                wall, cpu, rows[engine] = one_run(engine, args, Path(tmp) / f'{engine}{i}')
                walls[engine].append(wall)
                cpus[engine].append(cpu)
                print(f'run {i} {engine:4s} {" ".join(ENGINES[engine]):16s} {wall:7.1f} s wall '
                      f'{cpu:7.1f} s CPU', flush=True)
    med = {e: statistics.median(w) for e, w in walls.items()}
    cpu = {e: statistics.median(c) for e, c in cpus.items()}
    print(f'median --jobs 2 {med["jobs"]:.1f} s, --cluster local:2 {med["dask"]:.1f} s: '
          f'ratio {med["dask"] / med["jobs"]:.2f} (target <= 1.10); CPU {cpu["jobs"]:.1f} s and '
          f'{cpu["dask"]:.1f} s: ratio {cpu["dask"] / cpu["jobs"]:.2f}; '
          f'rows equal: {rows["jobs"] == rows["dask"]}')
    with open('/proc/loadavg') as f:
        print(f'host load {f.read().split()[0]}')
    return 0 if rows['jobs'] == rows['dask'] else 1


if __name__ == '__main__':
    sys.exit(main())
