#!/usr/bin/env python3
"""tools/play: does it keep the rate? (a) a bag of one hour of the 10 Hz graph without images at
--rate 10; (b) a camera bag of 1280x1080 bgr8 frames at its recorded frame rate (10 Hz).

  source env.sh && ROS_DOMAIN_ID=60 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST python bench/bench_play.py
  python bench/bench_play.py --part graph --minutes 60 --rate 10
  python bench/bench_play.py --part image --image-seconds 20 --image-hz 10

tools/play runs as its own process (as a user runs it); this process subscribes to every topic and
notes when each message arrives. Timing error of a message = (arrival - first arrival) - (header stamp
- first stamp) / rate, i.e. how far off its place in the bag's schedule it arrived (no clock
synchronisation between the processes needed). Achieved factor = bag seconds covered / wall seconds
between the first and the last arrival. Baseline (same run): the requested factor (graph) and the
recorded frame rate (image); the ratios are on the last lines.
"""

import argparse
import json
import os
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from fishrig_tools import bagio, playsched, synthbag

ROOT = Path(__file__).resolve().parents[1]

LARGE_IMAGES = {'FASTRTPS_DEFAULT_PROFILES_FILE': str(ROOT / 'config' / 'dds' / 'fastdds_large_images.xml')}


class Receiver:
    """An rclpy node in this process: header-stamped topics timed, every topic counted."""

    def __init__(self, stamped, counted, best_effort=False):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        self.rclpy = rclpy
        rclpy.init()
        self.node = rclpy.create_node('bench_play_receiver')
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT if best_effort
                         else ReliabilityPolicy.RELIABLE)
        self.arrivals = []               # (monotonic s, stamp ns)
        self.counts = {}
        for topic, cls in stamped.items():
            self.node.create_subscription(cls, topic, lambda m, t=topic: self._stamped(t, m), qos)
        for topic, cls in counted.items():
            self.node.create_subscription(cls, topic, lambda m, t=topic: self._count(t), qos, raw=True)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        try:
            self.executor.spin()
        except Exception:   # shutdown
            pass

    def _stamped(self, topic, msg):
        now = time.monotonic()
        self.arrivals.append((now, msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def _count(self, topic):
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def close(self):
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown()

    def figures(self, rate):
        arr = sorted(self.arrivals, key=lambda a: a[1])
        if len(arr) < 2:
            return {'received_stamped': len(arr)}
        w0, s0 = arr[0]
        errs = [(w - w0) - (s - s0) * 1e-9 / rate for w, s in arr]
        # the first arrival may itself be late: measure against the median offset
        med = playsched.percentile(errs, 50)
        dev = [abs(e - med) for e in errs]
        wall = max(w for w, _ in arr) - min(w for w, _ in arr)
        span = (arr[-1][1] - arr[0][1]) * 1e-9
        return {'received_stamped': len(arr), 'error_p50_ms': playsched.percentile(dev, 50) * 1e3,
                'error_p99_ms': playsched.percentile(dev, 99) * 1e3, 'error_max_ms': max(dev) * 1e3,
                'achieved_rate': span / wall if wall > 0 else float('nan'), 'wall_s': wall, 'bag_s': span}


def play(bag, rate, tmp, env=None, extra=()):
    summary = Path(tmp) / f'summary_{Path(bag).name}.json'
    cmd = [str(ROOT / 'tools' / 'play'), str(bag), '--rate', str(rate), '--wait-for-subscribers', '60',
           '--no-progress', '--summary-json', str(summary), *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, **(env or {})})
    if proc.returncode != 0:
        raise SystemExit(f'tools/play failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}')
    return json.loads(summary.read_text())


def graph_part(args, tmp):
    from geometry_msgs.msg import PointStamped
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float32, Int8

    from fish_msgs.msg import AgentStep
    n = int(args.minutes * 60)
    rng = np.random.default_rng(0)
    d = synthbag.alternating_direction(n, 60)
    x = np.clip(np.where(d > 0, 0.55, 0.40) + rng.normal(0, 0.08, n), 0, 1)
    store = bagio.project_typestore()
    ClockT, Time = store.types['rosgraph_msgs/msg/Clock'], store.types['builtin_interfaces/msg/Time']

    def with_clock(msgs):
        last = None
        for topic, msgtype, stamp, msg in msgs:
            if topic == '/school/centroid' and (last is None or stamp - last >= 10**8):
                last = stamp
                yield '/clock', 'rosgraph_msgs/msg/Clock', stamp, ClockT(clock=Time(sec=stamp // 10**9,
                                                                                     nanosec=stamp % 10**9))
            yield topic, msgtype, stamp, msg
    t0 = time.perf_counter()
    bag = bagio.write_synthetic_bag(Path(tmp) / 'graph_hour', with_clock(synthbag.graph_messages(
        x, d, mode='learned', centroid_hz=10, virtual_hz=20, x_virtual=np.clip(x + 0.1 * d, 0, 1))))
    info = bagio.BagStream(bag).info
    print(f'graph bag: {args.minutes:g} min, {info.message_count} messages '
          f'({(info.end_ns - info.start_ns) * 1e-9:.0f} bag s), written in {time.perf_counter() - t0:.1f} s',
          flush=True)
    rec = Receiver({'/school/centroid': PointStamped, '/virtual/centroid': PointStamped,
                    '/agent/step': AgentStep},
                   {'/agent/action': Int8, '/agent/reward': Float32, '/clock': Clock})
    try:
        t1 = time.perf_counter()
        summary = play(bag, args.rate, tmp)
        time.sleep(1.0)
        wall = time.perf_counter() - t1
    finally:
        rec.close()
    fig = rec.figures(args.rate)
    received = sum(rec.counts.values())
    print(f'graph: played {summary["messages"]} messages in {summary["wall_s"]:.1f} s wall ({wall:.1f} s '
          f'with start-up), player: achieved {summary["achieved_rate"]:.3f}x, lateness p50 '
          f'{summary["error_p50_ms"]:.2f} ms p99 {summary["error_p99_ms"]:.2f} ms '
          f'max {summary["error_max_ms"]:.1f} ms', flush=True)
    print(f'graph: received {received}/{summary["messages"]} messages; receiver: achieved '
          f'{fig["achieved_rate"]:.3f}x, timing error p50 {fig["error_p50_ms"]:.2f} ms '
          f'p99 {fig["error_p99_ms"]:.2f} ms max {fig["error_max_ms"]:.1f} ms '
          f'({fig["received_stamped"]} header-stamped messages)', flush=True)
    return {'requested': args.rate, 'player': summary['achieved_rate'], 'receiver': fig['achieved_rate'],
            'p50': fig['error_p50_ms'], 'p99': fig['error_p99_ms'], 'lost': summary['messages'] - received}


def image_part(args, tmp):
    from sensor_msgs.msg import Image
    store = bagio.project_typestore()
    ImageT, Header, Time = (store.types[t] for t in ('sensor_msgs/msg/Image', 'std_msgs/msg/Header',
                                                     'builtin_interfaces/msg/Time'))
    w, h, hz, n = 1280, 1080, args.image_hz, int(args.image_seconds * args.image_hz)
    base = np.random.default_rng(1).integers(0, 255, (h, w, 3), dtype=np.uint8)

    def frames():
        t0 = 1_700_000_000 * 10**9
        for i in range(n):
            ns = t0 + int(i * 1e9 / hz)
            img = np.roll(base, i * 8, axis=1)
            yield '/camera/image_raw', 'sensor_msgs/msg/Image', ns, ImageT(
                header=Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id='camera'),
                height=h, width=w, encoding='bgr8', is_bigendian=0, step=w * 3, data=img.reshape(-1))
    t1 = time.perf_counter()
    offers = {'/camera/image_raw': [{'history': 'keep_last', 'depth': 5, 'reliability': 'best_effort',
                                     'durability': 'volatile'}]}
    bag = bagio.write_synthetic_bag(Path(tmp) / 'camera', frames(), offers=offers)
    size = sum(f.stat().st_size for f in bag.iterdir()) / 1e6
    print(f'image bag: {n} frames {w}x{h} bgr8 at {hz:g} Hz ({size:.0f} MB), written in '
          f'{time.perf_counter() - t1:.1f} s', flush=True)
    os.environ.update(LARGE_IMAGES)           # this process's receiver too (set before rclpy.init)
    rec = Receiver({'/camera/image_raw': Image}, {}, best_effort=True)
    try:
        summary = play(bag, 1.0, tmp, env=LARGE_IMAGES)
        time.sleep(1.0)
    finally:
        rec.close()
    fig = rec.figures(1.0)
    got = rec.counts.get('/camera/image_raw', 0)
    fps = (got - 1) / fig['wall_s'] if fig.get('wall_s') else float('nan')
    print(f'image: played {summary["messages"]} frames in {summary["wall_s"]:.1f} s, player achieved '
          f'{summary["achieved_rate"]:.3f}x, lateness p50 {summary["error_p50_ms"]:.2f} ms p99 '
          f'{summary["error_p99_ms"]:.2f} ms', flush=True)
    print(f'image: received {got}/{n} frames, {fps:.2f} frames/s, timing error p50 '
          f'{fig["error_p50_ms"]:.2f} ms p99 {fig["error_p99_ms"]:.2f} ms', flush=True)
    return {'hz': hz, 'fps': fps, 'received': got, 'n': n, 'p50': fig['error_p50_ms'],
            'p99': fig['error_p99_ms']}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--part', choices=('graph', 'image', 'all'), default='all')
    p.add_argument('--minutes', type=float, default=60.0, help='length of the graph bag (default 60)')
    p.add_argument('--rate', type=float, default=10.0, help='--rate of the graph bag (default 10)')
    p.add_argument('--image-seconds', type=float, default=20.0)
    p.add_argument('--image-hz', type=float, default=10.0)
    args = p.parse_args()
    with tempfile.TemporaryDirectory(prefix='bench_play_') as tmp:
        g = graph_part(args, tmp) if args.part in ('graph', 'all') else None
        im = image_part(args, tmp) if args.part in ('image', 'all') else None
    print('---')
    if g:
        print(f'graph {args.minutes:g} min at --rate {g["requested"]:g}: achieved {g["receiver"]:.3f}x '
              f'at the receiver ({g["player"]:.3f}x player side) = {g["receiver"] / g["requested"]:.4f} '
              f'of the requested factor (baseline); timing error p50 {g["p50"]:.2f} ms, '
              f'p99 {g["p99"]:.2f} ms; lost {g["lost"]}')
    if im:
        print(f'image 1280x1080 at {im["hz"]:g} Hz: {im["fps"]:.2f} frames/s received = '
              f'{im["fps"] / im["hz"]:.3f} of the recorded frame rate (baseline); '
              f'{im["received"]}/{im["n"]} frames; timing error p50 {im["p50"]:.2f} ms, '
              f'p99 {im["p99"]:.2f} ms')


if __name__ == '__main__':
    main()
