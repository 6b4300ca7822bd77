#!/usr/bin/env python3
"""A test publisher process: N messages with known, index-derived contents, paced at a rate.

  python tests/helpers/testpub.py --topic /agent/step --type agentstep --count 200 --rate 100 \
      --wait-subscribers 1

Prints 'ready' once up, 'publishing' when it starts, 'published N' at the end. expected_agent_step(i)
gives the fields of message i (used by the tests to check every recorded message field by field,
with ``plain`` and ``same``); ``COMMAND`` runs this file as a process.
"""

import argparse
import math
import sys
import time
from pathlib import Path

MODES = ('train', 'learned', 'stay_at_edge', 'no_stimulus')
#: the command that starts this publisher (the caller appends its options)
COMMAND = [sys.executable, str(Path(__file__).resolve())]


def expected_agent_step(i):
    """Field values of AgentStep number i (all exactly representable in their types)."""
    return {
        'header': {'stamp': {'sec': 1000 + i, 'nanosec': (i * 7919) % 1_000_000_000},
                   'frame_id': f'viewport{i % 3}'},
        'step': i, 'episode_step': i % 7, 'mode': MODES[i % 4], 'direction': 1 if i % 2 else -1,
        'num_cells': 10, 'w_real': i % 10, 'w_virtual': (i % 11) - 1, 'action': (i % 5) - 2,
        'action_absolute': 2 - (i % 5), 'w_target': (i * 3) % 10,
        'x_target': math.nan if i % 4 == 0 else (i % 10) / 10 + 0.05, 'y_target': (i % 97) / 97,
        'reward': (i % 256) / 128 - 1, 'epsilon': (i % 64) / 64, 'learned': i % 2 == 0,
        'x_real': (i % 1000) / 1000, 'y_real': 1 - (i % 1000) / 1000,
        'x_virtual': math.nan if i % 3 == 0 else (i % 333) / 333, 'y_virtual': (i % 17) / 17,
        'q_max': i * 0.25,
    }


def plain(obj):
    """A deserialized message as nested dicts of its fields (compared with expected_agent_step)."""
    if hasattr(obj, '__slots__'):
        return {k: plain(getattr(obj, k)) for k in obj.__slots__}
    return obj


def same(got, want):
    """Whether ``got`` has every field of ``want`` (NaN equals NaN; floats to 1e-6)."""
    import pytest
    if isinstance(want, dict):
        return all(same(got[k], v) for k, v in want.items())
    if isinstance(want, float) and math.isnan(want):
        return math.isnan(got)
    if isinstance(want, float):
        return got == pytest.approx(want, rel=1e-6)
    return got == want


def fill(msg, values):
    for key, value in values.items():
        if isinstance(value, dict):
            fill(getattr(msg, key), value)
        else:
            setattr(msg, key, value)
    return msg


def main():
    p = argparse.ArgumentParser()
    p.add_argument('--topic', default='/agent/step')
    p.add_argument('--type', choices=('agentstep', 'int32', 'point', 'image', 'clock'), default='agentstep')
    p.add_argument('--count', type=int, default=100)
    p.add_argument('--rate', type=float, default=100.0)
    p.add_argument('--qos', choices=('reliable', 'best_effort', 'transient_local'), default='reliable')
    p.add_argument('--depth', type=int, default=1000)
    p.add_argument('--wait-subscribers', type=int, default=0)
    p.add_argument('--linger', type=float, default=1.0, help='seconds to stay up after the last message')
    p.add_argument('--forever', action='store_true', help='keep publishing (count ignored) until killed')
    args = p.parse_args()

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    rclpy.init()
    node = rclpy.create_node(f'testpub_{args.topic.strip("/").replace("/", "_")}')
    qos = QoSProfile(depth=args.depth,
                     reliability=(ReliabilityPolicy.BEST_EFFORT if args.qos == 'best_effort'
                                  else ReliabilityPolicy.RELIABLE),
                     durability=(DurabilityPolicy.TRANSIENT_LOCAL if args.qos == 'transient_local'
                                 else DurabilityPolicy.VOLATILE))
    if args.type == 'agentstep':
        from fish_msgs.msg import AgentStep as cls

        def make(i):
            return fill(cls(), expected_agent_step(i))
    elif args.type == 'int32':
        from std_msgs.msg import Int32 as cls

        def make(i):
            return cls(data=i)
    elif args.type == 'clock':
        from rosgraph_msgs.msg import Clock as cls

        def make(i):            # sim time 500 s + 10 ms per message
            m = cls()
            m.clock.sec, m.clock.nanosec = 500 + i // 100, (i % 100) * 10_000_000
            return m
    elif args.type == 'image':
        from sensor_msgs.msg import Image as cls

        def make(i):
            return cls(height=2, width=2, encoding='mono8', step=2, data=bytes([i % 256] * 4))
    else:
        from geometry_msgs.msg import PointStamped as cls

        def make(i):
            m = cls()
            m.header.stamp.sec, m.point.x, m.point.y = 1000 + i, (i % 100) / 100, 0.5
            return m
    pub = node.create_publisher(cls, args.topic, qos)
    print('ready', flush=True)
    sent = 0
    try:
        while args.wait_subscribers and pub.get_subscription_count() < args.wait_subscribers:
            rclpy.spin_once(node, timeout_sec=0.05)
        time.sleep(0.3)   # let the matched reader's side settle
        print('publishing', flush=True)
        start = time.monotonic()
        while args.forever or sent < args.count:
            due = int((time.monotonic() - start) * args.rate) + 1
            while sent < due and (args.forever or sent < args.count):
                try:
                    pub.publish(make(sent))
                except Exception:   # context shut down by SIGINT/SIGTERM mid-loop
                    if rclpy.ok():
                        raise
                    raise KeyboardInterrupt from None
                sent += 1
            time.sleep(min(0.005, 1.0 / args.rate))
        elapsed = time.monotonic() - start
        print(f'published {sent} in {elapsed:.3f} s', flush=True)
        end = time.monotonic() + args.linger
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        print(f'published {sent} (interrupted)', flush=True)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
