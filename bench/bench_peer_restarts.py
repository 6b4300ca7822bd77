"""Memory of a long-lived process while its peers are SIGKILLed and respawned: how much per restart,
and does it level off? (issue 23: fish_sim's RSS stepped up after each kill of another process)

Two forms:

- ``graph`` (default): the `sim` graph in strict lockstep with its recorder and supervision (as
  tools/soak runs it); after --warmup sim s it SIGKILLs record, q_agent and virtual_fish_display in
  turn, --kills times in all, each time waiting until supervision restarted the victim and the loop
  stepped twice past the kill, then --settle wall s; then it samples every process's RSS and fish_sim's
  Python heap (tracemalloc's traced total, fish_node.heapwatch, unless --no-tracemalloc). After the
  last kill it waits --linger wall s (past Fast DDS's 20 s participant lease) and samples again.
- ``plain``: no fishrig code at all. A long-lived plain rclpy node (a subscriber and a publisher) and
  a plain rclpy peer that is SIGKILLed and restarted --kills times (each time until the long-lived one
  hears the new peer). The long-lived one reports its RSS, its tracemalloc total, and once more after
  glibc's malloc_trim(0) at the end: memory returned by the trim was free heap (fragmentation),
  memory kept was live (retention).

--env NAME=VALUE goes to every process started (MALLOC_ARENA_MAX=2, FISHRIG_EXECUTOR=single,
FASTRTPS_DEFAULT_PROFILES_FILE=...).

    source env.sh && python bench/bench_peer_restarts.py [--form graph|plain] [--kills 60] \
        [--out runs/bench_peer_restarts]

Last lines: the long-lived process's KiB per peer restart over the first and the second half of the
kills (a level-off shows as a much smaller second half), the Python heap's share, and the verdict:
BOUNDED when the second half's slope is under a quarter of the first's (or under 2 KiB), else
LINEAR. Figures and findings: docs/performance.md.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from fishrig_tools import graph
from fishrig_tools.soak import SoakNode, _rss_kib, _signal

VICTIMS = ('record', 'q_agent', 'virtual_fish_display')
LONG_LIVED = 'fish_sim'


def build_parser():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--form', choices=('graph', 'plain'), default='graph')
    p.add_argument('--kills', type=int, default=60, help='peer restarts in all (default 60)')
    p.add_argument('--victims', default=','.join(VICTIMS), help='graph form: who is killed, in turn')
    p.add_argument('--warmup', type=float, default=300.0, help='graph form: sim s before the first kill')
    p.add_argument('--settle', type=float, default=3.0, help='wall s after each recovery before sampling')
    p.add_argument('--linger', type=float, default=30.0, help='wall s after the last kill, then sample')
    p.add_argument('--env', action='append', default=[], metavar='NAME=VALUE',
                   help='environment for every process started (repeatable)')
    p.add_argument('--no-tracemalloc', action='store_true', help='graph form: RSS only')
    p.add_argument('--restart-long-lived', action='store_true',
                   help='graph form: kill fish_sim once after the warm-up, so that the long-lived one is a '
                        'respawned process (UDP only, its respawn_env) as in the soak')
    p.add_argument('--out', default='runs/bench_peer_restarts', help='output folder (must not exist)')
    return p


def parse_env(items):
    env = {}
    for item in items:
        name, sep, value = item.partition('=')
        if not sep or not name:
            raise SystemExit(f'bench_peer_restarts: bad --env {item!r}: give NAME=VALUE')
        env[name] = value
    return env


def traced_kib(heap_dir: Path, name: str):
    """The newest heapwatch figure of ``name``'s traced Python heap (KiB), None without one."""
    files = sorted(heap_dir.glob(f'{name}.*.txt'), key=lambda f: f.stat().st_mtime)
    if not files:
        return None
    head = files[-1].read_text().splitlines()[:1]
    if not head or 'traced now' not in head[0]:
        return None
    return float(head[0].rsplit('traced now', 1)[1].split()[0]) * 1e6 / 1024.0


def wait_recovered(handle, soak, victim, starts_before, timeout=120.0):
    """Until supervision restarted ``victim`` and the loop stepped twice past the kill; wall s taken."""
    t0, mark = time.monotonic(), soak.newest_step
    while time.monotonic() - t0 < timeout:
        soak.spin(0.2)
        p = handle.processes[victim]
        if p.starts > starts_before and p.alive and soak.newest_step >= mark + 2.0:
            return time.monotonic() - t0
    raise SystemExit(f'bench_peer_restarts: the loop did not move on {timeout:g} s after killing {victim}')


def sample_graph(handle, soak, heap_dir, kills_done):
    row = {'kills': kills_done, 'sim_s': soak.sim_time,
           'rss_kib': {n: _rss_kib(p.pid) for n, p in handle.processes.items()}}
    if heap_dir is not None:
        row['traced_kib'] = traced_kib(heap_dir, LONG_LIVED)
    return row


