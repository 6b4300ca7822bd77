"""Speed of the fast trainer vs today's kernel and the reference, what bounds it, and wall time of
the full --paper grid.

Prints (last lines): the host's load; the fast trainer's learning steps/s on one core and the ratio
to the kernel before the constant shape (``fast._run_generic``, same run, identical Q tables); the
lanes kernel (``fish_core.fast_lanes``, many trials per call, its own stream) against today's kernel
in the same run, its passes per step, ns per lane-pass and exp cost; what a
step's time goes to that no rewrite of the loop removes (libm exp calls, uniforms drawn); reference
steps/s and the ratio; the wall time of `tools/sim_study --paper --jobs 2` on each stream
(`--stream xoshiro`, then `--stream lanes`; skip both with --skip-grid).
Steps/s are on CPU time of this process (time.process_time), the fairer one-core figure on a shared
machine. Targets (issue 20): >= 50 M steps/s per core, grid < 8 s with 2 jobs; ratio >= 100x.

    source env.sh && python bench/bench_trainer.py [--skip-grid] [--steps 2e7]
"""

import argparse
import math
import os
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


def kernel_rates(agent, school, n, chunks=10):
    """CPU steps/s of the fast trainer and of the kernel before the constant shape (today's code,
    ``fast._run_generic``), training from one seed in alternating chunks of n / chunks steps (best
    chunk each: the host is shared). Both take the same steps; the Q tables are checked equal."""
    from fish_core.fast import FastRNG, FastSim, _run, _run_generic
    runs = {}
    for name, kernel in (('today', _run_generic), ('fast', _run)):
        sim = FastSim(agent, school, rng=FastRNG.from_seed(1))
        sim.kernel = kernel
        runs[name] = (sim, sim.new_q())
    chunk = n // chunks
    best = dict.fromkeys(runs, math.inf)
    for i in range(chunks):
        for name, (sim, q) in runs.items():
            c0 = time.process_time()
            sim.run('train', chunk, q, n_start=i * chunk, n_total=n)
            best[name] = min(best[name], time.process_time() - c0)
    if not np.array_equal(runs['today'][1], runs['fast'][1]):
        raise SystemExit('bench_trainer: the two kernels learned different Q tables')
    return {name: chunk / t for name, t in best.items()}


def lanes_rates(agent, school, n, chunks=10):
    """CPU steps/s of the lanes kernel (fish_core.fast_lanes: LANES trials per call, its own stream)
    and of today's kernel (fast._run, one trial), training in alternating chunks of n / chunks steps
    per trial (best chunk each); and the lanes kernel's passes per step and ns per lane-pass."""
    from fish_core import VirtualParams
    from fish_core import fast_lanes as fl
    from fish_core.fast import FastRNG, FastSim
    lanes = fl.LaneSim(agent, [school] * fl.LANES, VirtualParams(), [[1, k] for k in range(fl.LANES)])
    today = FastSim(agent, school, rng=FastRNG.from_seed(1))
    q = today.new_q()
    chunk = n // chunks
    best = {'lanes': math.inf, 'today': math.inf}
    passes = 0
    for i in range(chunks):
        c0 = time.process_time()
        n_end = float(lanes.st[fl._I * fl.LANES] + chunk)
        passes += lanes.kernel(fl.MODE['train'], n_end, n, lanes.cfg, lanes.icfg, lanes.p_react, lanes.q,
                               lanes.st, lanes.rs)
        best['lanes'] = min(best['lanes'], (time.process_time() - c0) / fl.LANES)
        c0 = time.process_time()
        today.run('train', chunk, q, n_start=i * chunk, n_total=n)
        best['today'] = min(best['today'], time.process_time() - c0)
    rates = {k: chunk / t for k, t in best.items()}
    per_step = passes / (chunks * chunk)
    return rates, per_step, 1e9 / rates['lanes'] / per_step


