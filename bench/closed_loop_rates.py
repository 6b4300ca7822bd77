"""Throughput of the `sim` graph (tools/graph sim) at a few /clock speed-ups.

For each speed-up: start the real graph (fish_sim publishing /clock, virtual_fish_display output
none, q_agent mode learned; separate `ros2 run` processes), let it warm up, then count for
--seconds wall seconds what arrives in this process: agent steps (/agent/step), school and virtual
centroids, and sim seconds (/clock). Baseline measured in the same run: the sim alone (no display,
no agent) at the highest speed-up. Last lines: the figures and the ratio to the 50 steps/s target.

  scripts/with-env python bench/closed_loop_rates.py [--speedups 25 50 75] [--seconds 8]
"""

import argparse
import os
import random
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'tools'))
os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randrange(101, 200)))
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import rclpy  # noqa: E402
from fish_msgs.msg import AgentStep  # noqa: E402
from fishrig_tools.graph import start_graph  # noqa: E402
from geometry_msgs.msg import PointStamped  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402


class Counter:
    def __init__(self, node):
        self.n = {'step': 0, 'school': 0, 'virtual': 0}
        self.clock = None
        self.steps = []
        node.create_subscription(AgentStep, '/agent/step', self._step, 100)
        node.create_subscription(PointStamped, '/school/centroid', lambda m: self._inc('school'), 100)
        node.create_subscription(PointStamped, '/virtual/centroid', lambda m: self._inc('virtual'), 100)
        node.create_subscription(Clock, '/clock', self._clock, 10)

    def _inc(self, k):
        self.n[k] += 1

    def _step(self, m):
        self.n['step'] += 1
        self.steps.append(m.step)

    def _clock(self, m):
        self.clock = m.clock.sec + m.clock.nanosec * 1e-9

    def reset(self):
        self.n = dict.fromkeys(self.n, 0)
        self.steps = []


def measure(node, ex, counter, seconds, warmup=3.0):
    end = time.monotonic() + warmup
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    counter.reset()
    c0, t0 = counter.clock or 0.0, time.monotonic()
    while time.monotonic() - t0 < seconds:
        ex.spin_once(timeout_sec=0.05)
    wall = time.monotonic() - t0
    sim = (counter.clock or 0.0) - c0
    rates = {k: v / wall for k, v in counter.n.items()}
    rates['sim_rate'] = sim / wall
    rates['missed'] = max(0, int(round(sim)) - counter.n['step'])
    return rates


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--speedups', type=float, nargs='+', default=[25.0, 50.0])
    ap.add_argument('--seconds', type=float, default=8.0)
    args = ap.parse_args()
    rclpy.init()
    node = rclpy.create_node('bench_closed_loop_rates')
    ex = rclpy.executors.SingleThreadedExecutor()
    ex.add_node(node)
    counter = Counter(node)
    results = {}
    top = max(args.speedups)
    with start_graph('sim', overrides={'fish_sim.speedup': top}, log=None,
                     exclude=('virtual_fish_display', 'q_agent')) as g:
        base = measure(node, ex, counter, args.seconds)
        assert not g.check(), [p.report() for p in g.check()]
    print(f'baseline sim alone @{top:g}x: centroids/s={base["school"]:.0f} sim_rate={base["sim_rate"]:.1f}x')
    for s in args.speedups:
        with start_graph('sim', overrides={'fish_sim.speedup': s, 'q_agent.log_every': 0}, log=None) as g:
            r = measure(node, ex, counter, args.seconds)
            dead = g.check()
            assert not dead, [p.report() for p in dead]
        results[s] = r
        print(f'graph @{s:g}x: steps/s={r["step"]:.1f} centroids/s={r["school"]:.0f} '
              f'virtual/s={r["virtual"]:.0f} sim_rate={r["sim_rate"]:.1f}x missed_steps={r["missed"]}')
    node.destroy_node()
    rclpy.try_shutdown()
    best = max(results.values(), key=lambda r: r['step'])
    at_top = results[top]
    print(f'sim_rate with display+agent / sim alone @{top:g}x: {at_top["sim_rate"] / base["sim_rate"]:.2f}')
    print(f'steps/s @{top:g}x = {at_top["step"]:.1f} (target 50: ratio {at_top["step"] / 50:.2f}); '
          f'best {best["step"]:.1f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
