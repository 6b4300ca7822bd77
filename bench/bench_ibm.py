"""Speed of the individual-based school under the agent (fish_core.ibm_fast), and how guidance on
it depends on the virtual fish's perception (the sensitivity table of issue 18, item 3).

Prints: the host's load; Q-learning steps per second on one core (CPU time of this process) with 1,
5 and 8 fish (each step is 1 s of simulated time, about 2 kicks per fish), the centroid model's fast
trainer in the same run and the ratio; kicks per second. Target (issue 18): >= 200,000 steps/s per
core with 5 fish. ``--parts``: the 5-fish step split into the measurement (``ibm_fast._measure``
timed alone in a compiled loop over recorded school states) and the kicks (the rest, per kick).
``--sensitivity``: the mean reward R of stay_at_edge, the heuristic and the
learned policy (trained N steps) with 5 fish for virtual_gain x p, and k = 1 vs 2.

    source env.sh && python bench/bench_ibm.py [--steps 2e5] [--parts] [--sensitivity [--train 1e5]]
"""

import argparse
import os
import time

import numba as nb
import numpy as np

from fish_core.fast import FastRNG, FastSim
from fish_core.fast import warm_up as warm_centroid
from fish_core.ibm import IBMParams
from fish_core.ibm_fast import _T, FastIBM, _measure, train_and_evaluate_ibm
from fish_core.ibm_fast import warm_up as warm_ibm


def cpu_rate(fn, steps):
    c0 = time.process_time()
    fn()
    return steps / (time.process_time() - c0)


def speed(steps):
    rows = {}
    for n in (1, 5, 8):
        sim = FastIBM(IBMParams(n_fish=n), rng=FastRNG.from_seed(n))
        q = sim.new_q()
        rate = cpu_rate(lambda: sim.run('train', steps, q), steps)
        rows[n] = (rate, sim.kicks / steps * rate, sim.fallbacks)
    centroid = FastSim(rng=FastRNG.from_seed(0))
    qc = centroid.new_q()
    c_steps = 50 * steps
    c_rate = cpu_rate(lambda: centroid.run('train', c_steps, qc), c_steps)
    return rows, c_rate


@nb.njit
def _measure_loop(Fs, ts, cfg, shape, seen, out, rounds):
    stamp = 0
    for _ in range(rounds):
        for k in range(Fs.shape[0]):
            stamp += 1
            _measure(Fs[k], ts[k], cfg, shape, seen, stamp, out)
    return stamp


def parts(steps, n_states=200, rounds=50):
    """(us per step, us of it in the measurement, kicks per step) with 5 fish."""
    sim = FastIBM(IBMParams(n_fish=5), rng=FastRNG.from_seed(1))
    q = sim.new_q()
    sim.run('train', 100, q)
    k0 = sim.kicks
    step_us = 1e6 / cpu_rate(lambda: sim.run('train', steps, q), steps)
    kicks = (sim.kicks - k0) / steps
    Fs, ts = np.empty((n_states, *sim.F.shape)), np.empty(n_states)
    for k in range(n_states):
        sim.run('train', 7, q)
        Fs[k], ts[k] = sim.F, sim.sim[_T]
    seen, out = np.zeros_like(sim.seen), np.empty(5)
    _measure_loop(Fs[:1], ts[:1], sim.cfg, sim.shape, seen, out, 1)
    seen[:] = 0
    measure_us = 1e6 / cpu_rate(lambda: _measure_loop(Fs, ts, sim.cfg, sim.shape, seen, out, rounds),
                                n_states * rounds)
    return step_us, measure_us, kicks


def sensitivity(n_train, m_eval):
    print(f'R with 5 fish, M = {m_eval} (trained N = {n_train:.0e}); seed 0')
    print('| k | virtual_gain | p | stay_at_edge | heuristic | learned |')
    print('|---|---|---|---|---|---|')
    for k in (1, 2):
        for gain in (0.5, 1.0, 2.0):
            for p in (0.0, 0.6, 0.9):
                ibm = IBMParams(n_fish=5, k_neighbours=k, virtual_gain=gain, p_ignore=p)
                edge = FastIBM(ibm, rng=FastRNG.from_seed([0, 1, k])).run('stay_at_edge', m_eval)
                heur = FastIBM(ibm, rng=FastRNG.from_seed([0, 2, k])).run('heuristic', m_eval)
                learned, _ = train_and_evaluate_ibm(n_train, m_eval, ibm, rng=FastRNG.from_seed([0, 3, k]))
                print(f'| {k} | {gain:g} | {p:g} | {edge:.3f} | {heur:.3f} | {learned:.3f} |')
    no_stim = FastIBM(IBMParams(n_fish=5), rng=FastRNG.from_seed([0, 4])).run('no_stimulus', m_eval)
    print(f'no_stimulus (5 fish, k = 2): R = {no_stim:.3f}')


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--steps', type=float, default=2e5, help='agent steps per measurement (default 2e5)')
    ap.add_argument('--parts', action='store_true', help='also the 5-fish step split: measurement / kicks')
    ap.add_argument('--sensitivity', action='store_true', help='also the gain x p x k table')
    ap.add_argument('--train', type=float, default=1e5, help='--sensitivity: training steps (default 1e5)')
    ap.add_argument('--M', type=int, default=9000, help='--sensitivity: evaluation steps (default 9000)')
    args = ap.parse_args()
    warm_centroid()
    warm_ibm()
    steps = int(args.steps)
    print(f'load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores')
    rows, c_rate = speed(steps)
    for n, (rate, kicks, fallbacks) in rows.items():
        print(f'ibm {n} fish: {rate / 1e3:.0f} k learning steps/s on one core (cpu), {kicks / 1e6:.2f} M '
              f'kicks/s, {fallbacks} fallback kicks' + ('  [target >= 200 k]' if n == 5 else ''))
    print(f'centroid model (fast trainer), same run: {c_rate / 1e6:.1f} M learning steps/s')
    print('ratio centroid / ibm: ' + ', '.join(f'{c_rate / r[0]:.0f}x ({n} fish)' for n, r in rows.items()))
    if args.parts:
        step_us, measure_us, kicks = parts(steps)
        print(f'5 fish: {step_us:.2f} us per step = measurement {measure_us:.2f} us (ibm_fast._measure '
              f'alone) + {kicks:.2f} kicks x {(step_us - measure_us) / kicks:.3f} us')
    if args.sensitivity:
        sensitivity(int(args.train), args.M)


if __name__ == '__main__':
    main()
