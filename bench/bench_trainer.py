"""Speed of the fast trainer vs the reference, and wall time of the full --paper grid.

Prints (last lines): fast learning steps/s on one core, reference steps/s, their ratio, and the
wall time of `tools/sim_study --paper --jobs 2` (skip with --skip-grid). Steps/s are measured on
CPU time of this process (time.process_time) and on wall time; the machine is shared, so CPU time
is the fairer one-core figure. Targets: >= 15 M steps/s, ratio >= 100x, grid < 20 s.

    source env.sh && python bench/bench_trainer.py [--skip-grid] [--steps 2e7]
"""

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def measure(fn, steps):
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    w, c = time.perf_counter() - w0, time.process_time() - c0
    return steps / c, steps / w


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--skip-grid', action='store_true', help='do not time the full --paper grid')
    ap.add_argument('--steps', type=float, default=2e7, help='fast trainer learning steps (default 2e7)')
    ap.add_argument('--ref-steps', type=float, default=2e4, help='reference learning steps (default 2e4)')
    args = ap.parse_args(argv)

    from fish_core import AgentParams, QLearner, SchoolParams
    from fish_core import reference as ref
    from fish_core.fast import FastRNG, FastSim, warm_up
    warm_up()
    school = SchoolParams(p_ignore=0.6)
    n_fast, n_ref = int(args.steps), int(args.ref_steps)

    sim = FastSim(AgentParams(), school, rng=FastRNG.from_seed(1))
    q = sim.new_q()
    fast_cpu, fast_wall = measure(lambda: sim.run('train', n_fast, q), n_fast)
    simh = FastSim(AgentParams(state_variant='heading'), school, rng=FastRNG.from_seed(1))
    qh = simh.new_q()
    head_cpu, _ = measure(lambda: simh.run('train', n_fast // 2, qh), n_fast // 2)

    rng = np.random.default_rng(1)
    learner = QLearner(AgentParams(), rng)
    rsim = ref.ReferenceSim(AgentParams(), school, rng=rng)
    ref_cpu, ref_wall = measure(lambda: ref.run_policy(rsim, 'train', n_ref, learner), n_ref)

    grid_wall = None
    if not args.skip_grid:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            subprocess.run([str(ROOT / 'tools' / 'sim_study'), '--paper', '--jobs', '2', '--out', tmp,
                            '--no-progress'], check=True, stdout=subprocess.DEVNULL)
            grid_wall = time.perf_counter() - t0
            ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            grid_cpu = (ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)
            load = open('/proc/loadavg').read().split()[0] if Path('/proc/loadavg').exists() else '?'

    print(f'fast trainer (heading state): {head_cpu / 1e6:.1f} M steps/s (cpu)')
    print(f'fast trainer: {fast_cpu / 1e6:.1f} M learning steps/s on one core '
          f'(cpu time; wall {fast_wall / 1e6:.1f} M/s)'
          f'  [target >= 15]')
    print(f'reference: {ref_cpu / 1e3:.1f} k learning steps/s (cpu time; wall {ref_wall / 1e3:.1f} k/s)')
    print(f'ratio fast/reference: {fast_cpu / ref_cpu:.0f}x  [target >= 100]')
    if grid_wall is not None:
        print(f'full --paper grid: {grid_cpu:.1f} CPU-s in total (= {grid_cpu / 2:.1f} s on 2 idle cores); '
              f'load average during the run {load}')
        print(f'full --paper grid, --jobs 2: {grid_wall:.1f} s wall (incl. start-up and outputs)  '
              '[target < 20]')
    else:
        print('full --paper grid: skipped (--skip-grid)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
