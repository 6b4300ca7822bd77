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
import importlib
import json
import os
import platform
import queue
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from . import bagio

IMAGE_TYPE = 'sensor_msgs/msg/Image'


def git_info(root=bagio.ROOT):
    def run(*cmd):
        try:
            return subprocess.run(['git', '-C', str(root), *cmd], capture_output=True, text=True,
                                  timeout=5).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ''
    rev = run('rev-parse', 'HEAD')
    if not rev:
        return None
    return {'revision': rev, 'dirty': bool(run('status', '--porcelain', '--untracked-files=no')),
            'branch': run('rev-parse', '--abbrev-ref', 'HEAD')}


def select_topic(topic, msgtype, explicit, images, exclude):
    """Whether to record a topic (pure: tested without ROS)."""
    if explicit:
        return topic in explicit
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
                    'durability': name(q.durability), 'deadline': dur(q.deadline), 'lifespan': dur(q.lifespan),
                    'liveliness': name(q.liveliness), 'liveliness_lease_duration': dur(q.liveliness_lease_duration),
                    'avoid_ros_namespace_conventions': bool(q.avoid_ros_namespace_conventions)})
    return out


def message_class(msgtype):
    pkg, kind, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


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
        except BaseException as err:   # noqa: BLE001 - reported by main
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
                        except BaseException as err:   # noqa: BLE001 - handed to the caller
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
        except Exception as err:   # noqa: BLE001 - reported by main, recording stops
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
    p.add_argument('--images', action='store_true', help='also record sensor_msgs/Image topics (default: not)')
    p.add_argument('--exclude', default=None, metavar='REGEX', help='do not record topics matching REGEX')
    p.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap', help='storage plugin (default mcap)')
    p.add_argument('--compression', choices=('none', 'zstd'), default='none',
                   help='MCAP chunk compression (default none; zstd: smaller files, every MCAP reader opens them)')
    p.add_argument('--duration', type=float, default=0.0, help='stop after this many seconds (wall clock; 0 = until Ctrl-C)')
    p.add_argument('--label', default='', help='free text stored with the run (e.g. tank, fish, operator)')
    p.add_argument('--use-sim-time', action='store_true', help='stamp messages with /clock time')
    p.add_argument('--flush-period', type=float, default=1.0,
                   help='seconds between flushes to disk; a hard kill loses at most this much (default 1)')
    p.add_argument('--discovery-period', type=float, default=1.0, help='seconds between topic discovery passes')
    p.add_argument('--queue-depth', type=int, default=1000, help='history depth of each subscription (default 1000)')
    p.add_argument('--status-period', type=float, default=10.0, help='seconds between status lines (0 = none)')
    p.add_argument('--no-params', action='store_true', help='do not read node parameters')
    return p


def main(argv=None) -> int:
    raw_argv = list(sys.argv[1:] if argv is None else argv)
    import rclpy
    from rclpy.utilities import remove_ros_args
    args = build_parser().parse_args(remove_ros_args(['record'] + raw_argv)[1:])
    if args.flush_period <= 0 or args.discovery_period <= 0 or args.queue_depth < 1:
        print('record: --flush-period and --discovery-period must be > 0, --queue-depth >= 1', file=sys.stderr)
        return 2
    if args.exclude:
        try:
            re.compile(args.exclude)
        except re.error as err:
            print(f'record: bad --exclude regex: {err}', file=sys.stderr)
            return 2
    out = Path(args.out or dt.datetime.now().strftime('rosbag2_%Y_%m_%d-%H_%M_%S'))
    if out.exists():
        print(f'record: {out} exists already, not overwriting', file=sys.stderr)
        return 2
    if args.compression != 'none' and args.storage != 'mcap':
        print('record: --compression zstd needs --storage mcap', file=sys.stderr)
        return 2
    thread = WriterThread(lambda: bagio.BagWriter(out, storage=args.storage, flush_period=args.flush_period,
                                                  compression=args.compression))
    thread.start()
    thread.ready.wait()
    if thread.error is not None:
        print(f'record: cannot create bag {out}: {thread.error}', file=sys.stderr)
        return 2
    writer = thread.writer

    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    rclpy.init(args=['record'] + raw_argv)
    node = None
    start_wall = time.monotonic()
    rc = 0
    try:
        print(f'record: recording to {out} ({args.storage})', flush=True)
        node = RecorderNode(args, writer, thread, raw_argv)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
            if args.duration and time.monotonic() - start_wall >= args.duration:
                break
            if thread.error is not None:
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.finish()
        try:
            if node is not None:
                writer.set_custom_data(bagio.RUN_INFO_KEY, json.dumps(node.run_info(final=True)))
            counts = thread.call(writer.close) if thread.error is None else writer.close()
        except Exception as err:   # noqa: BLE001
            print(f'record: error closing the bag: {err}', file=sys.stderr)
            counts, rc = writer.counts, 1
        thread.stop()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    if thread.error is not None:
        print(f'record: writing failed: {thread.error}', file=sys.stderr)
        rc = 1
    elapsed = time.monotonic() - start_wall
    print_summary(out, args.storage, counts, writer.types, elapsed)
    return rc