def exp_neg_ns(n=10 ** 7):
    """CPU ns of one fast_lanes._exp_neg (vectorised, 4 a vector) and of one libm exp (a call each) in
    the same array loop."""
    import numba as nb

    from fish_core.fast_lanes import _exp_neg

    @nb.njit
    def arith(x, out):
        for i in range(x.shape[0]):
            out[i] = _exp_neg(x[i])

    @nb.njit
    def libm(x, out):
        for i in range(x.shape[0]):
            out[i] = math.exp(x[i])

    x = -np.random.default_rng(0).random(n) * 3.0
    out = np.zeros_like(x)      # touched: the first loop would pay the page faults
    arith(x[:10], out[:10]), libm(x[:10], out[:10])
    times = []
    for fn in (arith, libm):
        c0 = time.process_time()
        fn(x, out)
        times.append((time.process_time() - c0) / n * 1e9)
    return times


def libm_exp_ns(n=10 ** 7):
    """CPU ns of one math.exp in a compiled loop (the call the kernel makes per segment piece),
    the loop's own cost (the same loop without exp) subtracted."""
    import numba as nb

    @nb.njit
    def with_exp(n, k):
        s = 0.0
        for i in range(n):
            s += math.exp(-k * ((i & 1023) * (3.0 / 1024)))
        return s

    @nb.njit
    def without_exp(n, k):
        s = 0.0
        for i in range(n):
            s += -k * ((i & 1023) * (3.0 / 1024))
        return s

    with_exp(10, 1.0), without_exp(10, 1.0)
    c0 = time.process_time()
    with_exp(n, 1.0)
    c1 = time.process_time()
    without_exp(n, 1.0)
    c2 = time.process_time()
    return max((c1 - c0) - (c2 - c1), 0.0) / n * 1e9


def per_step_counts(school, n=20000):
    """(libm exp calls, uniforms) per learning step of the fast trainer. exp: 2 per segment boundary
    inside a step (the school's piece up to it, the virtual group at it) + 1 for the step's last piece
    when a boundary fell inside it (a step without one uses the precomputed factor); boundary times do
    not depend on the policy, so the reference's count under a fixed action is the trainer's."""
    from fish_core import AgentParams
    from fish_core import reference as ref
    from fish_core.fast import FastRNG, FastSim
    sim = ref.ReferenceSim(AgentParams(), school, rng=np.random.default_rng(2))
    calls = 0
    for _ in range(n):
        b0 = sim.school.boundaries
        sim.step(2)
        k = sim.school.boundaries - b0
        calls += 2 * k + (k > 0)
    rng = FastRNG.from_stream(np.random.default_rng(3).random(20 * n))
    fsim = FastSim(AgentParams(), school, rng=rng)
    fsim.run('train', n, fsim.new_q())
    return calls / n, rng.consumed / n


