#!/usr/bin/env python3
"""Foxglove live costs the graph nothing it cannot afford: the same `sim` protocol run without and
with foxglove_node serving the graph to a connected client subscribed to every topic; compares the
missed step boundaries (protocol.json) and the steps per wall second.

  source env.sh && ROS_DOMAIN_ID=60 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST python bench/bench_foxglove.py
  python bench/bench_foxglove.py --steps-scale 0.25 --repeats 2

Each repeat runs `tools/protocol --config sim --steps-scale S --no-analysis` once alone (baseline)
and once with `ros2 run fish_foxglove foxglove_node` plus a Foxglove WebSocket client (subprotocol
foxglove.sdk.v1, `websockets`) that subscribes to each channel as it is advertised, in the same ROS
domain; the order alternates between repeats. Figures and the ratio (with / without) on the last lines.
"""

import argparse
import json
import os
import re
import subprocess
import tempfile
import threading
import time
from pathlib import Path

from helpers.foxglove_client import FoxgloveClient  # tests/helpers, through the bench/helpers link

ROOT = Path(__file__).resolve().parents[1]


class Watcher(threading.Thread):
    """A Foxglove client subscribed to every channel; counts messages per topic."""

    def __init__(self, url):
        super().__init__(daemon=True)
        self.url = url
        self.stop_flag = threading.Event()
        self.counts = {}
        self.error = None

    def run(self):
        try:
            client = FoxgloveClient(self.url)
            subscribed = set()
            while not self.stop_flag.is_set():
                for topic in list(client.by_topic):
                    if topic not in subscribed:
                        client.subscribe(topic)
                        subscribed.add(topic)
                client.poll(0.2)
                for t, v in client.messages.items():     # keep counts, not payloads
                    self.counts[t] = self.counts.get(t, 0) + len(v)
                    v.clear()
            client.close()
        except Exception as err:   # reported
            self.error = err


def protocol(out, args):
    cmd = [str(ROOT / 'tools' / 'protocol'), '--config', 'sim', '--out', str(out), '--steps-scale',
           str(args.steps_scale), '--no-analysis', '--no-progress', '--seed', str(args.seed)]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.monotonic() - t0
    if proc.returncode != 0:
        raise SystemExit(f'tools/protocol failed ({proc.returncode}):\n{proc.stdout[-2000:]}\n'
                         f'{proc.stderr[-2000:]}')
    meta = json.loads((Path(out) / 'protocol.json').read_text())
    steps = sum(p['steps'] for p in meta['phases'])
    phase_wall = sum(p['wall_s'] for p in meta['phases'])
    return {'missed': sum(p['missed_boundaries'] for p in meta['phases']), 'steps': steps,
            'steps_per_s': steps / phase_wall, 'wall_s': wall}


def with_foxglove(out, args):
    counts = {}
    foxglove = subprocess.Popen(['ros2', 'run', 'fish_foxglove', 'foxglove_node', '--ros-args',
                                 '-p', 'port:=0', '-p', 'use_sim_time:=true'],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True, start_new_session=True)
    try:
        url = None
        for line in foxglove.stdout:
            m = re.search(r'foxglove: serving (ws://[0-9.]+:\d+)', line)
            if m:
                url = m.group(1)
                break
        if url is None:
            raise SystemExit('foxglove_node did not start')
        threading.Thread(target=lambda: [None for _ in foxglove.stdout], daemon=True).start()
        watcher = Watcher(url)
        watcher.start()
        res = protocol(out, args)
        watcher.stop_flag.set()
        watcher.join(5)
        if watcher.error:
            raise SystemExit(f'client failed: {watcher.error}')
        counts = watcher.counts
    finally:
        os.killpg(foxglove.pid, 2)
        foxglove.wait(10)
    res['client_topics'] = len(counts)
    res['client_messages'] = sum(counts.values())
    return res


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--steps-scale', type=float, default=0.25)
    p.add_argument('--repeats', type=int, default=2)
    p.add_argument('--seed', type=int, default=0)
    args = p.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if not os.environ.get('ROS_DOMAIN_ID'):
        raise SystemExit('set ROS_DOMAIN_ID (the protocol and foxglove_node must share it)')
    base, fox = [], []
    with tempfile.TemporaryDirectory(prefix='bench_foxglove_') as tmp:
        for k in range(args.repeats):
            order = ('without', 'with') if k % 2 == 0 else ('with', 'without')
            for which in order:
                out = Path(tmp) / f'{which}_{k}'
                r = protocol(out, args) if which == 'without' else with_foxglove(out, args)
                (base if which == 'without' else fox).append(r)
                extra = (f', client got {r["client_messages"]} messages on {r["client_topics"]} topics'
                         if which == 'with' else '')
                print(f'repeat {k} {which:>7} foxglove: {r["steps"]} steps, {r["missed"]} missed boundaries, '
                      f'{r["steps_per_s"]:.1f} steps/wall s{extra}', flush=True)
    mb, mf = sum(r['missed'] for r in base), sum(r['missed'] for r in fox)
    sb = sum(r['steps_per_s'] for r in base) / len(base)
    sf = sum(r['steps_per_s'] for r in fox) / len(fox)
    print('---')
    print(f'missed step boundaries: {mb} without foxglove (baseline), {mf} with foxglove_node + a client '
          f'subscribed to every topic ({args.repeats} runs each, {base[0]["steps"]} steps per run)')
    print(f'steps per wall second: {sb:.1f} without, {sf:.1f} with: ratio {sf / sb:.3f}')


if __name__ == '__main__':
    main()
