"""Record the graph's topics into a rosbag2 bag (MCAP by default) through raw rclpy subscriptions.

  tools/record --out bags/run1 --label "tank 2, 3 fish"         # every topic but images
  tools/record --topics /agent/step /school/centroid --duration 60
  tools/record --images --storage sqlite3 --use-sim-time

Every topic the graph publishes is recorded (topics appearing later are picked up every
--discovery-period s), except sensor_msgs/msg/Image topics unless --images or listed in --topics.
Each subscription takes the publishers' QoS (reliable only if all publishers are; transient local
only if all offer it) and the offered profiles are stored in the bag. The run context (git revision,
start time, label, command line, node parameters read over /<node>/get_parameters) goes into the
bag as /fishrig/run_info (std_msgs/String, JSON) and as custom metadata "fishrig.run_info".
Ctrl-C / SIGTERM / --duration close the bag; after SIGKILL the bag is readable up to its last flush
(every --flush-period s). Prints messages per topic on exit.
"""

from __future__ import annotations

import argparse
import datetime as dt
import errno
import json
import queue
import re
import sys
import threading
import time
from pathlib import Path

from fish_core import topics
from fish_node.dds import apply_policy
from fish_node.stop import StopGuard, exit_now

from . import bagio
from .cli import RunFailure, UsageError, check_namespace, namespace_ros_args, run_tool

IMAGE_TYPE = 'sensor_msgs/msg/Image'


def select_topic(topic, msgtype, explicit, images, exclude, namespace=''):
    """Whether to record a topic (pure: tested without ROS). With a namespace only its topics are
    recorded (explicit topics may be given relative to it)."""
    if explicit:
        return topic in explicit or topic in {topics.resolve(t, namespace) for t in explicit}
    if namespace and not topic.startswith(namespace + '/'):
        return False
    if exclude and re.search(exclude, topic):
        return False
    if msgtype == IMAGE_TYPE and not images:
        return False
    return True


