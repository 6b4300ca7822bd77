"""Throughput of the `sim` graph (tools/graph sim) at a few /clock speed-ups.

For each speed-up: start the real graph (fish_sim publishing /clock, virtual_fish_display output
none, q_agent mode learned; separate `ros2 run` processes), let it warm up, then count for
--seconds wall seconds the agent's steps (/agent/step: 1 message per sim second, so this listener
adds little load); sim seconds come from the steps' stamps (sim time of the centroid each step was
taken on), missed steps = sim seconds - steps. Baseline measured in the same run: the sim alone (no
display, no agent) at the highest speed-up, its sim rate from /clock (best effort, depth 1).
Each speed-up runs with fish_sim's lockstep off and on (--lockstep): off, a loaded machine misses
steps; on, sim time waits for each step, so nothing is missed and steps/s drops instead.
Last lines: the figures and the ratio to the 50 steps/s target.

  scripts/with-env python bench/closed_loop_rates.py [--speedups 25 50 75] [--seconds 8] [--lockstep on]
"""

import argparse
import os
import random
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randrange(101, 200)))
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from fish_msgs.msg import AgentStep
from fishrig_tools.graph import start_graph


class Counter:
    def __init__(self, node):
        self.stamps = []
        self.clock = []
        node.create_subscription(AgentStep, '/agent/step', self._step, 100)
        node.create_subscription(Clock, '/clock', self._clock, QoSProfile(
            depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))

    def _step(self, m):
        self.stamps.append((time.monotonic(), m.header.stamp.sec + m.header.stamp.nanosec * 1e-9))

    def _clock(self, m):
        self.clock.append((time.monotonic(), m.clock.sec + m.clock.nanosec * 1e-9))

    def reset(self):
        self.stamps, self.clock = [], []


def measure(ex, counter, seconds, warmup=3.0):
    end = time.monotonic() + warmup
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    counter.reset()
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        ex.spin_once(timeout_sec=0.05)
    out = {}
    for key, series in (('steps', counter.stamps), ('clock', counter.clock)):
        if len(series) >= 2:
            (w0, s0), (w1, s1) = series[0], series[-1]
            out[key + '_sim_rate'] = (s1 - s0) / (w1 - w0)
    out['steps_per_s'] = len(counter.stamps) / seconds
    if len(counter.stamps) >= 2:
        sim = counter.stamps[-1][1] - counter.stamps[0][1]
        out['missed'] = max(0, int(round(sim)) + 1 - len(counter.stamps))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--speedups', type=float, nargs='+', default=[25.0, 50.0])
    ap.add_argument('--seconds', type=float, default=8.0)
    ap.add_argument('--lockstep', choices=('off', 'on', 'both'), default='both')
    args = ap.parse_args()
    rclpy.init()
    node = rclpy.create_node('bench_closed_loop_rates')
    ex = rclpy.executors.SingleThreadedExecutor()
    ex.add_node(node)
    counter = Counter(node)
    results = {}
    top = max(args.speedups)
    with start_graph('sim', overrides={'fish_sim.speedup': top, 'fish_sim.lockstep': False}, log=None,
                     exclude=('virtual_fish_display', 'q_agent')) as g:
        base = measure(ex, counter, args.seconds)
        assert not g.check(), [p.report() for p in g.check()]
    print(f'baseline sim alone @{top:g}x: sim_rate={base["clock_sim_rate"]:.1f}x')
    modes = {'off': [False], 'on': [True], 'both': [False, True]}[args.lockstep]
    for s in args.speedups:
        for lock in modes:
            with start_graph('sim', overrides={'fish_sim.speedup': s, 'fish_sim.lockstep': lock,
                                               'q_agent.log_every': 0}, log=None) as g:
                r = measure(ex, counter, args.seconds)
                dead = g.check()
                assert not dead, [p.report() for p in dead]
            results[(s, lock)] = r
            print(f'graph @{s:g}x lockstep {"on " if lock else "off"}: steps/s={r["steps_per_s"]:.1f} '
                  f'sim_rate={r.get("steps_sim_rate", 0):.1f}x missed_steps={r.get("missed", 0)} '
                  f'({r.get("missed", 0) / max(1, r["steps_per_s"] * args.seconds):.1%})')
    node.destroy_node()
    rclpy.try_shutdown()
    best = max(results.values(), key=lambda r: r['steps_per_s'])
    at_top = results[(top, modes[-1])]
    print(f'sim_rate with display+agent / sim alone @{top:g}x: '
          f'{at_top.get("steps_sim_rate", 0) / base["clock_sim_rate"]:.2f}')
    print(f'steps/s @{top:g}x (lockstep {"on" if modes[-1] else "off"}) = {at_top["steps_per_s"]:.1f} '
          f'(target 50: ratio {at_top["steps_per_s"] / 50:.2f}); best {best["steps_per_s"]:.1f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
