#!/usr/bin/env python3
"""Analysis time for one hour of a 10 Hz graph (all topics but images), bag generated with rosbags.

  source env.sh && python bench/bench_analyze.py [--minutes 60]

Topics: /school/centroid 10 Hz, /virtual/centroid 20 Hz, /agent/step + /agent/action + /agent/reward
1 Hz (3,600 steps), /clock 10 Hz. Times (a) reading every message of the bag with rosbags (baseline),
(b) tools/analyze on it (agent-step source, all figures PNG+SVG), (c) tools/analyze on the same bag
without /agent/step (centroid resampling source). Target: (b) < 10 s. Figures on the last lines.
"""

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fishrig_tools import analyze, bagio, synthbag


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--minutes', type=float, default=60.0)
    args = p.parse_args()
    n = int(args.minutes * 60)
    rng = np.random.default_rng(0)
    d = synthbag.alternating_direction(n, 60)
    x = np.clip(np.where(d > 0, 0.55, 0.40) + np.cumsum(rng.normal(0, 0.01, n)) * 0.1
                + rng.normal(0, 0.08, n), 0, 1)
    store = bagio.project_typestore()
    Clock, Time = store.types['rosgraph_msgs/msg/Clock'], store.types['builtin_interfaces/msg/Time']
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()

        def with_clock(msgs, drop_steps=False):
            last = None
            for topic, msgtype, stamp, msg in msgs:
                if drop_steps and topic == '/agent/step':
                    continue
                if topic == '/school/centroid':
                    if last is None or stamp - last >= 10**8:
                        last = stamp
                        yield '/clock', 'rosgraph_msgs/msg/Clock', stamp, Clock(clock=Time(sec=stamp // 10**9,
                                                                                      nanosec=stamp % 10**9))
                yield topic, msgtype, stamp, msg

        kw = dict(mode='learned', centroid_hz=10, virtual_hz=20, x_virtual=np.clip(x + 0.1 * d, 0, 1))
        full = bagio.write_synthetic_bag(tmp / 'learned', with_clock(synthbag.graph_messages(x, d, **kw)))
        bagio.write_synthetic_bag(tmp / 'centroid_only',
                                  with_clock(synthbag.graph_messages(x, d, **kw), drop_steps=True))
        gen = time.perf_counter() - t0
        info = bagio.read_bag(full, topics=[])
        size = sum(f.stat().st_size for f in full.iterdir()) / 1e6
        print(f'generated {args.minutes:g} min bag: {info.message_count} messages, {size:.1f} MB '
              f'in {gen:.1f} s')

        t0 = time.perf_counter()
        every = bagio.read_bag(full)
        read = time.perf_counter() - t0
        assert sum(len(v) for v in every.messages.values()) == info.message_count

        t0 = time.perf_counter()
        res = analyze.analyze_paths([full], tmp / 'out')
        t_steps = time.perf_counter() - t0
        assert res['conditions']['learned']['n_left'] + res['conditions']['learned']['n_right'] == n

        t0 = time.perf_counter()
        res2 = analyze.analyze_paths([tmp / 'centroid_only'], tmp / 'out2', direction='switch:60:right')
        t_cen = time.perf_counter() - t0
        assert res2['conditions']['centroid_only']['n_steps'] >= n - 1

    print(f'baseline_read_all_messages_s {read:.2f}')
    print(f'analysis_agent_step_source_s {t_steps:.2f}  (target < 10 s; {t_steps / 10:.2f} of target)')
    print(f'analysis_centroid_source_s {t_cen:.2f}  ({t_cen / 10:.2f} of target)')
    print(f'ratio_analysis_to_read {t_steps / read:.2f}')
    return 0 if t_steps < 10 else 1


if __name__ == '__main__':
    sys.exit(main())
