"""Republish a rosbag2 bag's topics into the ROS graph (as `ros2 bag play`), from MCAP or sqlite3.

  tools/play runs/protocol/learned                             # at recorded speed, recorded QoS
  tools/play bags/run1 --rate 10 --clock                       # 10x, with /clock from the bag's stamps
  tools/play bags/cam --topics /camera/image_raw --loop        # one topic, over and over
  tools/play bags/run1 --namespace tank2 --remap /school/centroid:=old/centroid --start-offset 60

Each topic is published with the QoS its publishers offered when it was recorded (offered_qos_profiles
in the bag), at the recorded spacing divided by --rate, in stamp (log time) order. --clock publishes
rosgraph_msgs/Clock on /clock at HZ (default 100) with the bag time being played, so nodes started with
use_sim_time (and `tools/record --use-sim-time`) follow the bag's clock. A bag cut short by a kill
(no metadata.yaml, truncated MCAP, uncommitted sqlite3 journal) is played up to its last readable
message, with a note. Ctrl-C stops at once (exit 0) and prints what was played.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from pathlib import Path

from fish_core.qos import OUTPUT_DEPTH
from fish_node.dds import apply_policy
from fish_node.messages import message_class
from fish_node.stop import StopGuard

from . import bagio, playsched
from .cli import RunFailure, UsageError, run_tool

MATCH_SETTLE = 1.0       # wall s after every played topic has a matched subscriber

# topics no graph node subscribes to by itself: --wait-for-subscribers does not wait for them
BOOKKEEPING_TOPICS = (bagio.RUN_INFO_TOPIC, '/rosout', '/parameter_events')


def build_parser():
    p = argparse.ArgumentParser(prog='tools/play', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('bag', metavar='BAG_DIR', help='bag folder (or a lone .mcap / .db3 file)')
    p.add_argument('--rate', type=float, default=1.0,
                   help='playback speed factor (default 1 = recorded speed)')
    p.add_argument('--loop', action='store_true',
                   help='start again from the beginning at the end (until Ctrl-C)')
    p.add_argument('--clock', type=float, nargs='?', const=100.0, default=None, metavar='HZ',
                   help='publish /clock from the bag stamps at HZ (default 100 when given); a /clock '
                        'recorded in the bag is then not played')
    p.add_argument('--topics', nargs='+', default=None, metavar='TOPIC', help='play only these bag topics')
    p.add_argument('--exclude', default=None, metavar='REGEX', help='do not play bag topics matching REGEX')
    p.add_argument('--remap', action='append', default=[], metavar='FROM:=TO',
                   help='publish bag topic FROM as TO (repeatable; TO relative = under --namespace)')
    p.add_argument('--namespace', default='/', metavar='NS',
                   help='publish every bag topic under NS (/agent/step -> /NS/agent/step; /clock stays)')
    p.add_argument('--start-offset', type=float, default=0.0, metavar='S',
                   help='start S bag seconds after the first message (default 0)')
    p.add_argument('--delay', type=float, default=0.0, metavar='S',
                   help='wall seconds between creating the publishers and the first message (default 0)')
    p.add_argument('--wait-for-subscribers', type=float, default=None, nargs='?', const=30.0,
                   metavar='TIMEOUT',
                   help='before playing, wait (up to TIMEOUT s, default 30) until every played topic has a '
                        'subscriber (e.g. a recorder or the node under test); /fishrig/run_info, /rosout '
                        'and /parameter_events are not waited for')
    p.add_argument('--min-depth', type=int, default=OUTPUT_DEPTH, metavar='N',
                   help=f'history depth of at least N for reliable volatile topics (default '
                        f"{OUTPUT_DEPTH}, as the live graph's writers; depth is not matched in DDS, a "
                        'deeper history lets a stalled reader catch up; 0 = recorded depth)')
    p.add_argument('--wait-for-all-acked', type=float, default=10.0, metavar='S',
                   help='at the end, wait up to S s until every subscriber acknowledged the reliable '
                        "topics' messages (default 10; 0 = exit at once: a lagging subscriber may lose the "
                        'last ones)')
    p.add_argument('--summary-json', default=None, metavar='FILE', help='also write the summary as JSON')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    return p


def check_args(args):
    if not (args.rate > 0 and math.isfinite(args.rate)):
        raise UsageError(f'--rate must be a finite number > 0, got {args.rate:g}')
    if args.clock is not None and not (0 < args.clock <= 10_000):
        raise UsageError(f'--clock HZ must be in (0, 10000], got {args.clock:g}')
    if args.delay < 0 or not math.isfinite(args.delay):
        raise UsageError('--delay must be >= 0')
    if not (args.wait_for_all_acked >= 0 and math.isfinite(args.wait_for_all_acked)):
        raise UsageError('--wait-for-all-acked S must be >= 0')
    if args.min_depth < 0:
        raise UsageError('--min-depth must be >= 0')
    if args.wait_for_subscribers is not None and args.wait_for_subscribers <= 0:
        raise UsageError('--wait-for-subscribers TIMEOUT must be > 0')


def qos_profile(q):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(q['depth']),
                      reliability=ReliabilityPolicy.RELIABLE if q['reliability'] == 'reliable'
                      else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if q['durability'] == 'transient_local'
                      else DurabilityPolicy.VOLATILE)


class Player:
    """Publishes a BagStream on a Schedule from the calling thread (ROS spun in a helper thread)."""

    def __init__(self, node, stream, plan, schedule, clock_hz=None, log=print):
        self.node = node
        self.stream = stream
        self.plan = plan                  # bag topic -> {'out', 'type', 'qos', 'count'}
        self.sched = schedule
        self.clock_hz = clock_hz
        self.log = log
        self.pubs = {}
        self.clock_pub = None
        self.counts = {t: 0 for t in plan}
        self.errors = []                  # lateness of each publish, s
        self.t0 = None
        self.last_due = 0.0
        self.last_pub_wall = 0.0
        self.played_ns = 0                # bag time covered so far, over all passes
        self.passes = 0
        self.stopped = False

    def create_publishers(self):
        for topic, p in self.plan.items():
            # relative names (resolved in the node's namespace: --namespace, or --ros-args -r __ns:=...)
            self.pubs[topic] = self.node.create_publisher(message_class(p['type']), p['name'],
                                                          qos_profile(p['qos']))
        if self.clock_hz:
            from rosgraph_msgs.msg import Clock
            self._Clock = Clock
            self.clock_pub = self.node.create_publisher(Clock, playsched.CLOCK_TOPIC, 10)

    def publish_clock(self, ns):
        from builtin_interfaces.msg import Time
        self.clock_pub.publish(self._Clock(clock=Time(sec=int(ns // 1_000_000_000),
                                                      nanosec=int(ns % 1_000_000_000))))

    def wait_for_subscribers(self, timeout, ok):
        deadline = time.monotonic() + timeout
        next_clock = 0.0
        while ok():
            missing = [t for t, pub in self.pubs.items()
                       if t not in BOOKKEEPING_TOPICS and pub.get_subscription_count() < 1]
            if not missing:
                # let the readers' side of the match settle: a volatile reader that has not matched
                # the writer yet drops what it is sent (0.3 s lost a loaded machine 28 messages)
                time.sleep(MATCH_SETTLE)
                return []
            if time.monotonic() > deadline:
                return missing
            if self.clock_pub is not None and time.monotonic() >= next_clock:
                self.publish_clock(self.sched.start_ns)
                next_clock = time.monotonic() + 1.0 / self.clock_hz
            time.sleep(0.02)
        return []

    def hold(self, seconds, ok):
        end = time.monotonic() + seconds
        while ok() and time.monotonic() < end:
            if self.clock_pub is not None:
                self.publish_clock(self.sched.start_ns)
            time.sleep(min(0.01, max(0.0, end - time.monotonic())) if self.clock_pub else
                       max(0.0, min(0.1, end - time.monotonic())))

    def _sleep_until(self, due, ok):
        """Sleep until wall offset `due` (s since t0), publishing /clock on the way."""
        period = 1.0 / self.clock_hz if self.clock_hz else None
        while ok():
            now = time.monotonic() - self.t0
            if period is not None and now >= self._next_clock:
                self.publish_clock(self.sched.bag_time(now))
                self._next_clock += period
                if self._next_clock < now:          # fell behind (a slow publish): do not burst
                    self._next_clock = now + period
            if now >= due:
                return
            wake = due if period is None else min(due, self._next_clock)
            time.sleep(max(0.0, min(wake - now, 0.1)))      # ok() seen at least every 0.1 s

    def run(self, ok, progress=None):
        self.t0 = time.monotonic()
        self._next_clock = 0.0
        topics = list(self.plan)
        while ok():
            for topic, stamp, raw in prefetch(self.stream.messages(topics, self.sched.start_ns), ok):
                if not ok():
                    break
                due = self.sched.due(stamp, self.passes)
                self._sleep_until(due, ok)
                if not ok():
                    break
                self.pubs[topic].publish(raw)
                now = time.monotonic() - self.t0
                self.errors.append(now - due)
                self.counts[topic] += 1
                self.last_due, self.last_pub_wall = due, now
                self.played_ns = self.passes * self.sched.span_ns + (stamp - self.sched.start_ns)
                if progress is not None:
                    progress.update(1)
            else:
                self.passes += 1
                if not self.sched.loop:
                    # the last /clock is the bag's end (a clock-driven node sees the full span)
                    if self.clock_pub is not None and ok():
                        self._sleep_until(self.sched.period_s, ok)
                        self.publish_clock(self.sched.end_ns)
                    return
                if progress is not None:
                    progress.reset()
                continue
            return

    def wait_for_acks(self, timeout):
        """Until every subscriber acknowledged what the reliable publishers sent, up to `timeout` s in all
        (best-effort publishers return at once). Without it, the last messages of a played bag are
        lost to a subscriber that lags when play exits (a recorder on a loaded machine: the writer
        and its unsent samples go with the process). Returns the topics still unacknowledged."""
        from rclpy.duration import Duration
        deadline = time.monotonic() + timeout
        late = []
        for topic, pub in self.pubs.items():
            left = max(0.0, deadline - time.monotonic())
            if not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                late.append(topic)
        return late

    def summary(self):
        s = playsched.timing_summary(self.errors, self.played_ns, self.last_pub_wall)
        s.update({'passes': self.passes, 'rate': self.sched.rate, 'counts': dict(self.counts),
                  'bag_seconds_played': self.played_ns * 1e-9})
        return s


def prefetch(messages, ok, depth=64, max_bytes=256 << 20):
    """Read the bag in a helper thread, up to `depth` messages (and `max_bytes`) ahead, so disk reads
    and chunk decompression never delay a publish."""
    import queue
    q = queue.Queue(maxsize=depth)
    done = object()
    budget = threading.Semaphore(max(1, max_bytes >> 20))     # in MiB
    error = []

    def reader():
        try:
            for item in messages:
                mib = max(1, len(item[2]) >> 20)
                for _ in range(mib):
                    budget.acquire()
                while ok():
                    try:
                        q.put((item, mib), timeout=0.2)
                        break
                    except queue.Full:
                        continue
                else:
                    return
        except Exception as err:   # handed to the caller
            error.append(err)
        finally:
            while True:
                try:
                    q.put((done, 0), timeout=0.2)
                    return
                except queue.Full:
                    if not ok():
                        return
    thread = threading.Thread(target=reader, name='play-read', daemon=True)
    thread.start()
    while True:
        try:
            item, mib = q.get(timeout=0.2)
        except queue.Empty:
            if not ok():
                return
            continue
        if item is done:
            if error:
                raise error[0]
            return
        for _ in range(mib):
            budget.release()
        yield item


def make_plan(stream, args, remaps, namespace, log):
    info = stream.info
    types = info.topics()
    selected = playsched.select_topics(types, args.topics, args.exclude)
    plan = {}
    for topic in selected:
        if topic == playsched.CLOCK_TOPIC and args.clock is not None:
            log(f'play: not playing the bag\'s own {topic}: --clock publishes it from the bag stamps')
            continue
        msgtype = types[topic]
        try:
            message_class(msgtype)
        except (ImportError, AttributeError, ValueError):
            log(f'play: skipping {topic}: type {msgtype} has no Python type support installed')
            continue
        conn = next(c for c in info.connections if c.topic == topic)
        plan[topic] = {'out': playsched.output_name(topic, remaps, namespace), 'type': msgtype,
                       'name': playsched.publish_name(topic, remaps),
                       'qos': playsched.replay_qos(bagio.qos_dicts(conn.offered_qos),
                                                   min_depth=args.min_depth),
                       'count': conn.count}
    outs = [p['out'] for p in plan.values()]
    dup = sorted({o for o in outs if outs.count(o) > 1})
    if dup:
        raise UsageError(f'--remap/--namespace map several bag topics onto {", ".join(dup)}')
    if args.clock is not None and playsched.CLOCK_TOPIC in outs:
        raise UsageError('--clock: a bag topic is remapped onto /clock')
    return plan


def print_summary(bag, plan, summary, interrupted, out=print):
    how = 'stopped (Ctrl-C)' if interrupted else 'done'
    out(f'play: {how}: {summary["messages"]} messages from {bag} in {summary["wall_s"]:.1f} s wall '
        f'({summary["bag_seconds_played"]:.1f} bag s, {summary["passes"]} pass(es)); '
        f'achieved rate {summary["achieved_rate"]:.3f}x of {summary["rate"]:g}x requested; '
        f'lateness p50 {summary["error_p50_ms"]:.2f} ms, p99 {summary["error_p99_ms"]:.2f} ms, '
        f'max {summary["error_max_ms"]:.2f} ms')
    width = max([len(t) for t in plan] + [5])
    for topic in sorted(plan):
        arrow = f' -> {plan[topic]["out"]}' if plan[topic]['out'] != topic else ''
        q = plan[topic]['qos']
        out(f'  {topic:<{width}}  {summary["counts"].get(topic, 0):>8}  {plan[topic]["type"]}  '
            f'[{q["reliability"]}/{q["durability"]}/{q["depth"]}]{arrow}')


def parse_args(argv):
    """The player's options; only what follows --ros-args goes to ROS (a FROM:=TO of --remap is ours,
    not a legacy ROS remap): ``args.ros_argv``."""
    cut = argv.index('--ros-args') if '--ros-args' in argv else len(argv)
    args = build_parser().parse_args(argv[:cut])
    args.ros_argv = argv[cut:]
    return args


def _say(msg):
    print(f'play: {msg}', file=sys.stderr, flush=True)


def prepare(args):
    """The bag opened, the options checked -> (stream, plan, schedule, namespace); UsageError on a
    bad option, an unreadable or empty bag, or nothing left to play."""
    check_args(args)
    remaps = playsched.parse_remaps(args.remap)
    namespace = playsched.check_namespace(args.namespace)
    try:
        stream = bagio.BagStream(args.bag)
    except bagio.BagError as err:
        raise UsageError(str(err)) from None
    if stream.truncated:
        _say(stream.note)
    if not stream.info.message_count or stream.info.start_ns is None:
        raise UsageError(f'{args.bag}: the bag holds no messages')
    try:
        plan = make_plan(stream, args, remaps, namespace, _say)
    except bagio.BagError as err:
        raise UsageError(str(err)) from None
    if not plan and args.clock is None:
        raise UsageError('nothing to play (no topic left after --topics / --exclude)')
    sched = playsched.Schedule.for_bag(stream.info.start_ns, stream.info.end_ns, args.rate,
                                       args.start_offset, args.loop)
    return stream, plan, sched, namespace


def body(args, guard):
    stream, plan, sched, namespace = prepare(args)
    apply_policy()
    player, interrupted, failure = play(args, guard, stream, plan, sched, namespace)
    if player is not None:
        summary = player.summary()
        print_summary(args.bag, plan, summary, interrupted)
        if args.summary_json:
            write_summary_json(args, summary, stream, plan, interrupted)
    guard.stage('exiting')
    if failure:
        raise RunFailure(failure)


def play(args, guard, stream, plan, sched, namespace):
    """Publish the bag until its end (or Ctrl-C); -> (player, interrupted, failure line or None)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=['play'] + args.ros_argv, signal_handler_options=SignalHandlerOptions.NO)
    node = player = spinner = progress = None
    interrupted, failure = False, None
    try:
        node = rclpy.create_node('fishrig_play', namespace=namespace)
        player = Player(node, stream, plan, sched, args.clock)
        player.create_publishers()
        executor = SingleThreadedExecutor()
        executor.add_node(node)

        def spin():
            try:
                executor.spin()
            except (ExternalShutdownException, KeyboardInterrupt):
                pass
            except Exception:   # the context went away under it at shutdown
                if rclpy.ok():
                    raise
        spinner = threading.Thread(target=spin, name='play-spin', daemon=True)
        spinner.start()

        def ok():
            return rclpy.ok() and not guard.requested.is_set()
        print(f'play: playing {args.bag} ({stream.info.storage}, {len(plan)} topics, '
              f'{(sched.end_ns - sched.start_ns) * 1e-9:.1f} bag s at {args.rate:g}x'
              f'{", looping" if args.loop else ""}{", publishing /clock" if args.clock else ""})', flush=True)
        progress = publish(args, player, plan, ok)
        interrupted = not ok()
        if not interrupted and args.wait_for_all_acked:
            late = player.wait_for_acks(args.wait_for_all_acked)
            if late:
                _say(f'not acknowledged by every subscriber within {args.wait_for_all_acked:g} s: '
                     f'{", ".join(late)} (a subscriber may miss the last messages)')
    except (KeyboardInterrupt, ExternalShutdownException):
        interrupted = True
    except Exception as e:   # a publish racing Ctrl-C is a stop, anything else a failure
        if rclpy.ok():
            failure = f'failed: {type(e).__name__}: {e}'
        else:
            interrupted = True
    finally:
        if progress is not None:
            progress.close()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        if spinner is not None:
            spinner.join(2.0)
    return player, interrupted, failure


