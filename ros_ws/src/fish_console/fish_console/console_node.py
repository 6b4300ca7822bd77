"""console_node: the rig console's ROS side (thin): one tank's topics -> ConsoleState, frames -> the
page, and the port through which ``control.Controller`` reaches the graph's services.

The logic lives in plain modules (state, health, frames, overlay, calib, classify, qtable, control,
security, recording, server); this file declares the parameters, wires topics and service clients
(relative names of ``fish_core.topics`` resolved in the watched tank's namespace, so a console started
under ``--namespace tank1`` watches /tank1 and can switch to any other tank on the network), and runs
the web server's thread and the topic reader's thread.
"""

from __future__ import annotations

import fish_node.early  # noqa: F401 - first: a Ctrl-C during the imports below is a quiet stop

# isort: split

import json
import os
import sys
import threading
import time

import rclpy
from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import Log
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from std_msgs.msg import Float32, Float32MultiArray, String

from fish_core import topics
from fish_core.image import FrameError, image_to_bgr
from fish_core.paths import project_root
from fish_core.setup_files import BY_PARAM
from fish_core.timing import stamp_to_seconds
from fish_msgs.msg import AgentStep
from fish_msgs.srv import SetMode
from fish_node import InputGuard, Param, StartupError, declare_table, run

from . import frames
from .control import Controller
from .protocol_runs import ProtocolRuns
from .recording import Recorder
from .security import AccessPolicy, SecurityConfigError, resolve_token
from .server import ControlError, Hub, ServerThread, create_app
from .state import ConsoleState

TRACKER_NODE = 'fish_tracker'               # the node names the packages give their nodes
DISPLAY_NODE = 'virtual_fish_display'

PARAMETERS = (
    Param('host', '127.0.0.1', 'address the web server binds (anything but loopback needs a token)'),
    Param('port', 8080, 'TCP port of the web server (a busy port is refused at start)', lo=1, hi=65535),
    Param('token', '', "access token for control ('' = $FISHRIG_CONSOLE_TOKEN, else generated on "
          "loopback; 'generate' = always generate); read at start and then cleared, so it is never "
          'listed or recorded (setting it at run time changes nothing)', read_only=False),
    Param('allowed_origins', '', 'extra browser origins allowed, comma separated (e.g. http://rig-pc.lab:8080)'),
    Param('allowed_hosts', '', 'host names the console answers to besides the bind address, comma separated'),
    Param('namespace', '', "tank to watch first: its namespace ('' = the console's own)"),
    Param('preview_fps', 10.0, 'most camera/display frames sent to the pages per second', 'Hz (wall)',
          lo=0.5, hi=60.0),
    Param('preview_width', 640, 'camera and mask preview width (scaled down, never up)', 'px',
          lo=64, hi=4096),
    Param('display_preview_width', 480, 'display preview width', 'px', lo=64, hi=4096),
    Param('jpeg_quality', 75, 'JPEG quality of the previews', lo=10, hi=100),
    Param('calibration_file', '', "calibration YAML shown and written ('' = the tracker's calibration_file, "
          'else config/calibration.yaml)'),
    Param('background_file', '', "background PNG written ('' = the tracker's background_file)"),
    Param('lut_file', '', "classifier colour LUT written, the SVM model beside it as classifier_model.npz "
          "('' = the tracker's lut_file)"),
    Param('record_dir', 'runs/recordings', 'folder of recordings started from the page (relative: under '
          '$FISHRIG_ROOT)'),
    Param('protocol_config', '', "graph configuration the protocol runs started from the page attach to "
          "(tools/protocol --attach --config; tools/graph --console sets it); '' = no runs from the page"),
    Param('protocol_dir', 'config/protocol', 'folder of the protocol files the page offers (relative: under '
          '$FISHRIG_ROOT)'),
    Param('runs_dir', 'runs/console', 'folder the runs started from the page go to, one folder each '
          '(relative: under $FISHRIG_ROOT)'),
    Param('manage_tracker_debug', True, "switch the tracker's debug image on while a page shows the mask, "
          'off 5 s after'),
    Param('step_period', 0.0, "agent step period for the missed-boundary count (0 = the agent's "
          'step_period)', 's', lo=0.0, hi=3600.0),
)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
IMAGE_TOPICS = {'camera': topics.CAMERA_IMAGE, 'mask': topics.TRACKER_DEBUG_IMAGE,
                'display': topics.DISPLAY_IMAGE}
