"""Tracker per-frame time, one core: all four steps + camera -> viewport mapping, at 1280x1080 and
640x540 on rendered rig frames (fish_vision.camera_view: 3 real fish + 4 virtual sprites), against the
previous pipeline (tests/helpers/reference_tracker: the L1 pre-test), with the region of interest
(roi='tank') and against evaluating the trained SVM on every foreground pixel instead of the LUT (same
frames, same run), and on the idtracker.ai footage (test_A.avi, 1160x938, fetched into .cache/ if
missing). Then through the graph (bench_tracker_graph.py, --graph-seconds 0 skips it).

  python bench/bench_tracker.py [--frames 100] [--no-footage] [--graph-seconds 10] [--graph-fps 300]
Target: >= 500 frames/s at 1280x1080 in the pipeline. Last lines: the figures.
"""

import argparse
import os
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / '.cache' / 'bench'


def rig(size):
    from fish_core.calibration import Calibration
    from fish_vision.background import median_background
    from fish_vision.camera_view import CameraView, synthetic_display_frame

    w, h = size
    cal = Calibration(**Calibration.camera_from_boundaries(0.02 * w, 0.98 * w, 0.02 * h, 0.98 * h),
                      camera_size=size, display_size=(1366, 768))
    view = CameraView(cal, seed=1)
    blank = synthetic_display_frame(cal.display_size, None, cal)
    bg = median_background([view.render(blank, None)[0] for _ in range(5)])
    return cal, view, bg, lambda xy, seed: synthetic_display_frame(cal.display_size, xy, cal, n_fish=4,
                                                                   fish_length=0.12, seed=seed)


def train(view, bg, display):
    from fish_vision.classifier import ColourLut, train_svm
    real, virt = [], []
    for k in range(6):
        school = (0.2 + 0.12 * k, 0.5)
        img, _ = view.render(display((0.8 - 0.1 * k, 0.35), k), school)
        d = img.astype(np.int32) - bg.astype(np.int32)
        fg = np.einsum('ijk,ijk->ij', d, d) > 1600
        m = view.fish_mask(school) > 0
        far = cv2.dilate(m.astype(np.uint8), np.ones((5, 5), np.uint8)) == 0
        real.append(img[fg & m])
        virt.append(img[fg & far])
    model, report = train_svm(np.concatenate(real), np.concatenate(virt), max_per_class=1000)
    t0 = time.perf_counter()
    table, _ = model.compile_lut()
    return model, ColourLut(table), report, time.perf_counter() - t0


def time_frames(fn, frames, repeat=1):
    """CPU seconds per frame of this thread (on a quiet host the wall time; on a busy one, what the
    tracker itself costs, not how long it waited for a core)."""
    fn(frames[0])
    t0 = time.thread_time()
    for _ in range(repeat):
        for f in frames:
            fn(f)
    return (time.thread_time() - t0) / (repeat * len(frames))


