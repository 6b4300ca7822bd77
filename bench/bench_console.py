"""The rig console's cost: does it disturb the loop, what CPU does it use, how late are its pixels.

  python bench/bench_console.py                       # all three parts (~25 min on 2 cores)
  python bench/bench_console.py --speedups 1 --repeats 3   # the loop at the rig's real time only
  python bench/bench_console.py --parts cpu,latency   # only the 10 fps preview parts (~1 min)

1. loop: a sim-image protocol (tools/protocol --config sim-image --speedup S, --plan steps: train, then
   learned, stay_at_edge and no_stimulus after rests), paced at each of --speedups (default 5, the
   sim-image default, where the loop itself fills both cores of the 2-core machine, and 1, the rig's
   real time, where there is CPU to spare; strict lockstep, --speedup max, cannot miss a boundary by
   design, so it is not measured here), alternately without and with the console + two headless
   Chromium clients (two browsers, each showing the Run tab: camera + display previews, state at
   10 Hz), --repeats times each (--loop-variants adds: console = no page, pages-nice = the browser at
   nice 10); missed step boundaries (protocol.json) and the agent's step latency (wall time from a
   /school/centroid's arrival to the arrival of the /agent/step taken on it, measured by a node of
   this script), p50/p99 over the pooled steps of all runs of a variant, and each run's p99 (the
   machine's own spread).
2. cpu: a publisher process sends 1280x1080 camera frames at 10 fps (wall-stamped); the console
   (own process) previews them to one Chromium page; console process CPU (utime + stime from /proc)
   over the window, and the same with no page open (baseline: subscription only, nothing encoded).
3. latency: in that page, topic -> pixel = wall time the frame was painted on the canvas minus its
   header stamp (the publisher stamps with the wall clock just before publishing); p50/p95; and the
   DDS part alone (stamp -> console receive) as the baseline.

The last lines print the figures and ratios (aims: loop 0 missed and p99 within 10 %, CPU < 15 % of
one core, p95 < 150 ms).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from helpers.ports import free_port  # tests/helpers, through the bench/helpers link

ROOT = Path(__file__).resolve().parents[1]
LARGE = str(ROOT / 'config' / 'dds' / 'fastdds_large_images.xml')
TOKEN = 'bench-console-token-0123456789'


def cpu_seconds(pid):
    with open(f'/proc/{pid}/stat') as fh:
        fields = fh.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def tree(pid):
    """pid and all its descendants (from /proc)."""
    kids = {}
    for d in os.listdir('/proc'):
        if d.isdigit():
            try:
                with open(f'/proc/{d}/stat') as fh:
                    ppid = int(fh.read().rsplit(')', 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            kids.setdefault(ppid, []).append(int(d))
    out, stack = [], [pid]
    while stack:
        p = stack.pop()
        out.append(p)
        stack += kids.get(p, [])
    return out


def tree_cpu(pids):
    total = 0.0
    for p in pids:
        try:
            total += cpu_seconds(p)
        except (OSError, ValueError, IndexError):
            pass
    return total


def start(cmd, env, log):
    env = {**env, 'FISHRIG_CONSOLE_TOKEN': TOKEN}     # as tools/graph gives it: never a parameter
    return subprocess.Popen(
        cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env, start_new_session=True
    )


def stop(proc, timeout=15):
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)


def wait_for(path, text, timeout=60):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors='replace'):
            return True
        time.sleep(0.2)
    raise RuntimeError(
        f'{path}: {text!r} not seen within {timeout} s:\n{path.read_text(errors="replace")[-2000:]}'
    )


def console_cmd(port, extra=()):
    return [
        'ros2',
        'run',
        'fish_console',
        'console_node',
        '--ros-args',
        '-p',
        f'port:={port}',
        *extra,
    ]


# --- 1. loop -----------------------------------------------------------------------------------------
class LatencyProbe:
    """centroid arrival -> step arrival (same stamp), in this process (rclpy, own thread)."""

    def __init__(self):
        import rclpy
        from geometry_msgs.msg import PointStamped
        from rclpy.executors import SingleThreadedExecutor

        from fish_console.health import StepHealth
        from fish_msgs.msg import AgentStep

        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node('bench_console_probe', context=self.ctx)
        self.h = StepHealth()
        from fish_core.timing import stamp_to_seconds

        self.node.create_subscription(
            PointStamped, '/school/centroid',
            lambda m: self.h.on_centroid(stamp_to_seconds(m.header.stamp), time.monotonic()), 50
        )
        self.lat = []
        self.node.create_subscription(AgentStep, '/agent/step', self._on_step, 50)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _on_step(self, m):
        from fish_core.timing import stamp_to_seconds

        v = self.h.on_step(stamp_to_seconds(m.header.stamp), time.monotonic())
        if v is not None:
            self.lat.append(v)

    def _spin(self):
        while self.ctx.ok():
            try:
                self.ex.spin_once(timeout_sec=0.1)
            except Exception:  # shutting down
                return

    def close(self):
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.ctx)
        self.thread.join(2)


def protocol_run(out, domain, plan, speedup, with_console, tmp, pages_n=2, nice_browser=False):
    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    console, pages, pw_cm, ctx_cms = None, [], None, []
    probe = LatencyProbe()
    log_path = tmp / f'console-{speedup:g}-{with_console}-{pages_n}-{nice_browser}.log'
    log = open(log_path, 'w')
    try:
        if with_console:
            port = free_port()
            console = start(
                console_cmd(port, ['-p', 'use_sim_time:=true']),
                {**env, 'FASTRTPS_DEFAULT_PROFILES_FILE': LARGE},
                log,
            )
            wait_for(log_path, 'console: open')
            from helpers.browser import CHROMIUM, context, niced_chromium, playwright

            pw_cm = playwright()
            pw = pw_cm.__enter__()
            exe = niced_chromium(str(tmp)) if nice_browser else CHROMIUM
            for _ in range(pages_n):  # two clients = two browsers, each page in front in its own
                ctx_cm = context(pw, executable=exe)
                ctx_cms.append(ctx_cm)
                page = ctx_cm.__enter__().new_page()
                page.goto(f'http://127.0.0.1:{port}/')
                pages.append(page)
        console_pids = tree(console.pid) if console is not None else []
        browser_pids = [p for p in tree(os.getpid()) if p != os.getpid() and p not in console_pids]
        cpu0, t0 = (tree_cpu(console_pids), tree_cpu(browser_pids)), time.monotonic()
        proto = subprocess.run(
            [
                str(ROOT / 'tools' / 'protocol'),
                '--config',
                'sim-image',
                '--out',
                str(out),
                '--speedup',
                f'{speedup:g}',
                '--train-steps',
                str(plan[0]),
                '--eval-steps',
                str(plan[1]),
                '--rest-steps',
                str(plan[2]),
                '--no-warm-start',
                '--domain-id',
                str(domain),
                '--no-analysis',
                '--no-progress',
            ],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        if proto.returncode != 0:
            raise RuntimeError(f'tools/protocol failed ({proto.returncode}):\n{proto.stdout[-3000:]}')
        dt = time.monotonic() - t0
        cpu = ((tree_cpu(console_pids) - cpu0[0]) / dt, (tree_cpu(browser_pids) - cpu0[1]) / dt)
        painted = [p.evaluate('window.fishrigStats.painted') for p in pages]
        info = json.loads((out / 'protocol.json').read_text())
        phases = info.get('phases', {})
        phase_list = phases.values() if isinstance(phases, dict) else phases
        missed = sum(int(ph.get('missed_boundaries', 0)) for ph in phase_list)
        lat = np.array(probe.lat) * 1e3
        return {
            'wall': dt,
            'load': os.getloadavg()[0],
            'missed': missed,
            'p50': float(np.percentile(lat, 50)),
            'p99': float(np.percentile(lat, 99)),
            'n': int(lat.size),
            'painted': painted,
            'lat': lat,
            'cpu_console': cpu[0],
            'cpu_browsers': cpu[1],
        }
    finally:
        if pw_cm is not None:
            for cm in ctx_cms:
                cm.__exit__(None, None, None)
            pw_cm.__exit__(None, None, None)
        if console is not None:
            stop(console)
        probe.close()
        log.close()


# --- 2 + 3. preview cpu and latency ---------------------------------------------------------------------
def publisher_main(fps, seconds):
    """A 1280x1080 camera at ``fps`` (wall-stamped frames of the simulated rig's view)."""
    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    from fish_core.calibration import Calibration
    from fish_core.image import fill_image
    from fish_vision.camera_view import CameraView, synthetic_display_frame

    cal = Calibration.for_sizes((1280, 1080))
    view = CameraView(cal, seed=0)
    frames = []
    for k in range(20):
        x = 0.2 + 0.6 * k / 19
        img, _ = view.render(
            synthetic_display_frame(cal.display_size, (x, 0.5), cal, seed=k), (x - 0.05, 0.55)
        )
        frames.append(fill_image(Image(), img))
    rclpy.init()
    node = rclpy.create_node('bench_camera')
    pub = node.create_publisher(Image, 'camera/image_raw', qos_profile_sensor_data)
    print('publisher ready', flush=True)
    t0 = time.monotonic()
    k = 0
    try:
        while time.monotonic() - t0 < seconds:
            msg = frames[k % len(frames)]
            now = time.time()
            msg.header.stamp.sec, msg.header.stamp.nanosec = int(now), int((now % 1) * 1e9)
            pub.publish(msg)
            k += 1
            time.sleep(max(0.0, t0 + k / fps - time.monotonic()))
    except KeyboardInterrupt:
        pass
    node.destroy_node()
    rclpy.try_shutdown()


def preview_run(tmp, domain, seconds, fps):
    env = {
        **os.environ,
        'ROS_DOMAIN_ID': str(domain),
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
        'FASTRTPS_DEFAULT_PROFILES_FILE': LARGE,
    }
    os.environ.update(ROS_DOMAIN_ID=str(domain))
    port = free_port()
    clog, plog = tmp / 'console-preview.log', tmp / 'publisher.log'
    with open(clog, 'w') as cl, open(plog, 'w') as pl:
        console = start(console_cmd(port, ['-p', f'preview_fps:={max(fps, 12.0)}']), env, cl)
        pub = start([sys.executable, __file__, '--publisher', str(fps), str(3 * seconds + 60)], env, pl)
        try:
            wait_for(clog, 'console: open')
            wait_for(plog, 'publisher ready')
            time.sleep(4.0)  # discovery, first frames
            c0, t0 = cpu_seconds(console.pid), time.monotonic()
            time.sleep(seconds)
            idle = (cpu_seconds(console.pid) - c0) / (time.monotonic() - t0)
            from helpers.browser import context, playwright

            with playwright() as pw, context(pw) as ctx:
                page = ctx.new_page()
                page.goto(f'http://127.0.0.1:{port}/')
                page.uncheck('#disp-frames')  # the camera preview only
                page.wait_for_function('window.fishrigStats.painted.camera > 10', timeout=60000)
                page.evaluate('window.fishrigStats.frames.camera.length = 0')
                c0, t0 = cpu_seconds(console.pid), time.monotonic()
                p0 = page.evaluate('window.fishrigStats.painted.camera')
                time.sleep(seconds)
                busy = (cpu_seconds(console.pid) - c0) / (time.monotonic() - t0)
                painted = (page.evaluate('window.fishrigStats.painted.camera') - p0) / seconds
                frames = page.evaluate('window.fishrigStats.frames.camera')
        finally:
            stop(pub)
            stop(console)
    total = np.array([f['fromStamp'] for f in frames]) * 1e3
    dds = np.array([f['recv'] - f['stamp'] for f in frames]) * 1e3
    return {
        'idle': idle,
        'busy': busy,
        'painted_fps': painted,
        'n': len(frames),
        'p50': float(np.percentile(total, 50)),
        'p95': float(np.percentile(total, 95)),
        'dds_p50': float(np.percentile(dds, 50)),
        'dds_p95': float(np.percentile(dds, 95)),
    }


NAMES = {'console': 'the console, no page', 'pages': 'the console + 2 pages',
         'pages-nice': 'the console + 2 pages (browser at nice 10)', 'without': 'no console'}


def loop_part(args, tmp, plan, speedup):
    """The sim-image protocol paced at ``speedup``x, alternately without and with the console (runs
    alternate, so a drifting load on the machine falls on both sides); p99 over the pooled steps of
    each side, and each run's own p99 for the spread. Returns the summary lines."""
    variants = ['without'] + args.loop_variants.split(',')
    runs = {v: [] for v in variants}
    for rep in range(args.repeats):
        for v in variants:
            r = protocol_run(tmp / f'{speedup:g}-{v}-{rep}', args.domain, plan, speedup, v != 'without',
                             tmp, 0 if v == 'console' else 2, nice_browser=v.endswith('nice'))
            print(f'{speedup:g}x run {rep + 1}/{args.repeats} {v}: missed {r["missed"]}, '
                  f'p50 {r["p50"]:.1f} ms, p99 {r["p99"]:.1f} ms, {r["n"]} steps in {r["wall"]:.0f} s, '
                  f'painted {r["painted"]}, CPU of the console {100 * r["cpu_console"]:.0f} % and the '
                  f'browsers {100 * r["cpu_browsers"]:.0f} %, load {r["load"]:.1f}', flush=True)
            runs[v].append(r)

    def pooled(v):
        lat = np.concatenate([r['lat'] for r in runs[v]])
        return (sum(r['missed'] for r in runs[v]), float(np.percentile(lat, 50)),
                float(np.percentile(lat, 99)), lat.size, [round(r['p99'], 1) for r in runs[v]])

    base = pooled('without')
    load = np.mean([r['load'] for v in variants for r in runs[v]])
    steps = plan[0] + 3 * (plan[1] + plan[2])
    out = [f'loop at --speedup {speedup:g} (paced: {speedup:g} sim s per wall s; strict lockstep, --speedup '
           f'max, cannot miss a boundary by design): sim-image protocol of {steps} '
           f'steps x {args.repeats} runs each, alternating; agent step latency = centroid arrival -> step '
           f'arrival; load average {load:.1f} on {os.cpu_count()} cores']
    for v in variants:
        m, p50, p99, n, per = pooled(v)
        ratio = '' if v == 'without' else f'; p99 ratio to no console {p99 / base[2]:.2f} (aim <= 1.10)'
        cpu = ''
        if v != 'without':
            cc = np.mean([r['cpu_console'] for r in runs[v]])
            cb = np.mean([r['cpu_browsers'] for r in runs[v]])
            cpu = f'; CPU: console {100 * cc:.0f} %, browsers {100 * cb:.0f} % of one core'
        out.append(f'  {NAMES[v]}: missed boundaries {m} (aim 0); latency p50 {p50:.1f} ms, '
                   f'p99 {p99:.1f} ms over {n} steps (per run p99 {per}){ratio}{cpu}')
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--parts', default='loop,cpu,latency', help='comma list of loop, cpu, latency')
    ap.add_argument('--speedups', default='5,1',
                    help='paced speed-ups of the loop part (sim s per wall s; the sim-image default is 5, '
                         'the rig runs at 1)')
    ap.add_argument('--plan', default='60,30,5',
                    help='train, eval and rest steps of the loop part\'s protocol (train, then learned, '
                         'stay_at_edge, no_stimulus, each after a rest)')
    ap.add_argument('--repeats', type=int, default=3, help='runs of each loop variant (alternating)')
    ap.add_argument(
        '--loop-variants',
        default='pages',
        help='runs with the console: console (no page), pages (2 pages), pages-nice (2 pages, '
        'browser at nice 10); each compared with one run without the console',
    )
    ap.add_argument('--seconds', type=float, default=20.0, help='measuring window of the cpu/latency parts')
    ap.add_argument('--fps', type=float, default=10.0, help='camera rate of the cpu/latency parts')
    ap.add_argument(
        '--domain',
        type=int,
        default=int(os.environ.get('FISHRIG_TEST_DOMAIN_BASE', 40)),
        help='ROS_DOMAIN_ID to run in',
    )
    ap.add_argument('--publisher', nargs=2, type=float, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.publisher:
        return publisher_main(*args.publisher)
    parts = set(args.parts.split(','))
    tmp = Path(tempfile.mkdtemp(prefix='bench-console-'))
    lines = []
    try:
        if 'loop' in parts:
            plan = tuple(int(v) for v in args.plan.split(','))
            for speedup in [float(v) for v in args.speedups.split(',')]:
                lines += loop_part(args, tmp, plan, speedup)
        if parts & {'cpu', 'latency'}:
            r = preview_run(tmp, args.domain, args.seconds, args.fps)
            if 'cpu' in parts:
                lines.append(
                    f'console CPU at a {args.fps:g} fps 1280x1080 camera preview (one page, '
                    f'{r["painted_fps"]:.1f} frames/s painted): {100 * r["busy"]:.1f} % of one core; '
                    f'no page open {100 * r["idle"]:.1f} %; ratio {r["busy"] / max(r["idle"], 1e-6):.2f} '
                    '(aim < 15 %)'
                )
            if 'latency' in parts:
                lines.append(
                    f'topic -> pixel in Chromium ({r["n"]} frames): p50 {r["p50"]:.1f} ms, p95 '
                    f'{r["p95"]:.1f} ms (aim < 150); DDS alone (stamp -> console) p50 {r["dds_p50"]:.1f}, '
                    f'p95 {r["dds_p95"]:.1f} ms; ratio p95 / DDS p95 {r["p95"] / max(r["dds_p95"], 1e-6):.1f}'
                )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print('\n'.join(lines))
    return 0


if __name__ == '__main__':
    sys.exit(main())