AGENT_PARAMS = ('checkpoint', 'q_table', 'step_period', 'num_cells', 'policy', 'policy_file')
TRACKER_PARAMS = ('threshold', 'opening_iterations', 'kernel_size', 'background_file', 'calibration_file',
                  'lut_file', 'debug')
POLL_PERIOD = 0.01      # s between takes of the busy topics: at most this much is added to a frame's way
IDLE_POLL_PERIOD = 0.05  # s between takes while no page is open (DDS reception times keep every figure)
HEALTH_PERIOD = 0.5     # s between takes of an image stream nobody looks at (its rate and liveness)


def _split(text):
    return [x.strip() for x in text.split(',') if x.strip()]


def logger_prefix(namespace):
    """The logger names of a tank's nodes start with this ('/tank1' -> 'tank1.', root -> '')."""
    ns = namespace.strip('/')
    return ns.replace('/', '.') + '.' if ns else ''


class ConsoleNode(Node):
    def __init__(self):
        super().__init__('fish_console')
        p = declare_table(self, PARAMETERS)
        self.p = p
        try:
            token, generated = resolve_token(p['host'], p['token'])
        except SecurityConfigError as err:
            raise StartupError(str(err)) from None
        # the secret is not left in a parameter: `ros2 param get` and tools/record (which stores every
        # node's parameters in the bag) would show it
        self.set_parameters([Parameter('token', value='')])
        self.policy = AccessPolicy(p['host'], p['port'], token, _split(p['allowed_origins']),
                                   _split(p['allowed_hosts']))
        try:
            self.tank = topics.normalize_namespace(p['namespace'] or self.get_namespace())
        except ValueError as err:
            raise StartupError(f'bad parameter namespace: {err}') from None
        self.guard = InputGuard(self.get_logger())
        self.state = ConsoleState(step_period=p['step_period'] or 1.0, clock=time.time)
        self.hub = Hub(self.state)
        self.throttles = {c: frames.FrameThrottle(p['preview_fps']) for c in frames.CHANNELS}
        self.raw_latest = {c: None for c in frames.CHANNELS}     # (serialized, wall) newest per channel
        self.seq = 0
        self.stop_event = threading.Event()
        self.pattern_info = None
        self.agent_params, self.tracker_params = {}, {}
        self._tanks = []
        self.subs, self.srv = [], {}
        self.next_tank = self.tank
        recorder = Recorder(p['record_dir'], use_sim_time=self.get_parameter('use_sim_time').value)
        self.controller = Controller(self.state, self, p, recorder)
        if p['protocol_config']:
            root = project_root()
            self.state.runs = ProtocolRuns(str(root / 'tools' / 'protocol'), p['protocol_config'],
                                           root / p['protocol_dir'], root / p['runs_dir'])
        self.create_subscription(Log, '/rosout', self._on_log, QoSProfile(depth=100))
        self._apply_tank()
        self.create_timer(0.2, self._housekeeping)
        self.create_timer(2.0, self._discover)
        # the busy topics (images, centroids, steps) are taken by a thread of their own from a node that
        # no executor spins: no executor work per message, only the newest image is ever copied
        self.poller = TopicPoller(self)
        self.poller.start()
        self.http = ServerThread(create_app(self.state, self.controller, self.policy, self.hub),
                                 p['host'], p['port'])
        try:
            self.http.start()
        except RuntimeError as err:
            self.stop_event.set()
            raise StartupError(f'bad parameter port: {err}') from None
        self.get_logger().info(
            f'console ready: {self.policy.url(with_token=False)} watching tank {self.tank or "/"} (control '
            f'token {"generated" if generated else "given"}: printed on stdout once, not logged)')
        # a generated token goes to the terminal only, never to /rosout (recorded in every bag); a given
        # one is known to whoever gave it (tools/graph prints the whole URL itself), so logs keep none
        url = self.policy.url(with_token=generated)
        print(f'console: open {url}' + ('' if generated else ' (with #token=<the token given>)'), flush=True)

    # --- the port of control.Controller ------------------------------------------------------------
    def tanks(self):
        return list(self._tanks)

    def switch_tank(self, ns):
        self.next_tank = topics.normalize_namespace(ns)

    def info(self, text):
        self.get_logger().info(text)

    def warning(self, text):
        self.get_logger().warning(text)

    def set_mode(self, mode, direction):
        res = self.call('set_mode', SetMode.Request(mode=mode, direction=direction), timeout=10.0, retries=0)
        if not res.success:
            raise ControlError(f'q_agent refused: {res.message}', 409)
        return res.message

    def set_params(self, node, values):
        client = {TRACKER_NODE: 'tracker_set', DISPLAY_NODE: 'display_set'}[node]
        req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                                for k, v in values.items()])
        res = self.call(client, req)
        bad = [r.reason for r in res.results if not r.successful]
        if bad:
            raise ControlError(f'{node} refused: {"; ".join(bad)}', 409)

    def send_params(self, node, values):
        client = self.srv[{TRACKER_NODE: 'tracker_set', DISPLAY_NODE: 'display_set'}[node]]
        if not client.service_is_ready():
            return False
        client.call_async(SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                                            for k, v in values.items()]))
        return True

    def decode(self, raw):
        msg = frames.parse_image_cdr(raw)
        return image_to_bgr(msg), stamp_to_seconds(msg.header.stamp)

    def camera_frame(self, after_wall=0.0, timeout=5.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            item = self.raw_latest['camera']
            if item is not None and item[1] > after_wall:
                try:
                    return self.decode(item[0])
                except FrameError as err:
                    raise ControlError(f'the camera frame cannot be used: {err}', 422) from None
            time.sleep(0.02)
        raise ControlError(f'no camera frame arrived ({topics.resolve(topics.CAMERA_IMAGE, self.tank)})', 504)

    def newest(self, channel):
        item = self.raw_latest.get(channel)
        if item is None:
            return None
        try:
            return self.decode(item[0])
        except FrameError:
            return None

    def pattern(self):
        return self.pattern_info

    # --- tank wiring (executor thread) -------------------------------------------------------------
    def topic(self, name):
        return topics.resolve(name, self.tank)

    def _apply_tank(self):
        ns, self.next_tank = self.next_tank, None
        for s in self.subs:
            self.destroy_subscription(s)
        for c in self.srv.values():
            self.destroy_client(c)
        self.tank = ns
        self.state.reset_tank(ns or '/', self.p['step_period'] or None)
        self.agent_params, self.tracker_params, self.pattern_info = {}, {}, None
        self.controller.forget_tank()
        t = self.topic
        self.subs = [
            self.create_subscription(String, t(topics.PROTOCOL_STATUS), self._on_status, LATCHED),
            self.create_subscription(String, t(topics.DISPLAY_CALIBRATION_PATTERN), self._on_pattern,
                                     LATCHED),
        ]
        self.srv = {
            'set_mode': self.create_client(SetMode, t(topics.SET_MODE_SERVICE)),
            'agent_get': self.create_client(GetParameters, t(f'{topics.AGENT_NODE}/get_parameters')),
            'tracker_get': self.create_client(GetParameters, t(f'{TRACKER_NODE}/get_parameters')),
            'tracker_set': self.create_client(SetParameters, t(f'{TRACKER_NODE}/set_parameters')),
            'display_set': self.create_client(SetParameters, t(f'{DISPLAY_NODE}/set_parameters')),
        }
        self.controller.load_calibration()

    def _housekeeping(self):
        if self.next_tank is not None:
            self._apply_tank()
        self.controller.housekeeping()

    def _discover(self):
        """Tanks (every namespace with an agent/step topic), the tank's nodes, and the agent's and the
        tracker's parameters (asked until they answer)."""
        tanks = {topics.split_namespace(name, topics.AGENT_STEP)
                 for name, _ in self.get_topic_names_and_types()}
        self._tanks = sorted((t or '/') for t in tanks if t is not None)
        names = {n for n, space in self.get_node_names_and_namespaces() if space.rstrip('/') == self.tank}
        self.state.set_nodes(names)
        self.state.set(tanks=self._tanks)
        if not self.agent_params and self.srv['agent_get'].service_is_ready():
            self._get_params_async('agent_get', AGENT_PARAMS, self._got_agent_params)
        if not self.tracker_params and self.srv['tracker_get'].service_is_ready():
            self._get_params_async('tracker_get', TRACKER_PARAMS, self._got_tracker_params)

    def _got_agent_params(self, values):
        self.agent_params = values
        if not self.p['step_period'] and values.get('step_period'):
            self.state.steps_health.period = float(values['step_period'])

    def _got_tracker_params(self, values):
        self.tracker_params = values
        self.state.set(tracker_params={k: values.get(k) for k in ('threshold', 'opening_iterations',
                                                                   'kernel_size', 'debug')},
                       tracker_files={k: values.get(k) or '' for k in BY_PARAM})
        if not self.p['calibration_file']:
            self.controller.load_calibration()

    def _get_params_async(self, client, names, done):
        future = self.srv[client].call_async(GetParameters.Request(names=list(names)))

        def finish(f):
            try:
                values = f.result().values
            except Exception:          # asked again at the next discovery
                return
            done({n: Parameter.from_parameter_msg(ParameterMsg(name=n, value=v)).value
                  for n, v in zip(names, values) if v.type != 0})
        future.add_done_callback(finish)

    def call(self, client_name, request, timeout=10.0, retries=2):
        """A service call from a web-server thread (the executor completes it: never call this from a
        callback, which would hold the executor until the timeout). Idempotent requests are
        sent again after a share of the timeout: Fast DDS can lose a response (ros2/ros2#1253), and a
        node busy drawing 50 frames a second (the display in sim-image) may answer late."""
        client = self.srv[client_name]
        if not client.wait_for_service(timeout_sec=2.0):
            raise ControlError(f'{client.srv_name} is not available (is that node running in tank '
                               f'{self.tank or "/"}?)', 503)
        for _ in range(retries + 1):
            done = threading.Event()
            future = client.call_async(request)
            future.add_done_callback(lambda _f: done.set())
            if done.wait(timeout / (retries + 1)):
                return future.result()
            client.remove_pending_request(future)
        raise ControlError(f'{client.srv_name} did not answer within {timeout:g} s', 504)

    # --- topic callbacks ---------------------------------------------------------------------------
    def _on_status(self, msg):
        self.state.on_protocol(msg.data)
        if isinstance(self.state.protocol, dict) and 'error' in self.state.protocol:
            self.guard.reject(topics.PROTOCOL_STATUS, self.state.protocol['error'])

    def _on_pattern(self, msg):
        try:
            info = json.loads(msg.data)
        except ValueError as err:
            self.guard.reject(topics.DISPLAY_CALIBRATION_PATTERN, f'not JSON: {err}')
            return
        if not isinstance(info, dict):
            self.guard.reject(topics.DISPLAY_CALIBRATION_PATTERN, 'not a JSON object')
            return
        self.pattern_info = info
        self.state.set(pattern='aruco' if info.get('shown') else 'none')

    def _on_log(self, msg):
        prefix = logger_prefix(self.tank)
        if not msg.name.startswith(prefix) or '.' in msg.name[len(prefix):]:
            return                     # another tank's node (or a nested logger)
        level = msg.level
        level = level[0] if isinstance(level, (bytes, bytearray)) else int(level)   # rosidl `byte`
        self.state.on_log(level, msg.name, msg.msg, stamp_to_seconds(msg.stamp))

    def encode(self, channel, data, recv):
        """One frame to the pages that want it (the poller calls it when the channel's throttle allows)."""
        widths = {'camera': self.p['preview_width'], 'mask': self.p['preview_width'],
                  'display': self.p['display_preview_width']}
        try:
            msg = frames.parse_image_cdr(data)
            img = image_to_bgr(msg)
        except FrameError as err:      # a bad frame must not end the live view
            self.guard.reject(IMAGE_TOPICS[channel], err, 'frame not shown')
            return
        self.seq += 1
        packet = frames.make_packet(channel, img, stamp_to_seconds(msg.header.stamp), recv, self.seq,
                                    widths[channel], self.p['jpeg_quality'])
        self.state.on_frame_size(channel, msg.width, msg.height)
        self.hub.publish_frame(channel, packet)

    def close(self):
        self.stop_event.set()
        self.poller.join(2.0)
        self.controller.close()
        self.http.stop()


class TopicPoller(threading.Thread):
    """Takes the busy topics of the watched tank from a node that no executor spins.

    Images: a best-effort reader of depth 1 (sensor-data QoS, as their publishers) keeps only the newest
    sample inside DDS; it is taken when needed, so a frame that would never be shown is never copied
    into Python, and the publisher's sequence number counts what was published. Centroids, steps and
    rewards: reliable readers (depth 100) drained every POLL_PERIOD; each message's DDS reception time
    is used for rates and the step latency, so batching changes no figure. tracker/debug_image and
    display/image are subscribed only while a page shows them."""

    def __init__(self, console):
        super().__init__(name='console-topics', daemon=True)
        self.c = console
        self.node = Node('fish_console_topics', namespace=console.get_namespace())
        self.tank = None
        self.subs, self.images, self.last_seq, self.last_take = {}, {}, {}, {}

    def _rebuild(self):
        for sub in list(self.subs.values()) + list(self.images.values()):
            self.node.destroy_subscription(sub)
        self.subs, self.images, self.last_seq = {}, {}, {}
        self.tank = self.c.tank
        deep = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        for name, typ in ((topics.SCHOOL_CENTROID, PointStamped), (topics.VIRTUAL_CENTROID, PointStamped),
                          (topics.AGENT_STEP, AgentStep), (topics.AGENT_REWARD, Float32),
                          (topics.AGENT_POLICY, Float32MultiArray)):
            self.subs[name] = self.node.create_subscription(typ, self.c.topic(name), lambda m: None, deep)

    def _image_subs(self):
        newest = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
        wanted = self.c.controller.wanted
        for ch, name in IMAGE_TOPICS.items():
            want = ch == 'camera' or ch in wanted
            if want and ch not in self.images:
                self.images[ch] = self.node.create_subscription(Image, self.c.topic(name), lambda m: None,
                                                                newest, raw=True)
                self.last_seq.pop(ch, None)
            elif not want and ch in self.images:
                self.node.destroy_subscription(self.images.pop(ch))
                self.c.state.forget(name)

    @staticmethod
    def _take(sub):
        with sub.handle:
            return sub.handle.take_message(sub.msg_type, sub.raw)

    def _drain_small(self):
        st = self.c.state
        for name, sub in self.subs.items():
            while (got := self._take(sub)) is not None:
                m, info = got
                recv = info['received_timestamp'] * 1e-9
                if name == topics.AGENT_STEP:
                    st.on_step(m, now=recv)
                elif name == topics.AGENT_REWARD:
                    st.on_reward(m.data, now=recv)
                elif name == topics.AGENT_POLICY:
                    st.on_policy(m)
                elif name == topics.SCHOOL_CENTROID:
                    st.on_centroid(m.point.x, m.point.y, stamp_to_seconds(m.header.stamp), now=recv)
                else:
                    st.on_virtual(m.point.x, m.point.y, stamp_to_seconds(m.header.stamp), now=recv)

    def _take_images(self):
        """A stream's newest image is taken only when it is needed: its preview frame is due, a
        background capture or a calibration is collecting frames, or every HEALTH_PERIOD for the rates
        (the publisher's sequence number counts the frames in between)."""
        c, ctl = self.c, self.c.controller
        now = time.monotonic()
        for ch, sub in self.images.items():
            preview = ch in ctl.wanted and c.throttles[ch].due(now)
            collecting = ch == 'camera' and (ctl.captures or ctl.frame_waiters)
            if not (preview or collecting or now - self.last_take.get(ch, 0.0) >= HEALTH_PERIOD):
                continue
            got = self._take(sub)
            if got is None:
                continue
            self.last_take[ch] = now
            data, info = got
            recv = info['received_timestamp'] * 1e-9
            seq = info.get('publication_sequence_number')
            prev = self.last_seq.get(ch)
            published = 1 if prev is None or seq is None or seq <= prev else seq - prev
            if seq is not None:
                self.last_seq[ch] = seq
            c.state.on_message(IMAGE_TOPICS[ch], now=recv, count=published)
            c.raw_latest[ch] = (data, recv)
            if ch == 'camera':
                for cap in list(ctl.captures):
                    cap.offer(data, published)
            if preview and c.throttles[ch].take(now):
                c.encode(ch, data, recv)

    def run(self):
        while not self.c.stop_event.is_set():
            t0 = time.monotonic()
            try:
                if self.tank != self.c.tank or not self.subs:
                    self._rebuild()
                self._image_subs()
                self._drain_small()
                self._take_images()
            except Exception as err:     # shutting down, or one bad message: go on
                if self.c.stop_event.is_set() or not rclpy.ok():
                    break
                self.c.guard.reject('console topics', err, 'message not used')
            period = POLL_PERIOD if self.c.hub.n_clients() else IDLE_POLL_PERIOD
            self.c.stop_event.wait(max(0.0, period - (time.monotonic() - t0)))
        try:
            self.node.destroy_node()
        except Exception:                # the context may be gone already
            pass


def lower_priority(environ=os.environ):
    """The console must never take CPU from the loop: it runs at nice 10 ($FISHRIG_CONSOLE_NICE; 0 = as
    started). Done before rclpy.init, so every thread (DDS, web server, encoder) inherits it."""
    try:
        inc = int(environ.get('FISHRIG_CONSOLE_NICE', '10'))
    except ValueError:
        inc = 10
    if inc > 0:
        try:
            os.nice(inc)
        except OSError:
            pass
    return inc


def main(args=None):
    lower_priority()
    import cv2
    cv2.setNumThreads(1)      # one encoder thread is plenty; OpenCV's pool would compete with the loop
    return run(ConsoleNode, 'fish_console')


if __name__ == '__main__':
    sys.exit(main())
