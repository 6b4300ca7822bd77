"""Foxglove live: every topic of the graph over the Foxglove WebSocket protocol (foxglove-sdk).

Channels carry the ROS 2 message definition as schema (encoding ros2msg, the full concatenated
definition rosbag2 stores in its bags) and the CDR bytes as received (raw subscriptions: nothing is
deserialised or re-serialised). A topic is subscribed in ROS only while a Foxglove client subscribes
to it; images are throttled. See the package README for parameters and the token rule.
"""

from __future__ import annotations

import fish_node.early  # noqa: F401 - first: a Ctrl-C during the imports below is a quiet stop

# isort: split

import queue
import re
import sys

from rclpy.node import Node

from fish_core.interfaces import ensure_type, msgdef_and_hash, project_typestore
from fish_core.qos import adapt_qos
from fish_node import Param, StartupError, declare_table, run
from fish_node.messages import message_class

from . import gate

CDR = 'cdr'


PARAMETERS = (
    Param('address', '127.0.0.1', 'address to listen on; anything but loopback needs an access token'),
    Param('port', 8765, 'TCP port of ws://ADDRESS:PORT (0 = any free port)', lo=0, hi=65535),
    Param('token_file', '', f'file whose first line is the access token (else ${gate.TOKEN_ENV}); required '
          'for a non-loopback address, optional otherwise'),
    Param('image_max_rate', 5.0, 'at most this many messages per wall second per image topic (sensor_msgs '
          'Image/CompressedImage; 0 = no limit)', 'Hz', lo=0.0, hi=1000.0),
    Param('discovery_period', 1.0, 'wall seconds between looks for new topics', 's', lo=0.05, hi=60.0),
    Param('exclude', '', "regular expression of topics not to serve ('' = none)"),
    Param('legacy_subprotocol', False, 'also accept clients that offer only the old subprotocol name '
          'foxglove.websocket.v1 (through the relay; foxglove-sdk itself speaks foxglove.sdk.v1)'),
    Param('message_backlog', 256, 'messages buffered per client before the oldest is dropped',
          lo=16, hi=100_000),
)