def qos_offers(endpoints):
    """Plain dicts of the publishers' QoS profiles (rclpy TopicEndpointInfo list)."""
    out = []
    for info in endpoints:
        q = info.qos_profile

        def name(policy):
            return getattr(policy, 'name', str(policy)).lower()

        def dur(d):
            ns = getattr(d, 'nanoseconds', 0)
            return (int(ns // 1_000_000_000), int(ns % 1_000_000_000))

        out.append({'history': name(q.history), 'depth': int(q.depth), 'reliability': name(q.reliability),
                    'durability': name(q.durability), 'deadline': dur(q.deadline),
                    'lifespan': dur(q.lifespan), 'liveliness': name(q.liveliness),
                    'liveliness_lease_duration': dur(q.liveliness_lease_duration),
                    'avoid_ros_namespace_conventions': bool(q.avoid_ros_namespace_conventions)})
    return out


class WriterThread(threading.Thread):
    """Owns the bag: creates, writes, flushes and closes it in this one thread (sqlite3 objects are
    thread-bound). The ROS thread only enqueues (topic, stamp, bytes) or calls call(fn, ...)."""

    def __init__(self, make_writer):
        super().__init__(name='bag-writer', daemon=True)
        self.make_writer = make_writer
        self.writer = None
        self.queue = queue.SimpleQueue()
        self.error = None
        self.ready = threading.Event()
        self._stop_flag = threading.Event()

    def run(self):
        try:
            self.writer = self.make_writer()
        except BaseException as err:   # reported by main
            self.error = err
            self.ready.set()
            return
        self.ready.set()
        try:
            while True:
                try:
                    item = self.queue.get(timeout=0.2)
                except queue.Empty:
                    if self._stop_flag.is_set():
                        return
                    self.writer.flush_if_due()
                    continue
                batch = []
                while True:
                    if len(item) == 4:              # a call: run it in order with the writes
                        if batch:
                            self.writer.write_many(batch)
                            batch = []
                        fn, args, future = item[1:]
                        try:
                            future.set_result(fn(*args))
                        except BaseException as err:   # handed to the caller
                            future.set_exception(err)
                    else:
                        batch.append(item)
                    if len(batch) >= 5000:
                        break
                    try:
                        item = self.queue.get_nowait()
                    except queue.Empty:
                        break
                if batch:
                    self.writer.write_many(batch)
        except Exception as err:   # reported by main, recording stops
            self.error = err

    def call(self, fn, *args, timeout=30.0):
        """Run fn(*args) in the writer thread after what is queued; return its result (or raise)."""
        from concurrent.futures import Future
        future = Future()
        self.queue.put(('call', fn, args, future))
        return future.result(timeout)

    def stop(self):
        self._stop_flag.set()
        self.join()


def build_parser():
    p = argparse.ArgumentParser(prog='tools/record', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--out', default=None,
                   help='bag folder to create (default: ./rosbag2_YYYY_MM_DD-HH_MM_SS); must not exist')
    p.add_argument('--topics', nargs='+', default=None, metavar='TOPIC',
                   help='record only these topics (images included if listed)')
    p.add_argument('--images', action='store_true',
                   help='also record sensor_msgs/Image topics (default: not)')
    p.add_argument('--exclude', default=None, metavar='REGEX', help='do not record topics matching REGEX')
    p.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap',
                   help='storage plugin (default mcap)')
    p.add_argument('--compression', choices=('none', 'zstd'), default='none',
                   help='MCAP chunk compression (default none; zstd: smaller files, '
                        'every MCAP reader opens them)')
    p.add_argument('--duration', type=float, default=0.0,
                   help='stop after this many seconds (wall clock; 0 = until Ctrl-C)')
    p.add_argument('--label', default='', help='free text stored with the run (e.g. tank, fish, operator)')
    p.add_argument('--use-sim-time', action='store_true', help='stamp messages with /clock time')
    p.add_argument('--flush-period', type=float, default=1.0,
                   help='seconds between flushes to disk; a hard kill loses at most this much (default 1)')
    p.add_argument('--discovery-period', type=float, default=1.0,
                   help='seconds between topic discovery passes')
    p.add_argument('--queue-depth', type=int, default=1000,
                   help='history depth of each subscription (default 1000)')
    p.add_argument('--status-period', type=float, default=10.0,
                   help='seconds between status lines (0 = none)')
    p.add_argument('--no-params', action='store_true', help='do not read node parameters')
    p.add_argument('--append', action='store_true',
                   help='if --out is a bag already (a recorder before this one was killed), repair it and '
                        'continue it in a new file of the same bag (tools/graph restarts the recorder so)')
    p.add_argument('--repair', action='store_true',
                   help='make the bag at --out complete (after a kill or a full disk) and exit')
    p.add_argument('--lockstep', action='store_true',
                   help="strict lockstep participant 'record' (tools/graph sets it when fish_sim runs with "
                        'speedup max): the sim clock passes a step boundary only once this recorder has '
                        'the step, so nothing is lost to a slow recorder, to its start or to its restart')
    p.add_argument('--namespace', default='', metavar='NS',
                   help="record only NS's topics (one tank of several), on NS's clock with --use-sim-time")
    return p


def parse_args(argv):
    """The recorder's options (ROS arguments removed; rclpy gets them)."""
    from rclpy.utilities import remove_ros_args
    args = build_parser().parse_args(remove_ros_args(['record'] + list(argv))[1:])
    args.recorded_until = None      # --append --lockstep: the last step already in the bag (ns)
    return args


def check_options(args):
    args.namespace = check_namespace(args.namespace)
    if args.flush_period <= 0 or args.discovery_period <= 0 or args.queue_depth < 1:
        raise UsageError('--flush-period and --discovery-period must be > 0, --queue-depth >= 1')
    if args.exclude:
        try:
            re.compile(args.exclude)
        except re.error as err:
            raise UsageError(f'bad --exclude regex: {err}') from None
    if args.compression != 'none' and args.storage != 'mcap':
        raise UsageError('--compression zstd needs --storage mcap')


def bag_target(out, args):
    """Where rosbags writes: the bag ``out``, or (--append on a bag a killed recorder left) a new
    part of it, after the bag is repaired."""
    if not out.exists():
        return out
    if not args.append:
        raise UsageError(f'{out} exists already, not overwriting (--append continues it)')
    if not bagio.is_bag_dir(out):
        raise UsageError(f'--append: {out} exists and is not a bag')
    try:
        bagio.repair_bag(out, log=lambda m: print(f'record: {m}', flush=True))
    except (bagio.BagError, OSError) as err:
        raise RunFailure(f'--append: cannot repair {out}: {err}') from None
    if args.lockstep:
        args.recorded_until = _last_step_stamp(out, args.namespace)
    k = 0
    while (out / f'{bagio.PART_PREFIX}{k}').exists():
        k += 1
    print(f'record: continuing {out} in a new file', flush=True)
    return out / f'{bagio.PART_PREFIX}{k}'


def body(args, guard):
    check_options(args)
    out = Path(args.out or dt.datetime.now().strftime('rosbag2_%Y_%m_%d-%H_%M_%S'))
    if args.repair:
        return repair(out)
    target = bag_target(out, args)
    thread = WriterThread(lambda: bagio.BagWriter(target, storage=args.storage,
                                                  flush_period=args.flush_period,
                                                  compression=args.compression))
    thread.start()
    thread.ready.wait()
    if thread.error is not None:
        raise UsageError(f'cannot create bag {out}: {thread.error}')
    apply_policy()
    start_wall = time.monotonic()
    counts, failures = record(args, guard, out, thread)
    if target != out and not failures:
        try:                             # the part joins the bag as one more file of it
            bagio.repair_bag(out, log=lambda m: None)
        except Exception as err:         # the part is kept as it is: --repair joins it later
            failures.append(f'could not join {target} to {out}: {err} (tools/record --repair {out})')
    if thread.error is not None:
        failures.append(write_failure(out, thread.error, thread.writer))
    for line in failures[:-1]:
        print(f'record: {line}', file=sys.stderr)
    print_summary(out, args.storage, counts, thread.writer.types, time.monotonic() - start_wall)
    guard.stage('exiting')
    if failures:
        raise RunFailure(failures[-1])


def record(args, guard, out, thread):
    """Record until Ctrl-C / SIGTERM, --duration or a failed write; the bag closed whatever happens.
    Returns (messages per topic, failures: lines for the user)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    writer, failures = thread.writer, []
    rclpy.init(args=['record'] + args._argv + (['--ros-args', *namespace_ros_args(args.namespace)]
                                               if args.namespace else []),
               signal_handler_options=SignalHandlerOptions.NO)
    node = None
    start_wall = time.monotonic()
    try:
        print(f'record: recording to {out} ({args.storage})', flush=True)
        from .record_node import RecorderNode
        node = RecorderNode(args, writer, thread, args._argv)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while rclpy.ok() and not guard.requested.is_set():
            executor.spin_once(timeout_sec=0.1)
            if args.duration and time.monotonic() - start_wall >= args.duration:
                break
            if thread.error is not None:
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            if guard.requested.is_set():
                take_the_rest(node)
            node.finish()
        try:
            if node is not None:
                writer.set_custom_data(bagio.RUN_INFO_KEY, json.dumps(node.run_info(final=True)))
            counts = thread.call(writer.close) if thread.error is None else writer.close()
        except Exception as err:
            failures.append(f'error closing the bag: {err}')
            counts = writer.counts
        thread.stop()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return counts, failures


#: on a stop, messages published before it may still be on their way (tools/graph signals the recorder
#: once the nodes have published their last one, not once their processes are gone): the recorder takes
#: what arrives until none has for QUIET_S, at most DRAIN_S
QUIET_S = 0.05
DRAIN_S = 0.3


def take_the_rest(node, quiet=QUIET_S, most=DRAIN_S):
    """Record what is still arriving after a stop request; returns how many messages."""
    start = last = time.monotonic()
    taken = 0
    while True:
        now = time.monotonic()
        got = node.take_waiting()
        taken += got
        if got:
            last = now
        elif now - last >= quiet or now - start >= most:
            return taken
        time.sleep(0.005)


def write_failure(out, err, writer):
    if isinstance(err, OSError) and err.errno == errno.ENOSPC:
        return (f'the disk is full ({out}): recording stopped after {sum(writer.counts.values())} '
                f'messages; the bag is readable up to its last flush (tools/analyze reads it; '
                f'tools/record --repair {out} makes it a complete bag)')
    return f'writing failed: {err}'


def main(argv=None) -> int:
    # Ctrl-C / SIGTERM end the loop in record() and the bag is closed; forced exit 1.5 s after the signal
    guard = StopGuard('record').install()
    return run_tool('record', parse_args, lambda args: body(args, guard), argv)


def _last_step_stamp(out, namespace):
    """The newest header stamp (ns) of the agent/steps in the bag a killed recorder left (None: none):
    a restarted lockstep recorder gets the agent's last steps again (transient local) and records only
    those after it. By header stamp, not bag time: the history a restarted recorder takes at once
    arrives within one receipt time (or before its first /clock), and the one picked by bag time was
    an older step, so the next recorder wrote a dozen steps a second time."""
    msgs = bagio.newest_file_messages(out, topics.resolve(topics.AGENT_STEP, namespace))
    if not msgs:
        return None
    from rclpy.serialization import deserialize_message

    from fish_core.timing import stamp_to_ns
    from fish_msgs.msg import AgentStep
    return max(stamp_to_ns(deserialize_message(raw, AgentStep).header.stamp) for _, raw in msgs)


def repair(out) -> int:
    """tools/record --repair BAG: a bag cut by a kill (or a full disk) made complete in place."""
    if not bagio.is_bag_dir(out):
        raise UsageError(f'--repair: {out} is not a bag folder')
    try:
        res = bagio.repair_bag(out, log=lambda m: print(f'record: {m}', flush=True))
    except (bagio.BagError, OSError) as err:
        raise RunFailure(f'--repair {out}: {err}') from None
    print(f'record: {out}: {res["repaired"]} file(s) repaired; complete bag of {len(res["files"])} file(s)')
    return 0


def print_summary(out, storage, counts, types, elapsed):
    total = sum(counts.values())
    print(f'record: closed {out} ({storage}): {total} messages in {elapsed:.1f} s', flush=True)
    width = max([len(t) for t in counts] + [5])
    for topic in sorted(counts):
        print(f'  {topic:<{width}}  {counts[topic]:>8}  {types.get(topic, "")}', flush=True)


def _plain(v):
    if hasattr(v, 'tolist'):
        return v.tolist()
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, bytes):
        return v.hex()
    return v


if __name__ == '__main__':
    exit_now(main())     # the run's files are closed: skip Fast DDS's teardown at exit
