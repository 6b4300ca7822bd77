"""Memory of every process of a long strict-lockstep run without faults: does anything grow?

Runs the `sim` graph with its recorder for --sim-hours of sim time (strict lockstep, the agent
cycling train, learned, stay_at_edge and no_stimulus every 300 sim s as in tools/soak), samples every
process's RSS every 2 wall seconds with the sim time, and fits each process's growth over the last
80 % of the run (start-up allocations are not growth): the least-squares slope in MB per sim hour,
with the Theil-Sen slope beside it (tools/soak's criterion: blind to a one-time step). Every
node runs with tracemalloc (fish_node.heapwatch, FISHRIG_TRACEMALLOC_DIR): its top growing source lines
since a baseline a fifth into the run are printed too.

    source env.sh && python bench/bench_memory.py [--sim-hours 8] [--seed 1] [--out runs/bench_memory]

Last lines: per process its RSS at a fifth of the run and at the end, the two slopes, its top growing
allocation; then PASS when every least-squares slope is under --limit MB per sim hour (default 1).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import sys
import time
from pathlib import Path

import numpy as np

from fishrig_tools import graph
from fishrig_tools.soak import MODES, SoakNode, _rss_kib, theil_sen_slope


def build_parser():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--sim-hours', type=float, default=8.0)
    p.add_argument('--seed', type=int, default=1)
    p.add_argument('--out', default='runs/bench_memory', help='output folder (must not hold a bag)')
    p.add_argument('--limit', type=float, default=1.0, help='MB per sim hour every process must stay under')
    p.add_argument('--sample-every', type=float, default=2.0, help='wall s between RSS samples')
    p.add_argument('--no-tracemalloc', action='store_true',
                   help='RSS only: tracemalloc slowed the loaded host\'s run about 4x')
    return p


def sample_run(args, out: Path, heap_warmup: float):
    """Run the graph; returns ({process: [(sim s, KiB)]}, wall s, restarts)."""
    sim_seconds = args.sim_hours * 3600.0
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randrange(101, 200)))
    env = {} if args.no_tracemalloc else {
        'FISHRIG_TRACEMALLOC_DIR': str(out / 'heap'), 'FISHRIG_TRACEMALLOC_WARMUP': f'{heap_warmup:.0f}',
        'FISHRIG_TRACEMALLOC_EVERY': '30'}
    (out / 'heap').mkdir(parents=True, exist_ok=True)
    overrides = {'fish_sim.seed': args.seed, 'q_agent.seed': args.seed, 'q_agent.mode': 'train',
                 'q_agent.train_steps': int(sim_seconds), 'q_agent.log_every': 0}
    log = open(out / 'graph.log', 'w', buffering=1)
    samples, t0 = {}, time.monotonic()
    handle = graph.start_graph('sim', overrides=overrides, record_dir=out / 'bag', state_dir=out / 'state',
                               env=env, log=lambda line: log.write(line + '\n'), respawn=False)
    soak = SoakNode()
    next_mode, mode_i, last, next_report = 300.0, 0, 0.0, 1800.0
    try:
        while soak.sim_time < sim_seconds:
            soak.spin(0.2)
            if handle.check():
                raise SystemExit(f'bench_memory: a process died: {handle.check()[0].report()}')
            if soak.sim_time >= next_mode:
                mode_i += 1
                soak.set_mode(MODES[mode_i % len(MODES)])
                next_mode += 300.0
            if time.monotonic() - last >= args.sample_every:
                last = time.monotonic()
                for name, p in handle.processes.items():
                    samples.setdefault(name, []).append((soak.sim_time, _rss_kib(p.pid)))
            if soak.sim_time >= next_report:
                next_report += 1800.0
                print(f'bench_memory: sim {soak.sim_time / 3600:.2f} h after '
                      f'{time.monotonic() - t0:.0f} s wall', flush=True)
    finally:
        soak.close()
        handle.stop()
        log.close()
    return samples, time.monotonic() - t0


def growth(values):
    """(RSS MB a fifth in, at the end, least-squares and Theil-Sen slopes in MB per sim hour) over the
    last 80 % of the samples."""
    pts = [(t / 3600.0, kib / 1024.0) for t, kib in values if kib]
    tail = pts[len(pts) // 5:]
    x, y = np.array([p[0] for p in tail]), np.array([p[1] for p in tail])
    ols = float(np.polyfit(x, y, 1)[0]) if len(tail) > 2 and np.ptp(x) > 0 else 0.0
    return tail[0][1], float(np.median(y[-5:])), ols, theil_sen_slope(x, y)


def top_heap_line(out: Path, name: str):
    files = sorted((out / 'heap').glob(f'{name}.*.txt'))
    if not files:
        return '(not traced: tracemalloc runs in the nodes only)'
    lines = files[-1].read_text().splitlines()
    return lines[1] if len(lines) > 1 else lines[0]


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    out = Path(args.out)
    if (out / 'bag').exists():
        print(f'bench_memory: {out} holds a run already; give another --out', file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    # the heap's baseline a fifth into the run (its wall length guessed at 60 strict steps per second)
    samples, wall = sample_run(args, out, heap_warmup=args.sim_hours * 3600.0 / 60.0 / 5.0)
    result = {'sim_hours': args.sim_hours, 'seed': args.seed, 'wall_s': round(wall, 1), 'processes': {}}
    lines = [f'bench_memory: {args.sim_hours:g} sim hours of strict lockstep, no faults, '
             f'in {wall:.0f} s wall']
    for name, values in samples.items():
        start, end, ols, ts = growth(values)
        heap = top_heap_line(out, name)
        result['processes'][name] = {
            'rss_mb_at_fifth': round(start, 2), 'rss_mb_end': round(end, 2),
            'slope_mb_per_sim_h': round(ols, 3), 'theil_sen_mb_per_sim_h': round(ts, 3),
            'samples': len(values), 'top_heap_growth': heap}
        lines.append(f'  {name:22s} RSS {start:6.1f} -> {end:6.1f} MB; slope {ols:+.3f} MB per sim hour '
                     f'(Theil-Sen {ts:+.3f}); heap: {heap}')
    worst = max(result['processes'].items(), key=lambda kv: kv[1]['slope_mb_per_sim_h'])
    passed = worst[1]['slope_mb_per_sim_h'] < args.limit
    result['passed'] = passed
    (out / 'memory.json').write_text(json.dumps(result, indent=2))
    lines.append(f'bench_memory: {"PASS" if passed else "FAIL"}: the fastest growth is {worst[0]}\'s '
                 f'{worst[1]["slope_mb_per_sim_h"]:+.3f} MB per sim hour (limit {args.limit:g}) '
                 f'-> {out}/memory.json')
    print('\n'.join(lines))
    return 0 if passed else 1


if __name__ == '__main__':
    sys.exit(main())