def main():
    from helpers.reference_tracker import ReferenceTracker  # tests/helpers, through the bench/helpers link

    from fish_vision.pipeline import Tracker
    ap = argparse.ArgumentParser()
    ap.add_argument('--frames', type=int, default=60)
    ap.add_argument('--no-footage', action='store_true')
    ap.add_argument('--graph-seconds', type=float, default=10.0, help='per path; 0 = no graph run')
    ap.add_argument('--graph-fps', type=float, default=300.0, help="the video file's rate in the graph run")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    lines = []
    model = None
    for size in ((1280, 1080), (640, 540)):
        cal, view, bg, display = rig(size)
        if model is None:
            model, lut, report, t_lut = train(view, bg, display)
            lines.append(f'classifier: {report["support_vectors"]} support vectors, held-out accuracy '
                         f'{100 * report["accuracy"]:.1f} %, exact LUT compiled in {t_lut:.1f} s')
        rng = np.random.default_rng(0)
        frames = []
        for k in range(args.frames):
            school = tuple(rng.uniform(0.15, 0.85, 2))
            view.step_fish()
            frames.append(view.render(display(tuple(rng.uniform(0.15, 0.85, 2)), k), school)[0])
        tuning = dict(threshold=40.0, opening_iterations=2, kernel_size=3, calibration=cal)
        tracker = Tracker(bg, lut, **tuning)
        t_lut_frame = time_frames(tracker.process, frames, repeat=2)
        before = ReferenceTracker(bg, lut, **tuning)         # the pipeline before the byte pre-test
        t_before = time_frames(before.process, frames, repeat=2)
        tank = Tracker(bg, lut, roi='tank', **tuning)
        t_tank = time_frames(tank.process, frames, repeat=2)
        same_before = all(before.process(f).centroid == tracker.process(f).centroid
                          == tank.process(f).centroid for f in frames)
        fg_mean = np.mean([tracker.process(f).n_foreground for f in frames[:10]])

        class SvmLut:                      # the same pipeline, the SVM evaluated per foreground pixel
            is_real_bgr = staticmethod(model.is_real_bgr)
        slow = Tracker(bg, SvmLut, threshold=40.0, opening_iterations=2, kernel_size=3, calibration=cal)
        few = frames[:max(3, args.frames // 10)]
        t_svm_frame = time_frames(slow.process, few)
        same = all(slow.process(f).centroid == tracker.process(f).centroid for f in few)
        sim_model_path = ROOT / 'config' / 'sim' / 'classifier_model.npz'
        if sim_model_path.exists():      # a harder classifier (virtual sprites with black bars): more SVs
            from fish_vision.classifier import PixelSvm
            sim_model = PixelSvm.load(sim_model_path)

            class SimSvm:
                is_real_bgr = staticmethod(sim_model.is_real_bgr)
            t_sim_svm = time_frames(Tracker(bg, SimSvm, threshold=40.0, calibration=cal).process, few[:3])
            sim_note = (f'; per-pixel SVM of config/sim ({len(sim_model.support_vectors)} SVs) '
                        f'{1e3 * t_sim_svm:.0f} ms/frame = {t_sim_svm / t_lut_frame:.0f}x the LUT')
        else:
            sim_note = ''
        lines.append(f'{size[0]}x{size[1]}: pipeline {1e3 * t_lut_frame:.2f} ms/frame = '
                     f'{1 / t_lut_frame:.0f} frames/s, roi=tank {1 / t_tank:.0f} frames/s (target >= 500 at '
                     f'1280x1080); previous pipeline {1 / t_before:.0f} frames/s: ratio '
                     f'{t_before / t_lut_frame:.2f}x ({t_before / t_tank:.2f}x with roi=tank), identical '
                     f'centroids: {same_before}; per-pixel SVM {1e3 * t_svm_frame:.1f} ms/frame = '
                     f'{t_svm_frame / t_lut_frame:.0f}x the LUT; '
                     f'~{fg_mean:.0f} foreground px/frame; identical centroids: {same}{sim_note}')
    if not args.no_footage:
        from helpers import footage  # tests/helpers, through the bench/helpers link

        from fish_core.calibration import Calibration
        from fish_vision.background import median_background
        try:
            path = footage.fetch()
            bg = median_background(list(footage.frames(path, every=10)))
            frames = list(footage.frames(path, every=5))
            tracker = Tracker(bg, None, threshold=40.0, opening_iterations=2, kernel_size=3,
                              calibration=Calibration.for_sizes(footage.SIZE))
            t = time_frames(tracker.process, frames)
            lines.append(f'idtracker.ai test_A.avi 1160x938 ({len(frames)} frames): {1e3 * t:.2f} ms/frame = '
                         f'{1 / t:.0f} frames/s')
        except RuntimeError as err:
            lines.append(f'footage: unavailable ({err})')
    if args.graph_seconds > 0:
        lines += graph_lines(args.graph_seconds, args.graph_fps)
    print('\n'.join(lines))


# --- through the graph: a camera at full rate, today's path (camera node -> topic -> tracker node)
# against the tracker with the camera in its own process (source:=camera) -------------------------------
def rig_folder(n=24, size=(1280, 1080)):
    """A folder of BMP frames of the rendered rig (BMP: decoding is a copy, not a codec) and the
    background, cached in .cache/bench."""
    from fish_vision.background import save_background
    folder = CACHE / f'tracker_rig_{size[0]}x{size[1]}'
    if (folder / 'done').exists():
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    cal, view, bg, display = rig(size)
    rng = np.random.default_rng(3)
    for k in range(n):
        view.step_fish()
        img = view.render(display(tuple(rng.uniform(0.15, 0.85, 2)), k), tuple(rng.uniform(0.15, 0.85, 2)))[0]
        cv2.imwrite(str(folder / f'{k:03d}.bmp'), img)
    save_background(CACHE / f'{folder.name}_background.png', bg)
    (folder / 'done').write_text('')
    return folder


def group_cpu_s(pgid):
    """CPU seconds (user + system) of the live processes in process group ``pgid``."""
    total = 0
    for pid in os.listdir('/proc'):
        try:
            fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[2]) == pgid:
            total += int(fields[11]) + int(fields[12])
    return total / os.sysconf('SC_CLK_TCK')


def run_path(commands, seconds):
    """Start the ros2 run commands, receive school/centroid here: (centroids/s, latency ms list, CPU s
    per centroid of the graph's processes)."""
    import rclpy
    from geometry_msgs.msg import PointStamped
    procs = [subprocess.Popen(c, stdout=tempfile.TemporaryFile(), stderr=subprocess.STDOUT,
                              start_new_session=True) for c in commands]
    rclpy.init()
    node = rclpy.create_node('bench_tracker_graph')
    got = []
    node.create_subscription(PointStamped, '/school/centroid',
                             lambda m: got.append((time.time_ns(), m.header.stamp.sec * 10**9
                                                   + m.header.stamp.nanosec)), 100)
    try:
        deadline = time.monotonic() + 60
        while not got and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            rclpy.spin_once(node, timeout_sec=0.05)
        got.clear()
        cpu0 = sum(group_cpu_s(p.pid) for p in procs)
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            rclpy.spin_once(node, timeout_sec=0.05)
        cpu = sum(group_cpu_s(p.pid) for p in procs) - cpu0
        n = len(got)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        for p in procs:
            try:
                os.killpg(p.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
        for p in procs:
            p.wait(15)
    lat = [(recv - stamp) / 1e6 for recv, stamp in got]
    return n / seconds, lat, cpu / max(n, 1)


def graph_lines(seconds, fps):
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(150 + os.getpid() % 40))
    os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(ROOT / 'config' / 'dds' / 'fastdds_large_images.xml')
    folder = rig_folder()
    tracker = ['ros2', 'run', 'fish_tracker', 'tracker_node', '--ros-args',
               '-p', f'background_file:={CACHE / (folder.name + "_background.png")}']
    camera = ['ros2', 'run', 'fish_camera', 'camera_node', '--ros-args', '-p', f'source:={folder}',
              '-p', 'loop:=true', '-p', f'fps:={fps:g}']
    paths = {
        'today: camera node -> camera/image_raw -> tracker node': [camera, tracker],
        'tracker with the camera in its process (source:=camera)':
            [tracker + ['-p', 'source:=camera', '-p', f'camera_source:={folder}', '-p', 'camera_loop:=true',
                        '-p', f'camera_fps:={fps:g}']],
    }
    lines, base = [], None
    for what, commands in paths.items():
        rate, lat, cpu = run_path(commands, seconds)
        p50, p99 = (np.percentile(lat, 50), np.percentile(lat, 99)) if lat else (float('nan'),) * 2
        ratio = f'; ratio to today {rate / base:.2f}x' if base else ''
        base = base or rate
        lines.append(f'graph, 1280x1080 BMP folder asked {fps:g} fps, {what}: {rate:.1f} centroids/s '
                     f'(target >= 200), capture -> centroid latency p50 {p50:.1f} ms, p99 {p99:.1f} ms, '
                     f'{1e3 * cpu:.1f} ms CPU per centroid (all its processes){ratio}')
    return lines


if __name__ == '__main__':
    main()