def time_grid(stream='xoshiro'):
    """(wall s, CPU s of the workers, load average at the end) of `sim_study --paper --jobs 2
    --stream STREAM`."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        subprocess.run([str(ROOT / 'tools' / 'sim_study'), '--paper', '--jobs', '2', '--out', tmp,
                        '--no-progress', '--stream', stream], check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)
    return wall, cpu, os.getloadavg()[0]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--skip-grid', action='store_true', help='do not time the full --paper grid')
    ap.add_argument('--steps', type=float, default=2e7, help='fast trainer learning steps (default 2e7)')
    ap.add_argument('--ref-steps', type=float, default=2e4, help='reference learning steps (default 2e4)')
    args = ap.parse_args(argv)

    from fish_core import AgentParams, QLearner, SchoolParams
    from fish_core import reference as ref
    from fish_core.fast import warm_up
    load0 = os.getloadavg()[0]
    warm_up()
    school = SchoolParams(p_ignore=0.6)
    n_fast, n_ref = int(args.steps), int(args.ref_steps)

    paper = kernel_rates(AgentParams(), school, n_fast)
    heading = kernel_rates(AgentParams(state_variant='heading'), school, n_fast // 2)
    exp_ns = libm_exp_ns()
    from fish_core.fast_lanes import LANES
    from fish_core.fast_lanes import warm_up as warm_up_lanes
    warm_up_lanes()
    lanes, lane_passes, pass_ns = lanes_rates(AgentParams(), school, n_fast // 10)
    lanes_heading, _, _ = lanes_rates(AgentParams(state_variant='heading'), school, n_fast // 20)
    arith_exp_ns, array_exp_ns = exp_neg_ns()
    exp_calls, uniforms = per_step_counts(school)

    rng = np.random.default_rng(1)
    learner = QLearner(AgentParams(), rng)
    rsim = ref.ReferenceSim(AgentParams(), school, rng=rng)
    ref_cpu, ref_wall = measure(lambda: ref.run_policy(rsim, 'train', n_ref, learner), n_ref)
    grid = None if args.skip_grid else time_grid()
    grid_lanes = None if args.skip_grid else time_grid('lanes')

    fast_cpu = paper['fast']
    step_ns = 1e9 / fast_cpu
    exp_step_ns = exp_ns * exp_calls
    print(f'host: {os.cpu_count()} CPUs, load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} '
          'at the end (a shared host: figures are noisy, compare ratios from one run)')
    print(f'fast trainer (heading state): {heading["fast"] / 1e6:.1f} M steps/s (cpu); before the constant '
          f'shape {heading["today"] / 1e6:.1f}: ratio {heading["fast"] / heading["today"]:.2f}x')
    print(f'fast trainer, before the constant shape (today\'s kernel): {paper["today"] / 1e6:.1f} M steps/s '
          f'(cpu); ratio new/today {fast_cpu / paper["today"]:.2f}x (same run, identical Q)')
    print(f'fast trainer, bound: libm exp {exp_ns:.1f} ns per call x {exp_calls:.2f} calls per step = '
          f'{exp_step_ns:.0f} ns of the {step_ns:.0f} ns ({100 * exp_step_ns / step_ns:.0f} %; exp alone '
          f'would allow {1e3 / exp_step_ns:.0f} M steps/s), {uniforms:.2f} uniforms per step')
    print(f'fast trainer: {fast_cpu / 1e6:.1f} M learning steps/s on one core = {step_ns:.0f} ns per step '
          '(cpu time, best of 10 chunks)  [target >= 50]')
    print(f'lanes kernel ({LANES} trials per call, stream "lanes"): {lanes["lanes"] / 1e6:.1f} M steps/s per '
          f'core (cpu); today\'s kernel in the same run {lanes["today"] / 1e6:.1f}: ratio '
          f'{lanes["lanes"] / lanes["today"]:.2f}x  [target >= 50]')
    print(f'lanes kernel (heading state): {lanes_heading["lanes"] / 1e6:.1f} M steps/s; today\'s '
          f'{lanes_heading["today"] / 1e6:.1f}: ratio {lanes_heading["lanes"] / lanes_heading["today"]:.2f}x')
    print(f'lanes kernel, bound: {lane_passes:.2f} passes (events) per step x {pass_ns:.0f} ns per lane-pass '
          f'(4 lanes per AVX2 vector); exp in arithmetic {arith_exp_ns:.1f} ns vectorised vs libm '
          f'{array_exp_ns:.1f} ns in the same loop')
    print(f'reference: {ref_cpu / 1e3:.1f} k learning steps/s (cpu time; wall {ref_wall / 1e3:.1f} k/s)')
    print(f'ratio fast/reference: {fast_cpu / ref_cpu:.0f}x  [target >= 100]')
    if grid is not None:
        grid_wall, grid_cpu, load = grid
        print(f'full --paper grid: {grid_cpu:.1f} CPU-s in total (= {grid_cpu / 2:.1f} s on 2 idle cores); '
              f'load average during the run {load:.1f}')
        print(f'full --paper grid, --jobs 2: {grid_wall:.1f} s wall (incl. start-up and outputs)  '
              '[target < 8]')
        lanes_wall, lanes_cpu, load = grid_lanes
        print(f'full --paper grid, --stream lanes: {lanes_cpu:.1f} CPU-s (= {lanes_cpu / 2:.1f} s on 2 idle '
              f'cores), {lanes_wall:.1f} s wall with --jobs 2 (load average {load:.1f}); ratio of CPU-s '
              f'{grid_cpu / lanes_cpu:.2f}x  [target < 8 s]')
    else:
        print('full --paper grid: skipped (--skip-grid)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
