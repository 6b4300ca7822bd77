#!/usr/bin/env python3
"""Recorder's sustained rate: a separate publisher process sends small messages at 1,000/s for ~10 s.

  source env.sh && python bench/bench_record.py [--rate 1000] [--seconds 10] [--storage mcap]

Runs tools/record (topics: /bench only) and tests/helpers/testpub.py (std_msgs/Int32, reliable,
depth 1000) in an isolated ROS domain; counts published vs recorded and checks every sequence number
arrived once. Baseline in the same run: the rate the publisher actually achieved. Target: loss 0.
Figures on the last lines.
"""

import argparse
import os
import random
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

from helpers import testpub  # tests/helpers, through the bench/helpers link

from fishrig_tools import bagio

ROOT = Path(__file__).resolve().parents[1]


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--rate', type=float, default=1000.0)
    p.add_argument('--seconds', type=float, default=10.0)
    p.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    args = p.parse_args()
    count = int(args.rate * args.seconds)
    env = {**os.environ, 'ROS_DOMAIN_ID': str(random.SystemRandom().randrange(101, 200)),
           'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'PYTHONUNBUFFERED': '1'}
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / 'bench'
        rec = subprocess.Popen([str(ROOT / 'tools' / 'record'), '--out', str(bag), '--topics', '/bench',
                                '--storage', args.storage, '--status-period', '0',
                                '--discovery-period', '0.5'],
                               env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        cpu0 = os.times()
        pub = subprocess.run([*testpub.COMMAND,
                              '--topic', '/bench', '--type', 'int32', '--count', str(count),
                              '--rate', str(args.rate), '--wait-subscribers', '1', '--linger', '2'],
                             env=env, capture_output=True, text=True, timeout=args.seconds * 5 + 60)
        line = next((ln for ln in pub.stdout.splitlines() if ln.startswith('published')), '')
        published = int(line.split()[1]) if line else 0
        pub_elapsed = float(line.split()[3]) if line else float('nan')
        rec.send_signal(signal.SIGINT)
        out, _ = rec.communicate(timeout=60)
        cpu1 = os.times()
        got = bagio.read_bag(bag, topics=['/bench'])
        store = got.store
        seq = [store.deserialize_cdr(raw, 'std_msgs/msg/Int32').data
               for _, raw in got.messages.get('/bench', [])]
    recorded = len(seq)
    unique = len(set(seq))
    print(out.strip().splitlines()[-3] if out.strip() else 'recorder printed nothing')
    rate = published / pub_elapsed if pub_elapsed else float('nan')
    child_cpu = (cpu1.children_user + cpu1.children_system) - (cpu0.children_user + cpu0.children_system)
    print(f'publisher_rate_msgs_per_s {rate:.0f}  '
          f'(baseline: what the publisher achieved; asked {args.rate:g})')
    print(f'published {published}  recorded {recorded}  unique {unique}  in_order {seq == sorted(seq)}')
    print(f'child_cpu_s {child_cpu:.1f}  (recorder + publisher, {args.seconds:g} s run)')
    print(f'loss {published - unique}  '
          f'ratio_recorded_to_published {unique / published if published else 0:.4f}')
    return 0 if published and unique == published else 1


if __name__ == '__main__':
    sys.exit(main())