def print_summary(out, storage, counts, types, elapsed):
    total = sum(counts.values())
    print(f'record: closed {out} ({storage}): {total} messages in {elapsed:.1f} s', flush=True)
    width = max([len(t) for t in counts] + [5])
    for topic in sorted(counts):
        print(f'  {topic:<{width}}  {counts[topic]:>8}  {types.get(topic, "")}', flush=True)


def _make_node_class():
    from rclpy.node import Node

    class _RecorderNode(Node):
        MAX_HELD = 200_000      # messages held while waiting for /clock; beyond, wall-time stamps
        PARAM_TIMEOUT = 8.0     # s to get a node's parameters before recording it as unavailable
        PARAM_RESEND = 1.5      # s without an answer before a parameter request is sent again

        def __init__(self, args, writer, thread, argv):
            super().__init__('fishrig_record', automatically_declare_parameters_from_overrides=False)
            if args.use_sim_time:
                from rclpy.parameter import Parameter
                self.set_parameters([Parameter('use_sim_time', Parameter.Type.BOOL, True)])
            self.args = args
            self.writer = writer
            self.thread = thread
            self.explicit = set(args.topics or [])
            self.subs = {}
            self.skipped = {}
            self.mismatched = {}
            self.params = {}
            self.pending = {}
            self.param_dirty = False
            self.started = dt.datetime.now(dt.timezone.utc).isoformat()
            self.argv = ['tools/record'] + list(argv)
            self.git = git_info()
            self.last_status = time.monotonic()
            self.held = []          # (topic, bytes) received with --use-sim-time before the first /clock
            self.last_ns = 0        # last ROS time a message was stamped with
            thread.call(writer.add_topic, bagio.RUN_INFO_TOPIC, 'std_msgs/msg/String',
                        [{'history': 'keep_last', 'depth': 1, 'reliability': 'reliable',
                          'durability': 'transient_local'}])
            self._write_run_info('start')
            self.discover()
            # steady clock: with --use-sim-time a ROS-clock timer would not fire before the first
            # /clock, and the recorder would subscribe to nothing until then
            from rclpy.clock import Clock, ClockType
            self.timer = self.create_timer(args.discovery_period, self.discover,
                                           clock=Clock(clock_type=ClockType.STEADY_TIME))

        # ---------------------------------------------------------------- run info
        def run_info(self, final=False):
            info = {'tool': 'fishrig record', 'event': 'final' if final else 'update',
                    'label': self.args.label, 'start_time': self.started, 'command': self.argv,
                    'cwd': os.getcwd(), 'host': socket.gethostname(), 'python': platform.python_version(),
                    'git': self.git, 'storage': self.args.storage, 'use_sim_time': self.args.use_sim_time,
                    'ros_distro': os.environ.get('ROS_DISTRO', 'jazzy'),
                    'ros_domain_id': os.environ.get('ROS_DOMAIN_ID', '0'),
                    'rmw_implementation': os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp (default)'),
                    'topics': {t: s['type'] for t, s in self.subs.items()},
                    'skipped_topics': self.skipped, 'type_hash_mismatches': self.mismatched,
                    'parameters': self.params}
            if final:
                info['end_time'] = dt.datetime.now(dt.timezone.utc).isoformat()
            return info

        def _write_run_info(self, event):
            info = self.run_info()
            info['event'] = event
            String = bagio.project_typestore().types['std_msgs/msg/String']
            self._put(bagio.RUN_INFO_TOPIC,
                      self.writer.store.serialize_cdr(String(data=json.dumps(info)), 'std_msgs/msg/String'))

        def _put(self, topic, data):
            """Queue one message for the bag, stamped with ROS time (sim time with --use-sim-time).

            With --use-sim-time and no /clock received yet, ROS time is 0. Stamping those messages with
            wall time (about 1.8e18 ns) would sort them after everything stamped in sim time once /clock
            arrives, so they are held and stamped with the first sim time seen: order is kept, nothing
            is lost. Without sim time, a clock at 0 cannot happen; wall time is the safe fallback."""
            try:
                ns = self.get_clock().now().nanoseconds
            except Exception:   # noqa: BLE001 - clock unusable after shutdown
                ns = 0
            if ns <= 0:
                if self.args.use_sim_time and len(self.held) < self.MAX_HELD:
                    self.held.append((topic, data))
                    return
                ns = self.last_ns or time.time_ns()
                if self.args.use_sim_time:
                    self._release_held(ns, f'over {self.MAX_HELD} with no /clock; stamped with wall time')
            self._release_held(ns)
            self.last_ns = max(ns, self.last_ns)
            self.thread.queue.put((topic, ns, data))

        def _release_held(self, ns, why=''):
            if not self.held:
                return
            if why:
                self.get_logger().warning(f'{len(self.held)} messages arrived before any /clock: {why}')
            for topic, data in self.held:
                self.thread.queue.put((topic, ns, data))
            self.held = []

        # ---------------------------------------------------------------- discovery
        def discover(self):
            for topic, types in self.get_topic_names_and_types():
                if topic in self.subs or topic == bagio.RUN_INFO_TOPIC or topic in self.skipped:
                    continue
                msgtype = types[0]
                if not select_topic(topic, msgtype, self.explicit, self.args.images, self.args.exclude):
                    continue
                pubs = self.get_publishers_info_by_topic(topic)
                if not pubs:
                    continue   # subscribers only so far: wait for a publisher to learn its QoS
                self._subscribe(topic, msgtype, pubs)
            if not self.args.no_params:
                self._query_parameters()
            if self.param_dirty:
                self.param_dirty = False
                self._write_run_info('parameters')
            if self.args.status_period and time.monotonic() - self.last_status >= self.args.status_period:
                self.last_status = time.monotonic()
                total = sum(self.writer.counts.values())
                print(f'record: {total} messages on {len(self.subs)} topics', file=sys.stderr, flush=True)

        def _subscribe(self, topic, msgtype, pubs):
            from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
            try:
                cls = message_class(msgtype)
            except (ImportError, AttributeError, ValueError):
                self.skipped[topic] = f'{msgtype}: no Python type support installed'
                self.get_logger().warning(f'not recording {topic}: type {msgtype} not importable')
                return
            offers = qos_offers(pubs)
            qos = bagio.adapt_qos(offers, self.args.queue_depth)
            hashes = {str(getattr(p, 'topic_type_hash', '')) for p in pubs} - {'', 'INVALID'}
            try:
                ours = None
                if bagio.ensure_type(self.writer.store, msgtype):
                    ours = self.writer.store.hash_rihs01(msgtype)
                theirs = next(iter(hashes)) if len(hashes) == 1 else None
                if ours and theirs and theirs != ours:
                    # The publisher's definition differs from the .msg files we registered (e.g. a
                    # node built from another revision): store its hash, as rosbag2 would, and say so.
                    self.get_logger().warning(f'{topic}: publisher type hash {theirs} differs from the '
                                              f'local {msgtype} definition ({ours})')
                    self.mismatched[topic] = {'publisher': theirs, 'local': ours}
                self.thread.call(self.writer.add_topic, topic, msgtype, offers, theirs)
            except bagio.BagError as err:
                self.skipped[topic] = str(err)
                self.get_logger().warning(f'not recording {topic}: {err}')
                return
            profile = QoSProfile(
                history=HistoryPolicy.KEEP_LAST, depth=qos['depth'],
                reliability=ReliabilityPolicy.RELIABLE if qos['reliability'] == 'reliable'
                else ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if qos['durability'] == 'transient_local'
                else DurabilityPolicy.VOLATILE)

            def callback(data, topic=topic):
                self._put(topic, data)
            sub = self.create_subscription(cls, topic, callback, profile, raw=True)
            self.subs[topic] = {'type': msgtype, 'sub': sub, 'qos': qos, 'publisher_hashes': sorted(hashes)}
            print(f'record: subscribed {topic} [{msgtype}] {qos["reliability"]}/{qos["durability"]}', flush=True)

        # ---------------------------------------------------------------- parameters
        def _query_parameters(self):
            from rcl_interfaces.srv import GetParameters, ListParameters

            me = self.get_fully_qualified_name()
            for name, ns in self.get_node_names_and_namespaces():
                fqn = (ns.rstrip('/') + '/' + name) if ns != '/' else '/' + name
                if fqn == me or fqn in self.params or fqn in self.pending or name.startswith('_'):
                    continue
                lister = self.create_client(ListParameters, f'{fqn}/list_parameters')
                getter = self.create_client(GetParameters, f'{fqn}/get_parameters')
                self.pending[fqn] = {'clients': [lister, getter], 'since': time.monotonic(), 'stage': 'wait'}
            now = time.monotonic()
            for fqn, job in list(self.pending.items()):
                lister, getter = job['clients']
                if now - job['since'] > self.PARAM_TIMEOUT:
                    self.params[fqn] = {'_unavailable': f'no parameter service answer within '
                                                        f'{self.PARAM_TIMEOUT:g} s ({job["stage"]})'}
                    self._drop(fqn)
                    self.param_dirty = True
                elif job['stage'] == 'wait' and lister.service_is_ready() and getter.service_is_ready():
                    self._send_list(fqn, job)
                elif job['stage'] in ('list', 'get') and now - job['sent'] > self.PARAM_RESEND:
                    # a response lost to the service discovery race (ros2/ros2#1253): ask again
                    (self._send_list if job['stage'] == 'list' else self._send_get)(fqn, job)

        def _send_list(self, fqn, job):
            from rcl_interfaces.srv import ListParameters
            job['stage'], job['sent'] = 'list', time.monotonic()
            fut = job['clients'][0].call_async(ListParameters.Request())
            fut.add_done_callback(lambda f: self._listed(fqn, f))

        def _send_get(self, fqn, job):
            from rcl_interfaces.srv import GetParameters
            job['stage'], job['sent'] = 'get', time.monotonic()
            fut = job['clients'][1].call_async(GetParameters.Request(names=job['names']))
            fut.add_done_callback(lambda f: self._got(fqn, job['names'], f))

        def _listed(self, fqn, future):
            job = self.pending.get(fqn)
            if job is None or job['stage'] != 'list':      # dropped, or the answer to a resent request
                return
            try:
                names = list(future.result().result.names)
            except Exception as err:   # noqa: BLE001
                self.params[fqn] = {'_unavailable': str(err)}
                self._drop(fqn)
                return
            job['names'] = names
            self._send_get(fqn, job)

        def _got(self, fqn, names, future):
            from rclpy.parameter import parameter_value_to_python
            job = self.pending.get(fqn)
            if job is None or job['stage'] != 'get':
                return
            try:
                values = future.result().values
                self.params[fqn] = {n: _plain(parameter_value_to_python(v)) for n, v in zip(names, values)}
            except Exception as err:   # noqa: BLE001
                self.params[fqn] = {'_unavailable': str(err)}
            self._drop(fqn)
            self.param_dirty = True

        def _drop(self, fqn):
            job = self.pending.pop(fqn, None)
            if job:
                for c in job['clients']:
                    self.destroy_client(c)

        def finish(self):
            for fqn in list(self.pending):
                self._drop(fqn)
            self._write_run_info('final')
            self._release_held(self.last_ns or time.time_ns(),
                               'no sim time ever came (is anything publishing /clock?); stamped with wall time')

    return _RecorderNode


def _plain(v):
    if hasattr(v, 'tolist'):
        return v.tolist()
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, bytes):
        return v.hex()
    return v


def RecorderNode(*a, **kw):   # noqa: N802 - deferred class so importing this module needs no rclpy
    return _make_node_class()(*a, **kw)


if __name__ == '__main__':
    sys.exit(main())