def run_graph(args, out: Path, env: dict):
    """The graph form: rows of {'kills', 'sim_s', 'rss_kib': {process: KiB}, 'traced_kib'}."""
    victims = [v for v in args.victims.split(',') if v]
    unknown = set(victims) - set(VICTIMS)
    if unknown:
        raise SystemExit(f'bench_peer_restarts: bad --victims: {", ".join(sorted(unknown))} '
                         f'(one of {", ".join(VICTIMS)})')
    heap_dir = None
    if not args.no_tracemalloc:
        heap_dir = out / 'heap'
        heap_dir.mkdir(parents=True)
        env = {**env, 'FISHRIG_TRACEMALLOC_DIR': str(heap_dir), 'FISHRIG_TRACEMALLOC_WARMUP': '5',
               'FISHRIG_TRACEMALLOC_EVERY': '2'}
    overrides = {'fish_sim.seed': 1, 'q_agent.seed': 1, 'q_agent.mode': 'train',
                 'q_agent.train_steps': 10 ** 6, 'q_agent.log_every': 0}
    log = open(out / 'graph.log', 'w', buffering=1)
    handle = graph.start_graph('sim', overrides=overrides, record_dir=out / 'bag', state_dir=out / 'state',
                               env=env, log=lambda line: log.write(line + '\n'),
                               supervision_overrides={'max_restarts': args.kills + 5})
    soak, rows = SoakNode(), []
    try:
        while soak.sim_time < args.warmup:
            soak.spin(0.5)
        if args.restart_long_lived:
            before = handle.processes[LONG_LIVED].starts
            _signal(handle.processes[LONG_LIVED], signal.SIGKILL)
            wait_recovered(handle, soak, LONG_LIVED, before)
        # the first figure once a (respawned) fish_sim's own start-up is over: sampled 11 s after
        # its start, the first kill (of the recorder) came with +6 MB, which may be the sim's own
        # start-up still; the heap's first figure needs 7 s (warm-up 5 s, every 2 s)
        soak.spin(30.0)
        rows.append(sample_graph(handle, soak, heap_dir, 0))
        for k in range(args.kills):
            victim = victims[k % len(victims)]
            proc = handle.processes[victim]
            before = proc.starts
            _signal(proc, signal.SIGKILL)
            took = wait_recovered(handle, soak, victim, before)
            soak.spin(args.settle)
            rows.append(sample_graph(handle, soak, heap_dir, k + 1))
            print(f'bench_peer_restarts: kill {k + 1}/{args.kills} {victim}: moved on in {took:.1f} s; '
                  f'{LONG_LIVED} {rows[-1]["rss_kib"][LONG_LIVED]} KiB', flush=True)
        soak.spin(args.linger)
        rows.append({**sample_graph(handle, soak, heap_dir, args.kills), 'linger': True})
    finally:
        soak.close()
        handle.stop()
        log.close()
    return rows


PLAIN_LONG = r'''
import ctypes, os, sys, threading, tracemalloc
tracemalloc.start(1)
from fish_node import dds
dds.apply_policy()
import rclpy
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node('bench_long_lived')
heard = [0]
node.create_subscription(String, 'bench/ping', lambda m: heard.__setitem__(0, heard[0] + 1), 10)
pub = node.create_publisher(String, 'bench/pong', 10)
node.create_timer(0.1, lambda: pub.publish(String(data='pong')))
def rss():
    for line in open('/proc/self/status'):
        if line.startswith('VmRSS:'):
            return int(line.split()[1])
def commands():
    for line in sys.stdin:
        if line.strip() == 'trim':
            ctypes.CDLL('libc.so.6').malloc_trim(0)
        print(f'stat {heard[0]} {rss()} {tracemalloc.get_traced_memory()[0] / 1024:.1f}', flush=True)
threading.Thread(target=commands, daemon=True).start()
ex = SingleThreadedExecutor()
ex.add_node(node)
ex.spin()
'''

PLAIN_PEER = r'''
from fish_node import dds
dds.apply_policy()
import rclpy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node('bench_peer')
pub = node.create_publisher(String, 'bench/ping', 10)
node.create_subscription(String, 'bench/pong', lambda m: None, 10)
node.create_timer(0.1, lambda: pub.publish(String(data='ping')))
rclpy.spin(node)
'''


def ask(long_lived, command=''):
    long_lived.stdin.write(command + '\n')
    long_lived.stdin.flush()
    _, heard, rss, traced = long_lived.stdout.readline().split()
    return int(heard), int(rss), float(traced)