class FoxgloveNode(Node):
    def __init__(self):
        super().__init__('foxglove')
        p = declare_table(self, PARAMETERS)
        self.address, self.port = p['address'], p['port']
        token_file, legacy = p['token_file'], p['legacy_subprotocol']
        self.image_rate, self.discovery_period = p['image_max_rate'], p['discovery_period']
        self.exclude, self.backlog = p['exclude'], p['message_backlog']
        if self.exclude:
            try:
                re.compile(self.exclude)
            except re.error as err:
                raise StartupError(f'bad parameter exclude: {err}') from None
        try:
            token = gate.read_token(token_file)
            gated = gate.check_bind(self.address, token) or legacy
        except gate.ConfigError as err:
            raise StartupError(str(err)) from None

        import foxglove
        from foxglove.websocket import Capability
        self.foxglove = foxglove
        self.fg_context = foxglove.Context()
        self.requests = queue.SimpleQueue()      # ('sub'|'unsub', topic) from the SDK's thread
        self.use_sim_time = self.get_parameter('use_sim_time').value
        caps = [Capability.Time] if self.use_sim_time else []
        listener = _Listener(self)
        self.server = foxglove.start_server(
            name='fishrig', host='127.0.0.1', port=0 if gated else self.port, capabilities=caps,
            server_listener=listener, supported_encodings=[CDR], context=self.fg_context,
            message_backlog_size=self.backlog)
        self.gate = None
        url_port = self.server.port
        if gated:
            self.gate = gate.TokenGate(self.address, self.port, self.server.port, token,
                                       log=lambda m: self.get_logger().warning(m))
            url_port = self.gate.start()
        self.channels = {}          # topic -> {'channel', 'type', 'sub', 'clients', 'seen'}
        self.skipped = {}
        self.throttle = gate.Throttle(self.image_rate)
        self.wake = self.create_guard_condition(self._serve_requests)
        from rclpy.clock import Clock, ClockType
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(self.discovery_period, self.discover, clock=steady)
        if self.use_sim_time:
            self.create_timer(0.1, self._broadcast_time, clock=steady)
        self.discover()
        where = f'ws://{self.address}:{url_port}' + ('/?token=...' if token else '')
        # one line on stdout that scripts and tests wait for (the log line may be buffered elsewhere)
        print(f'foxglove: serving {where} (foxglove-sdk {_sdk_version()}, '
              f'images at most {self.image_rate:g}/s, {"sim" if self.use_sim_time else "wall"} time)',
              flush=True)
        self.get_logger().info(f'serving {where}')

    # ------------------------------------------------------------------ discovery
    def discover(self):
        present = set()
        for topic, types in self.get_topic_names_and_types():
            if self.exclude and re.search(self.exclude, topic):
                continue
            if not self.count_publishers(topic):
                continue
            present.add(topic)
            if topic in self.channels or topic in self.skipped:
                continue
            self._advertise(topic, types[0])
        for topic in [t for t in self.channels if t not in present]:
            self._unadvertise(topic)

    def _advertise(self, topic, msgtype):
        store = project_typestore()
        try:
            message_class(msgtype)
            if not ensure_type(store, msgtype):
                raise LookupError('no .msg definition found')
            msgdef, _ = msgdef_and_hash(store, msgtype)
        except (ImportError, AttributeError, ValueError, LookupError) as err:
            self.skipped[topic] = str(err)
            self.get_logger().warning(f'not serving {topic} [{msgtype}]: {err}')
            return
        schema = self.foxglove.Schema(name=msgtype, encoding='ros2msg', data=msgdef.encode())
        channel = self.foxglove.Channel(topic, schema=schema, message_encoding=CDR, context=self.fg_context)
        self.channels[topic] = {'channel': channel, 'type': msgtype, 'sub': None, 'clients': 0}

    def _unadvertise(self, topic):
        entry = self.channels.pop(topic)
        if entry['sub'] is not None:
            self.destroy_subscription(entry['sub'])
        entry['channel'].close()

    # ------------------------------------------------------------------ client subscriptions
    def request(self, kind, topic):
        """Called from the SDK's thread: hand the change to the ROS thread."""
        self.requests.put((kind, topic))
        self.wake.trigger()

    def _serve_requests(self):
        while True:
            try:
                kind, topic = self.requests.get_nowait()
            except queue.Empty:
                return
            entry = self.channels.get(topic)
            if entry is None:
                continue
            entry['clients'] += 1 if kind == 'sub' else -1
            if entry['clients'] > 0 and entry['sub'] is None:
                entry['sub'] = self._subscribe(topic, entry)
            elif entry['clients'] <= 0 and entry['sub'] is not None:
                entry['clients'] = 0
                self.destroy_subscription(entry['sub'])
                entry['sub'] = None

    def _subscribe(self, topic, entry):
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        offers = [{'reliability': _policy(p.qos_profile.reliability),
                   'durability': _policy(p.qos_profile.durability)}
                  for p in self.get_publishers_info_by_topic(topic)]
        q = adapt_qos(offers, depth=10)
        profile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=q['depth'],
                             reliability=ReliabilityPolicy.RELIABLE if q['reliability'] == 'reliable'
                             else ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL
                             if q['durability'] == 'transient_local' else DurabilityPolicy.VOLATILE)
        channel = entry['channel']
        throttled = entry['type'] in gate.IMAGE_TYPES

        def forward(data, topic=topic):
            if throttled and not self.throttle.allow(topic):
                return
            channel.log(data, log_time=self.get_clock().now().nanoseconds)
        return self.create_subscription(message_class(entry['type']), topic, forward, profile, raw=True)

    def _broadcast_time(self):
        ns = self.get_clock().now().nanoseconds
        if ns > 0:
            self.server.broadcast_time(ns)

    def close(self):
        if self.gate is not None:
            self.gate.stop()
        self.server.stop()


def _policy(p):
    return getattr(p, 'name', str(p)).lower()


def _sdk_version():
    try:
        from importlib.metadata import version
        return version('foxglove-sdk')
    except Exception:
        return '?'


class _Listener:
    """foxglove.ServerListener: client (un)subscriptions become ROS (un)subscriptions."""

    def __init__(self, node):
        self.node = node

    def on_subscribe(self, client, channel):
        self.node.request('sub', channel.topic)

    def on_unsubscribe(self, client, channel):
        self.node.request('unsub', channel.topic)


def main(args=None):
    return run(FoxgloveNode, 'foxglove')


if __name__ == '__main__':
    sys.exit(main())