def publish(args, player, plan, ok):
    """--wait-for-subscribers, --delay, then the bag's messages on their schedule; returns the
    progress bar (None with --no-progress), for the caller to close."""
    if args.wait_for_subscribers:
        missing = player.wait_for_subscribers(args.wait_for_subscribers, ok)
        if missing:
            _say(f'no subscriber within {args.wait_for_subscribers:g} s on: {", ".join(missing)}; '
                 'playing anyway')
    if args.delay:
        player.hold(args.delay, ok)
    progress = None
    if not args.no_progress:
        from tqdm import tqdm
        total = sum(p['count'] for p in plan.values()) if not args.start_offset else None
        progress = tqdm(total=total, desc='play', unit='msg', file=sys.stderr, dynamic_ncols=True,
                        mininterval=0.2 if sys.stderr.isatty() else 15.0)
    try:
        player.run(ok, progress)
    except BaseException:
        if progress is not None:
            progress.close()
        raise
    return progress


def write_summary_json(args, summary, stream, plan, interrupted):
    summary = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in summary.items()}
    summary.update({'bag': str(args.bag), 'interrupted': interrupted, 'truncated': stream.truncated,
                    'topics': {t: {k: v for k, v in p.items()} for t, p in plan.items()}})
    Path(args.summary_json).write_text(json.dumps(summary, indent=2))


def main(argv=None) -> int:
    # Ctrl-C / SIGTERM end the playback (summary printed); forced exit 1.5 s after the signal
    guard = StopGuard('play').install()
    return run_tool('play', parse_args, lambda args: body(args, guard), argv)


if __name__ == '__main__':
    sys.exit(main())
