"""A sweep's wall time on the dask engine against the forked pool (issue 19: a local cluster of 2
workers no more than 10 % slower than ``--jobs 2``): the same tools/sim_study run, whole (start,
sweep, outputs), alternately on ``--jobs 2`` and ``--cluster local:2``; prints every wall time, the
median of each and their ratio, and checks that both gave the same rows.

    source env.sh && python bench/bench_sweep.py [--repeats 2] [--N-max 1e7] [--trials 3]
"""

import argparse
import json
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
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    return wall, json.loads((out / 'results.json').read_text())['rows']


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--repeats', type=int, default=2, help='runs per engine, alternated (default 2)')
    ap.add_argument('--N-max', default='1e7', help="the grid's largest N (default 1e7: the paper's)")
    ap.add_argument('--trials', type=int, default=3, help='trials per (p, N) (default 3)')
    args = ap.parse_args(argv)
    walls = {e: [] for e in ENGINES}
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            for engine in ENGINES:
                wall, rows[engine] = one_run(engine, args, Path(tmp) / f'{engine}{i}')
                walls[engine].append(wall)
                print(f'run {i} {engine:4s} {" ".join(ENGINES[engine]):16s} {wall:7.1f} s', flush=True)
    med = {e: statistics.median(w) for e, w in walls.items()}
    ratio = med['dask'] / med['jobs']
    print(f'median --jobs 2 {med["jobs"]:.1f} s, --cluster local:2 {med["dask"]:.1f} s: '
          f'ratio {ratio:.2f} (target <= 1.10); rows equal: {rows["jobs"] == rows["dask"]}')
    with open('/proc/loadavg') as f:
        print(f'host load {f.read().split()[0]}')
    return 0 if rows['jobs'] == rows['dask'] else 1


if __name__ == '__main__':
    sys.exit(main())
