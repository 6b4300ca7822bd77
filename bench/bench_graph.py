#!/usr/bin/env python3
"""Closed-loop graph benchmarks (issue 5). Run: `source env.sh && python bench/bench_graph.py`.

1. Throughput: fish_sim (centroid output, /clock at --speedup x) + virtual_fish_display (output none)
   + q_agent (train) as separate `ros2 run` processes; steps per wall second counted from
   /agent/step over --throughput-seconds (target >= 50 steps/s).
2. Latency at real time: q_agent alone (wall clock); this process publishes /school/centroid stamped
   with the wall time and takes the time each /agent/action arrives; latency = arrival - stamp of the
   centroid that triggered the step (an upper bound of centroid-stamp -> action publish: it includes
   the DDS hop back). step_period 0.1 s with 100 Hz centroids gives more samples in less time; the
   callback path is the same as at 1 s / 10 Hz. Target p99 < 10 ms.
3. Graph vs offline trainer: the same training run (p = 0.6, N = --train-steps, guiding right, Q = 0,
   1/tau_virtual = 3 1/s as in Table 1) through the graph and with the fast trainer for several seeds;
   both Q tables evaluated with the reference evaluator (fish_core.reference.evaluate, M = 9000,
   several evaluation seeds). Equal policy quality within noise: R_graph is placed in the distribution
   of the offline runs (difference in offline sd, percentile). At N = 3000 that spread is wide (single
   runs range from about -0.4 to 0.75), so one graph run is a coarse check; larger --train-steps
   narrow it at N / speed-up wall seconds.
Figures on the last lines.
"""

import argparse
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
if 'ROS_DOMAIN_ID' not in os.environ:
    os.environ['ROS_DOMAIN_ID'] = str(150 + os.getpid() % 60)   # keep away from other runs


def pct(values, q):
    v = sorted(values)
    if not v:
        return math.nan
    k = (len(v) - 1) * q
    lo, hi = int(math.floor(k)), int(math.ceil(k))
    return v[lo] + (v[hi] - v[lo]) * (k - lo)


class Collector:
    def __init__(self, node):
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Int8

        from fish_msgs.msg import AgentStep
        from fish_msgs.srv import SetMode
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.node = node
        self.steps = []
        self.step_wall = []
        self.actions = []
        node.create_subscription(AgentStep, '/agent/step', self._on_step, qos)
        node.create_subscription(Int8, '/agent/action', lambda m: self.actions.append(time.time()), qos)
        self.client = node.create_client(SetMode, '/q_agent/set_mode')
        self.SetMode = SetMode

    def _on_step(self, m):
        self.steps.append(m)
        self.step_wall.append(time.monotonic())

    def set_mode(self, executor, mode, direction=0, timeout=10.0):
        end = time.monotonic() + timeout
        while not self.client.service_is_ready() and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        fut = self.client.call_async(self.SetMode.Request(mode=mode, direction=direction))
        while not fut.done() and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
        return fut.done() and fut.result().success


def spin_for(executor, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.01)


def wait_steps(executor, col, n, timeout):
    end = time.monotonic() + timeout
    while len(col.steps) < n:
        if time.monotonic() > end:
            raise RuntimeError(f'only {len(col.steps)} /agent/step messages within {timeout:g} s')
        executor.spin_once(timeout_sec=0.02)


def throughput(args, log_dir):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from fishrig_tools.protocol import start_graph
    results = {}
    for speedup in args.speedups:
        graph = start_graph('sim', {
            'fish_sim': {'speedup': speedup, 'seed': 1, 'publish_clock': True},
            'virtual_fish_display': {'use_sim_time': True},
            'q_agent': {'use_sim_time': True, 'mode': 'train', 'train_steps': 100000, 'seed': 1,
                        'log_every': 0},
        }, log_dir / f'throughput_{speedup:g}')
        rclpy.init()
        node = rclpy.create_node('bench_throughput')
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        col = Collector(node)
        try:
            wait_steps(ex, col, 5, 60)
            spin_for(ex, 1.0)
            n0, t0 = len(col.steps), time.monotonic()
            spin_for(ex, args.throughput_seconds)
            n1, t1 = len(col.steps), time.monotonic()
            rate = (n1 - n0) / (t1 - t0)
            window = col.steps[n0:n1]
            stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in window]
            missed = sum(max(0, int(round(b - a)) - 1) for a, b in zip(stamps, stamps[1:]))
            frac = missed / max(1, missed + len(window))
            results[speedup] = (rate, frac)
            print(f'throughput: speedup {speedup:g}x -> {rate:.1f} steps/s wall '
                  f'({n1 - n0} steps in {t1 - t0:.1f} s; {rate / speedup * 100:.0f}% of the asked rate; '
                  f'{missed} step boundaries missed = {frac * 100:.1f}%)', flush=True)
        finally:
            node.destroy_node()
            rclpy.try_shutdown()
            graph.stop()
    return results


