"""fish_camera sustained published rate from a 1280x1080 video file (looping), measured by a
subscriber in this process while the node runs as its own `ros2 run` process; then the machine-vision
backends at their emulators' full size beside the video file in the same run.

  python bench/bench_camera.py [--seconds 8] [--rates 60 120] [--backends file aravis pylon]
Target: >= 60 frames/s published at 1280x1080. Measured with Fast DDS's default transports and with
config/dds/fastdds_large_images.xml (32 MB shared-memory segment: 4 MB frames stay off UDP fragments,
which lose best-effort samples). The node's own log shows what it published.

The whole run is in a loopback-only network namespace (tests/helpers/netns.py; needs root), so camera
discovery stays on this machine. Backends (large-image transport): `file` = the 1280x1080 MJPG file
at --file-fps; `aravis` = arv-fake-gv-camera-0.8 at its full sensor, 2048x2048 Mono8, --aravis-fps,
GigE packets of 8 KB (loopback MTU 64 KB); `pylon` = Basler's emulation at its 1024x1040 Mono8, \
--pylon-fps. Latency =
this subscriber's receive time - header.stamp: for aravis the camera's exposure timestamp mapped onto
the ROS clock (exposure -> publish -> received), for the file the read time, for the pylon emulation
(no camera timestamps) the node's receive time. Last lines: the figures and the ratios to the file.
"""

import argparse
import os
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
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


def header_stamp_ns(raw):
    """header.stamp of a serialized sensor_msgs/Image (CDR: 4-byte encapsulation, then sec, nanosec)."""
    order = '<' if raw[1] == 1 else '>'
    sec, nsec = struct.unpack_from(order + 'iI', raw, 4)
    return sec * 10**9 + nsec


