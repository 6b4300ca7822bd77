"""tools/record's ROS side: the recorder node (raw subscriptions -> the writer thread's queue).

Imported by ``record.main`` only when recording starts, so the pure helpers of ``record`` (topic
selection, QoS adaptation, the writer thread) are importable and testable without rclpy.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import platform
import socket
import sys
import time

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter

from fish_core import topics
from fish_core.provenance import git_revision
from fish_node.killpoint import kill_point
from fish_node.messages import message_class

from . import bagio
from .record import _plain, qos_offers, select_topic


class RecorderNode(Node):
    MAX_HELD = 200_000      # messages held while waiting for /clock; beyond, wall-time stamps
    PARAM_TIMEOUT = 8.0     # s to get a node's parameters before recording it as unavailable
    PARAM_RESEND = 1.5      # s without an answer before a parameter request is sent again

    def __init__(self, args, writer, thread, argv):
        super().__init__('fishrig_record', namespace=args.namespace or '/',
                         automatically_declare_parameters_from_overrides=False)
        if args.use_sim_time:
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
        self.git = git_revision()
        self.last_status = time.monotonic()
        self.namespace = args.namespace
        self.run_info_topic = topics.resolve(topics.RUN_INFO, args.namespace)
        self.held = []          # (topic, bytes) received with --use-sim-time before the first /clock
        self.last_ns = 0        # last ROS time a message was stamped with
        thread.call(writer.add_topic, self.run_info_topic, 'std_msgs/msg/String',
                    [{'history': 'keep_last', 'depth': 1, 'reliability': 'reliable',
                      'durability': 'transient_local'}])
        self._write_run_info('start')
        if args.lockstep:
            self._setup_lockstep()
        self.discover()
        # steady clock: with --use-sim-time a ROS-clock timer would not fire before the first
        # /clock, and the recorder would subscribe to nothing until then
        self.timer = self.create_timer(args.discovery_period, self.discover,
                                       clock=Clock(clock_type=ClockType.STEADY_TIME))

    # ---------------------------------------------------------------- run info
    def run_info(self, final=False):
        info = {'tool': 'fishrig record', 'event': 'final' if final else 'update',
                'label': self.args.label, 'start_time': self.started, 'command': self.argv,
                'cwd': os.getcwd(), 'host': socket.gethostname(), 'python': platform.python_version(),
                'git': self.git, 'storage': self.args.storage, 'use_sim_time': self.args.use_sim_time,
                'ros_distro': os.environ.get('ROS_DISTRO', 'jazzy'),
                'ros_domain_id': os.environ.get('ROS_DOMAIN_ID', '0'), 'namespace': self.namespace,
                'rmw_implementation': os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp (default)'),
                'topics': {t: s['type'] for t, s in self.subs.items()},
                'skipped_topics': self.skipped, 'type_hash_mismatches': self.mismatched,
                'parameters': self.params}
        if self.args.lockstep:
            info['lockstep_steps_seen_twice'] = getattr(self, 'lockstep_duplicates', 0)
        if final:
            info['end_time'] = dt.datetime.now(dt.timezone.utc).isoformat()
        return info

    def _write_run_info(self, event):
        info = self.run_info()
        info['event'] = event
        String = bagio.project_typestore().types['std_msgs/msg/String']
        self._put(self.run_info_topic,
                  self.writer.store.serialize_cdr(String(data=json.dumps(info)), 'std_msgs/msg/String'))

    def _put(self, topic, data):
        """Queue one message for the bag, stamped with ROS time (sim time with --use-sim-time).

        With --use-sim-time and no /clock received yet, ROS time is 0. Stamping those messages with
        wall time (about 1.8e18 ns) would sort them after everything stamped in sim time once /clock
        arrives, so they are held and stamped with the first sim time seen: order is kept, nothing
        is lost. Without sim time, a clock at 0 cannot happen; wall time is the safe fallback."""
        try:
            ns = self.get_clock().now().nanoseconds
        except Exception:   # clock unusable after shutdown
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

    # ---------------------------------------------------------------- strict lockstep
    def _setup_lockstep(self):
        """Participant 'record' of fish_sim's strict lockstep: every agent/step (and every boundary the
        agent answered with lockstep/done instead) is answered with lockstep/done from 'record' once
        it is in the bag file (handed to the kernel: ``BagWriter.write_through``), so the clock never
        runs ahead of the recorder and an answered step survives the recorder's SIGKILL. agent/step is
        subscribed at once (not at discovery: the first steps would be lost) and transient local: a
        restarted recorder gets the step of the boundary the clock holds at, and answers it; steps
        its predecessor recorded already (``args.recorded_until``), and a boundary stepped again by a
        restarted agent, are recorded once."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.serialization import deserialize_message

        from fish_core.timing import stamp_to_ns
        from fish_msgs.msg import AgentStep, LockstepDone
        self._deserialize, self._stamp_ns, self._AgentStep = deserialize_message, stamp_to_ns, AgentStep
        self._Done = LockstepDone
        reliable, latched = ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL
        handshake = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=reliable,
                               durability=latched)
        self._done_pub = self.create_publisher(LockstepDone, topics.LOCKSTEP_DONE, handshake)
        step_topic = self.resolve_topic_name(topics.AGENT_STEP)
        offer = {'history': 'keep_last', 'depth': 10, 'reliability': 'reliable',
                 'durability': 'transient_local'}       # what q_agent offers in strict lockstep
        self.thread.call(self.writer.add_topic, step_topic, 'fish_msgs/msg/AgentStep', [offer])
        qos = {**offer, 'depth': self.args.queue_depth}
        profile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=qos['depth'], reliability=reliable,
                             durability=latched)
        sub = self.create_subscription(AgentStep, step_topic, self._on_lockstep_step, profile, raw=True)
        self.subs[step_topic] = {'type': 'fish_msgs/msg/AgentStep', 'sub': sub, 'qos': qos,
                                 'publisher_hashes': []}
        self.create_subscription(LockstepDone, topics.LOCKSTEP_DONE, self._on_lockstep_done, handshake)
        self.lockstep_duplicates = 0
        self._last_step_ns = self.args.recorded_until       # the last step in the bag (--append)
        self._answer(0)                   # ready (a restarted recorder: harmless, the clock is further)
        print(f'record: strict lockstep participant \'record\' on {step_topic}', flush=True)

    def _answer(self, ns):
        done = self._Done(participant='record')
        done.header.stamp.sec, done.header.stamp.nanosec = divmod(int(ns), 1_000_000_000)
        self._done_pub.publish(done)

    def _on_lockstep_step(self, data):
        try:
            ns = self._stamp_ns(self._deserialize(data, self._AgentStep).header.stamp)
        except Exception:   # undecodable: recorded as it came, the clock is not answered for it
            self._put(self.resolve_topic_name(topics.AGENT_STEP), data)
            return
        # steps come in boundary order (the clock waits for this answer): one at a boundary already
        # recorded is the agent's history sent again to a restarted recorder, or a restarted agent
        # stepping again on the boundary it died at (the display kept its first answer)
        if self._last_step_ns is not None and ns <= self._last_step_ns:
            self.lockstep_duplicates += 1
        else:
            self._last_step_ns = ns
            kill_point('record', 'saving', ns * 1e-9)
            self._put(self.resolve_topic_name(topics.AGENT_STEP), data)
            # in the file before it is answered: a SIGKILL after the answer cannot take the step with
            # it (queued only, it went when the agent's latched history went too: a double fault)
            self.thread.call(self.writer.write_through)
            kill_point('record', 'saved', ns * 1e-9)
        self._answer(ns)
        kill_point('record', 'published', ns * 1e-9)

    def _on_lockstep_done(self, msg):
        if msg.participant == 'agent':        # a boundary the agent could not step on: nothing to record
            self._answer(self._stamp_ns(msg.header.stamp))

    # ---------------------------------------------------------------- discovery
    def discover(self):
        for topic, types in self.get_topic_names_and_types():
            if topic in self.subs or topic == self.run_info_topic or topic in self.skipped:
                continue
            msgtype = types[0]
            if not select_topic(topic, msgtype, self.explicit, self.args.images, self.args.exclude,
                                self.namespace):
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
            if self.namespace and ns.rstrip('/') != self.namespace:
                continue            # another tank's node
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
        except Exception as err:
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
        except Exception as err:
            self.params[fqn] = {'_unavailable': str(err)}
        self._drop(fqn)
        self.param_dirty = True

    def _drop(self, fqn):
        job = self.pending.pop(fqn, None)
        if job:
            for c in job['clients']:
                self.destroy_client(c)

    def take_waiting(self) -> int:
        """Record every message already waiting in a reader (the executor takes one per cycle);
        returns how many."""
        from fish_node.drain import take_waiting
        taken = 0
        for entry in list(self.subs.values()):
            sub = entry['sub']
            while (got := take_waiting(sub)) is not None:
                sub.callback(got[0])
                taken += 1
        return taken

    def finish(self):
        for fqn in list(self.pending):
            self._drop(fqn)
        self._write_run_info('final')
        self._release_held(self.last_ns or time.time_ns(),
                           'no sim time ever came (is anything publishing /clock?); stamped with wall time')