def latency(args, log_dir):
    import signal

    import rclpy
    from geometry_msgs.msg import PointStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from fishrig_tools.graph import GraphProcess

    cmd = ['ros2', 'run', 'q_agent', 'agent_node', '--ros-args', '-p', 'mode:=stay_at_edge',
           '-p', 'step_period:=0.1', '-p', 'stale_timeout:=0.05', '-p', 'log_every:=0']
    agent = GraphProcess('q_agent', cmd, None, 8)
    rclpy.init()
    node = rclpy.create_node('bench_latency')
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(PointStamped, '/school/centroid', qos)
    vpub = node.create_publisher(PointStamped, '/virtual/centroid', qos)
    col = Collector(node)
    lat = []
    try:
        end = time.monotonic() + 30
        while node.count_subscribers('/school/centroid') < 1 or node.count_publishers('/agent/action') < 1:
            if time.monotonic() > end:
                raise RuntimeError('q_agent did not connect')
            ex.spin_once(timeout_sec=0.05)
        spin_for(ex, 0.5)
        period = 0.01
        t_next = time.monotonic()
        last_pub = None
        deadline = time.monotonic() + args.latency_seconds
        i = 0
        while time.monotonic() < deadline:
            now = time.monotonic()
            if now >= t_next:
                t_next += period
                m = PointStamped()
                wall = time.time()
                m.header.stamp.sec = int(wall)
                m.header.stamp.nanosec = int((wall - int(wall)) * 1e9)
                m.point.x, m.point.y = 0.5 + 0.3 * math.sin(i / 50), 0.5
                vpub.publish(m)
                n_act = len(col.actions)
                pub.publish(m)
                last_pub = (wall, n_act)
                i += 1
            ex.spin_once(timeout_sec=max(0.0, min(0.002, t_next - time.monotonic())))
            if last_pub is not None and len(col.actions) > last_pub[1]:
                lat.append((col.actions[last_pub[1]] - last_pub[0]) * 1e3)
                last_pub = None
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        agent.send(signal.SIGINT)
        if agent.wait(10) is None:
            agent.send(signal.SIGKILL)
            agent.wait(5)
    p50, p99 = pct(lat, 0.5), pct(lat, 0.99)
    print(f'latency: {len(lat)} steps at real time: p50 {p50:.2f} ms, p99 {p99:.2f} ms, '
          f'max {max(lat):.2f} ms', flush=True)
    return p50, p99, len(lat)


