"""fish_camera sustained published rate from a 1280x1080 video file (looping), measured by a
subscriber in this process while the node runs as its own `ros2 run` process.

  python bench/bench_camera.py [--seconds 8] [--rates 60 120]
Target: >= 60 frames/s published at 1280x1080. Measured with Fast DDS's default transports and with
config/dds/fastdds_large_images.xml (32 MB shared-memory segment: 4 MB frames stay off UDP fragments,
which lose best-effort samples). The node's own log shows what it published. Last lines: the figures.
"""

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RAW = True
CACHE = ROOT / '.cache' / 'bench'


def make_video(path, n=90, size=(1280, 1080), fps=60.0):
    if path.exists():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    out = cv2.VideoWriter(str(path) + '.part.avi', cv2.VideoWriter_fourcc(*'MJPG'), fps, size)
    rng = np.random.default_rng(0)
    base = np.full((size[1], size[0], 3), (230, 225, 220), np.uint8)
    for k in range(n):
        f = base.copy()
        for i in range(3):
            cv2.ellipse(f, (200 + 8 * k + 150 * i, 500 + 40 * i), (60, 14), 10 * i, 0, 360, (35, 35, 35), -1)
        f = cv2.add(f, rng.integers(0, 4, f.shape, dtype=np.uint8))
        out.write(f)
    out.release()
    os.replace(str(path) + '.part.avi', path)
    return path


def measure(video, fps, seconds):
    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    proc = subprocess.Popen(['ros2', 'run', 'fish_camera', 'camera_node', '--ros-args', '-p', f'source:={video}',
                             '-p', 'loop:=true', '-p', f'fps:={float(fps)}'],
                            stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, start_new_session=True)
    rclpy.init()
    node = rclpy.create_node('bench_camera')
    stamps = []
    # raw=True: count serialized messages without building 4 MB Python arrays (the rate measured is
    # the node's, not the Python deserialiser's)
    node.create_subscription(Image, '/camera/image_raw', lambda m: stamps.append(time.monotonic()),
                             qos_profile_sensor_data, raw=RAW)
    try:
        deadline = time.monotonic() + 30
        while not stamps and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
        time.sleep(0.5)
        stamps.clear()
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            rclpy.spin_once(node, timeout_sec=0.05)
        n = len(stamps)
        rate = (n - 1) / (stamps[-1] - stamps[0]) if n > 1 else 0.0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(10)
    return n, rate


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--seconds', type=float, default=8.0)
    ap.add_argument('--rates', type=float, nargs='+', default=[60.0, 120.0])
    ap.add_argument('--transports', nargs='+', default=['default', 'large'],
                    help="'default' Fast DDS transports, 'large' = config/dds/fastdds_large_images.xml")
    args = ap.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(150 + os.getpid() % 40))
    video = make_video(CACHE / 'camera_1280x1080.avi')
    lines = []
    for transport in args.transports:
        if transport == 'large':
            os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(ROOT / 'config' / 'dds' / 'fastdds_large_images.xml')
        else:
            os.environ.pop('FASTRTPS_DEFAULT_PROFILES_FILE', None)
        for fps in args.rates:
            n, rate = measure(video, fps, args.seconds)
            lines.append(f'camera node, 1280x1080 MJPG file, asked {fps:g} fps, {transport} DDS transport: received '
                         f'{rate:.1f} frames/s ({n} frames in {args.seconds:g} s; target >= 60; ratio to asked '
                         f'{rate / fps:.2f})')
    print('\n'.join(lines))


if __name__ == '__main__':
    sys.exit(main())