def measure(video, fps, seconds, params=None, latencies=None):
    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    params = params or {'source': video, 'loop': 'true', 'fps': float(fps)}
    log = tempfile.TemporaryFile(mode='w+')       # the node's own words, shown if no frame comes
    proc = subprocess.Popen(['ros2', 'run', 'fish_camera', 'camera_node', '--ros-args',
                             *[w for k, v in params.items() for w in ('-p', f'{k}:={v}')]],
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    rclpy.init()
    node = rclpy.create_node('bench_camera')
    stamps = []

    def on_frame(raw):
        stamps.append(time.monotonic())
        if latencies is not None:
            latencies.append((time.time_ns() - header_stamp_ns(raw)) / 1e6)

    # raw=True: count serialized messages without building 4 MB Python arrays (the rate measured is
    # the node's, not the Python deserialiser's)
    node.create_subscription(Image, '/camera/image_raw', on_frame, qos_profile_sensor_data, raw=RAW)
    try:
        deadline = time.monotonic() + 30
        while not stamps and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
        time.sleep(0.5)
        stamps.clear()
        if latencies is not None:
            latencies.clear()
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            rclpy.spin_once(node, timeout_sec=0.05)
        n = len(stamps)
        rate = (n - 1) / (stamps[-1] - stamps[0]) if n > 1 else 0.0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        try:
            os.killpg(proc.pid, signal.SIGINT)
        except ProcessLookupError:      # it ended by itself (a source it could not open)
            pass
        proc.wait(10)
    if n == 0:
        log.seek(0)
        said = [line.strip() for line in log.read().splitlines() if line.strip()][-3:]
        print(f"bench_camera: no frame from {params['source']}; the camera node said: " + ' | '.join(said),
              file=sys.stderr)
    log.close()
    return n, rate


def backends(args, video):
    """fps and latency p50/p99 of each backend at its emulator's full size, in one loopback netns."""
    from helpers.sysdeps import ensure_debian  # tests/helpers, through the bench/helpers link

    os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(ROOT / 'config' / 'dds' / 'fastdds_large_images.xml')
    aw, ah = args.aravis_size
    runs = {
        'file': ('1280x1080 MJPG video file', args.file_fps,
                 {'source': video, 'loop': 'true', 'fps': args.file_fps}),
        'aravis': (f'aravis:// arv-fake-gv-camera-0.8, {aw}x{ah} Mono8'
                   + (' (full sensor)' if (aw, ah) == (2048, 2048) else ''), args.aravis_fps,
                   {'source': 'aravis://127.0.0.1', 'fps': args.aravis_fps, 'width': aw, 'height': ah,
                    'packet_size': 8192, 'buffers': 16}),
        'pylon': ('pylon:// Basler emulation, 1024x1040 Mono8', args.pylon_fps,
                  {'source': 'pylon://', 'fps': args.pylon_fps}),
    }
    results = {}
    fake = None
    if 'aravis' in args.backends:
        ensure_debian(['aravis-tools'], lambda: shutil.which('arv-fake-gv-camera-0.8') is not None)
        fake = subprocess.Popen(['arv-fake-gv-camera-0.8', '-i', '127.0.0.1', '-s', 'BENCH1'],
                                stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, start_new_session=True)
        time.sleep(1.0)
    os.environ['PYLON_CAMEMU'] = '1'
    try:
        for name in args.backends:
            what, fps, params = runs[name]
            lat = []
            n, rate = measure(video, fps, args.seconds, params=params, latencies=lat)
            results[name] = (what, fps, n, rate, np.percentile(lat, 50) if lat else float('nan'),
                             np.percentile(lat, 99) if lat else float('nan'))
    finally:
        if fake is not None:
            os.killpg(fake.pid, signal.SIGINT)
            fake.wait(10)
        os.environ.pop('PYLON_CAMEMU', None)
    return results


def main():
    from helpers.netns import loopback_netns

    # The whole run in a loopback-only network namespace: camera discovery broadcasts stay on this
    # machine, and Fast DDS keeps process-wide state, so it must not change namespace mid-run.
    with loopback_netns():
        return run()


def run():
    ap = argparse.ArgumentParser()
    ap.add_argument('--seconds', type=float, default=8.0)
    ap.add_argument('--rates', type=float, nargs='+', default=[60.0, 120.0])
    ap.add_argument('--transports', nargs='+', default=['default', 'large'],
                    help="'default' = config/dds/fastdds.xml (Fast DDS's 512 KB shared-memory segment), "
                         "'large' = config/dds/fastdds_large_images.xml (32 MB)")
    ap.add_argument('--backends', nargs='*', default=['file', 'aravis', 'pylon'],
                    choices=['file', 'aravis', 'pylon'], help='machine-vision comparison (empty = skip)')
    ap.add_argument('--file-fps', type=float, default=30.0)
    ap.add_argument('--aravis-fps', type=float, default=30.0)
    ap.add_argument('--aravis-size', type=int, nargs=2, default=[2048, 2048], metavar=('W', 'H'),
                    help='the fake camera region (default its full 2048x2048 sensor)')
    ap.add_argument('--pylon-fps', type=float, default=60.0)
    args = ap.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(150 + os.getpid() % 40))
    video = make_video(CACHE / 'camera_1280x1080.avi')
    lines = []
    for transport in args.transports:
        if transport == 'large':
            os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = \
                str(ROOT / 'config' / 'dds' / 'fastdds_large_images.xml')
        else:
            os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(ROOT / 'config' / 'dds' / 'fastdds.xml')
        for fps in args.rates:
            n, rate = measure(video, fps, args.seconds)
            lines.append(f'camera node, 1280x1080 MJPG file, asked {fps:g} fps, {transport} DDS transport: '
                         f'received {rate:.1f} frames/s ({n} frames in {args.seconds:g} s; target >= 60; '
                         f'ratio to asked {rate / fps:.2f})')
    if args.backends:
        results = backends(args, video)
        base = results.get('file')
        for name, (what, fps, n, rate, p50, p99) in results.items():
            ratio = (f'; fps ratio to the file {rate / base[3]:.2f}, p50 latency ratio {p50 / base[4]:.2f}'
                     if base and base[3] > 0 and name != 'file' else '')
            lines.append(f'{name}: {what}, asked {fps:g} fps: received {rate:.1f} frames/s ({n} in '
                         f'{args.seconds:g} s), stamp -> received latency p50 {p50:.1f} ms, p99 {p99:.1f} ms'
                         f'{ratio}')
    print('\n'.join(lines))


if __name__ == '__main__':
    sys.exit(main())