def graph_vs_offline(args, log_dir):
    import numpy as np
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from fish_core.fast import FastRNG, train_fast
    from fish_core.learner import QLearner, load_q
    from fish_core.params import AgentParams, SchoolParams, VirtualParams
    from fish_core.reference import evaluate
    from fishrig_tools.protocol import start_graph

    N = args.train_steps
    agent, school, virtual = AgentParams(), SchoolParams(p_ignore=0.6), VirtualParams(inv_tau_virtual=3.0)
    ck = Path(tempfile.mkdtemp(prefix='bench_graph_')) / 'q.npz'
    graph = start_graph('sim', {
        'fish_sim': {'speedup': args.train_speedup, 'seed': 11, 'publish_clock': True, 'p_ignore': 0.6},
        'virtual_fish_display': {'use_sim_time': True, 'inv_tau_virtual': 3.0},
        'q_agent': {'use_sim_time': True, 'mode': 'train', 'train_steps': N, 'seed': 11, 'log_every': 0,
                    'checkpoint': str(ck), 'checkpoint_every': 0, 'switch_every': 0, 'direction': 1},
    }, log_dir / 'graph_training')
    rclpy.init()
    node = rclpy.create_node('bench_training')
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    col = Collector(node)
    t0 = time.monotonic()
    try:
        wait_steps(ex, col, 1, 60)
        while sum(1 for s in col.steps if s.mode == 'train') < N:
            if time.monotonic() - t0 > N / args.train_speedup * 3 + 60:
                raise RuntimeError('graph training too slow')
            ex.spin_once(timeout_sec=0.02)
        col.set_mode(ex, 'learned')
        spin_for(ex, 0.3)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        graph.stop()
    wall = time.monotonic() - t0
    q_graph, meta = load_q(ck, agent.q_shape)
    done = meta.get('train_steps_done')
    print(f'graph training: {done} train steps (asked {N}), {meta.get("updates")} Q updates, '
          f'in {wall:.1f} s wall', flush=True)

    def score(q, seeds):
        return float(np.mean([evaluate('learned', 9000, agent, school, virtual, np.random.default_rng(s),
                                       QLearner(agent, np.random.default_rng(s), q=q)) for s in seeds]))
    eval_seeds = list(range(1000, 1000 + args.eval_seeds))
    r_graph = score(q_graph, eval_seeds)
    r_off = []
    for seed in range(args.offline_seeds):
        q = train_fast(N, agent, school, virtual, rng=FastRNG.from_seed(100 + seed))
        r_off.append(score(q, eval_seeds))
    r_hat = float(np.mean([evaluate('heuristic', 9000, agent, school, virtual, np.random.default_rng(s))
                           for s in eval_seeds]))
    mean_off, sd_off = statistics.mean(r_off), statistics.stdev(r_off) if len(r_off) > 1 else math.nan
    diff = r_graph - mean_off
    z = diff / sd_off if sd_off and sd_off > 0 else math.nan
    rank = sum(1 for r in r_off if r < r_graph) / len(r_off)
    print(f'graph-trained R = {r_graph:.4f}: percentile {rank * 100:.0f} of the offline runs', flush=True)
    print(f'offline trainer, {args.offline_seeds} seeds: R = {mean_off:.4f} +- {sd_off:.4f} (sd); '
          f'values {", ".join(f"{r:.3f}" for r in r_off)}', flush=True)
    return r_graph, mean_off, sd_off, diff, z, r_hat, done, rank


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--speedups', type=float, nargs='+', default=[50.0, 80.0, 120.0])
    p.add_argument('--throughput-seconds', type=float, default=6.0)
    p.add_argument('--latency-seconds', type=float, default=20.0)
    p.add_argument('--train-steps', type=int, default=3000)
    p.add_argument('--train-speedup', type=float, default=25.0,
                   help='speed-up of the graph training run (default 25, the protocol default: the loop must '
                        'keep up, or steps are missed and the school stops seeing the virtual fish)')
    p.add_argument('--offline-seeds', type=int, default=24)
    p.add_argument('--eval-seeds', type=int, default=2)
    p.add_argument('--skip', nargs='*', default=[], choices=['throughput', 'latency', 'training'])
    args = p.parse_args(argv)
    log_dir = Path(tempfile.mkdtemp(prefix='bench_graph_logs_'))
    lines = []
    if 'throughput' not in args.skip:
        res = throughput(args, log_dir)
        best = max(v[0] for v in res.values())
        healthy = max([v[0] for v in res.values() if v[1] <= 0.01] or [float('nan')])
        lines.append(f'FIGURE throughput_steps_per_wall_s {best:.1f} (healthy, <= 1% boundaries missed: '
                     f'{healthy:.1f}; speedups '
                     + ', '.join(f'{k:g}x: {v[0]:.1f} steps/s {v[1] * 100:.1f}% missed'
                                 for k, v in res.items())
                     + f'; target >= 50; ratio to target {best / 50:.2f})')
    if 'latency' not in args.skip:
        p50, p99, n = latency(args, log_dir)
        lines.append(f'FIGURE latency_centroid_to_action_ms p50 {p50:.2f} p99 {p99:.2f} '
                     f'(n = {n}; target p99 < 10; ratio p99/target {p99 / 10:.2f})')
    if 'training' not in args.skip:
        r_graph, mean_off, sd_off, diff, z, r_hat, done, rank = graph_vs_offline(args, log_dir)
        lines.append(f'FIGURE policy_quality N={args.train_steps} p=0.6: R_graph {r_graph:.4f}  '
                     f'R_offline {mean_off:.4f} +- {sd_off:.4f} (sd, {args.offline_seeds} seeds)  '
                     f'difference {diff:+.4f} '
                     f'({z:+.2f} sd, percentile {rank * 100:.0f})  '
                     f'R_hat(heuristic) {r_hat:.4f}  ratios R/R_hat graph {r_graph / r_hat:.3f} '
                     f'offline {mean_off / r_hat:.3f}')
    print(f'(node logs: {log_dir})')
    for line in lines:
        print(line)
    return 0


if __name__ == '__main__':
    sys.exit(main())