def wait_heard(long_lived, heard_before, timeout=60.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        time.sleep(0.3)
        heard, rss, traced = ask(long_lived)
        if heard > heard_before + 3:
            return heard, rss, traced
    raise SystemExit('bench_peer_restarts: the long-lived node did not hear the restarted peer')


def run_plain(args, out: Path, env: dict):
    """The plain form: rows of {'kills', 'rss_kib': {'long_lived': KiB}, 'traced_kib'}."""
    full_env = {**os.environ, **env}
    py = [sys.executable, '-c']
    long_lived = subprocess.Popen(py + [PLAIN_LONG], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                  text=True, env=full_env)
    peer, rows = None, []
    try:
        for k in range(args.kills + 1):
            heard = ask(long_lived)[0]
            peer = subprocess.Popen(py + [PLAIN_PEER], env=full_env, start_new_session=True)
            heard, rss, traced = wait_heard(long_lived, heard)
            time.sleep(args.settle)
            heard, rss, traced = ask(long_lived)
            rows.append({'kills': k, 'rss_kib': {'long_lived': rss}, 'traced_kib': traced})
            if k < args.kills:
                os.killpg(peer.pid, signal.SIGKILL)
                peer.wait()
            if k % 10 == 0:
                print(f'bench_peer_restarts: peer start {k}: long-lived {rss} KiB, heap {traced:.0f} KiB',
                      flush=True)
        time.sleep(args.linger)
        _, rss, traced = ask(long_lived)
        rows.append({'kills': args.kills, 'rss_kib': {'long_lived': rss}, 'traced_kib': traced,
                     'linger': True})
        _, rss, traced = ask(long_lived, 'trim')
        rows.append({'kills': args.kills, 'rss_kib': {'long_lived': rss}, 'traced_kib': traced,
                     'trimmed': True})
    finally:
        for p in (peer, long_lived):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    return rows


def per_restart(rows, key):
    """KiB per peer restart (least-squares) over the first and the second half of the kills."""
    pts = [(r['kills'], r[key]) for r in rows if not r.get('linger') and not r.get('trimmed')
           and r.get(key) is not None]
    half = len(pts) // 2

    def slope(part):
        if len(part) < 3:
            return float('nan')
        x, y = np.array([p[0] for p in part], float), np.array([p[1] for p in part], float)
        return float(np.polyfit(x, y, 1)[0])
    return slope(pts[:half + 1]), slope(pts[half:]), slope(pts)


def summary(args, rows):
    """The last lines: per long-lived figure its start, end, per-restart slopes; then the verdict."""
    name = LONG_LIVED if args.form == 'graph' else 'long_lived'
    for r in rows:
        r['long_kib'] = r['rss_kib'].get(name)
    series = [('RSS', 'long_kib'), ('Python heap (tracemalloc)', 'traced_kib')]
    lines = [f'bench_peer_restarts: form {args.form}, {args.kills} peer restarts'
             + (f', env {" ".join(args.env)}' if args.env else '')]
    figures = {}
    for label, key in series:
        first, second, whole = per_restart(rows, key)
        figures[key] = {'first_half': first, 'second_half': second, 'whole': whole}
        vals = [r.get(key) for r in rows if r.get(key) is not None]
        if not vals:
            continue
        lines.append(f'  {name} {label}: {vals[0]:.0f} -> {vals[-1]:.0f} KiB; {whole:+.1f} KiB per peer '
                     f'restart (first half {first:+.1f}, second half {second:+.1f})')
    for r in rows:
        if r.get('linger') or r.get('trimmed'):
            what = 'after malloc_trim(0)' if r.get('trimmed') else f'{args.linger:g} s after the last kill'
            lines.append(f'  {name} {what}: RSS {r["long_kib"]} KiB, heap {r.get("traced_kib") or 0:.0f} KiB')
    rss = figures['long_kib']
    bounded = rss['second_half'] < max(0.25 * rss['first_half'], 2.0)
    lines.append(f'bench_peer_restarts: {"BOUNDED" if bounded else "LINEAR"}: {name} grew '
                 f'{rss["first_half"]:+.1f} then {rss["second_half"]:+.1f} KiB per peer restart')
    return lines, figures, bounded


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    env = parse_env(args.env)
    out = Path(args.out)
    if out.exists():
        print(f'bench_peer_restarts: {out} exists; give another --out', file=sys.stderr)
        return 2
    if args.kills < 4:
        print('bench_peer_restarts: bad --kills: at least 4', file=sys.stderr)
        return 2
    out.mkdir(parents=True)
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randrange(101, 200)))
    rows = run_graph(args, out, env) if args.form == 'graph' else run_plain(args, out, env)
    lines, figures, bounded = summary(args, rows)
    (out / 'peer_restarts.json').write_text(json.dumps({'args': vars(args), 'rows': rows,
                                                        'per_restart_kib': figures,
                                                        'bounded': bounded}, indent=1))
    print('\n'.join(lines))
    return 0


if __name__ == '__main__':
    sys.exit(main())
