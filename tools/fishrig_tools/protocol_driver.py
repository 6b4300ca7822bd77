"""The protocol's thin ROS side: one rclpy node that implements the runner's driver API.

It subscribes (raw) to the loop topics under the run's namespace, feeds them to the runner's
``PhaseRouting`` in the order they were published (whatever the executor's turn order), calls the
agent's ``q_agent/set_mode`` service and publishes ``protocol/status`` (std_msgs/String, JSON;
reliable, transient local, depth 1) for the console. Bag log time is the
graph's sim time; the runner waits for this node's clock before the first phase, and wall time is
never mixed in (it would sort ahead of every sim-time stamp of the same bag).
"""

from __future__ import annotations

import json
import time

import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.time import Time
from std_msgs.msg import String

from fish_core import topics
from fish_core.timing import stamp_to_ns
from fish_msgs.msg import AgentStep
from fish_msgs.srv import SetMode
from fish_node import sampled_clock
from fish_node.drain import take_waiting
from fish_node.executor import Spinner, chosen_executor
from fish_node.messages import message_class
from fish_node.stop import take_stop

from .cli import namespace_ros_args
from .phase_tracker import LAST
from .protocol_runner import PhaseRouting, ProtocolError


class RosDriver(Node):
    def __init__(self, namespace='', use_sim_time=True, strict=False):
        super().__init__('fishrig_protocol', namespace=namespace or '/')
        self.strict = strict
        self._sim_clock = None
        if use_sim_time and strict and sampled_clock.wanted():
            # strict lockstep: the clock is read when loop messages are routed, so the newest /clock is
            # sampled then (fish_node.sampled_clock), not taken on every tick by rclpy's time source
            self._sim_clock = sampled_clock.SampledClock(self)
        elif use_sim_time:
            self.set_parameters([Parameter('use_sim_time', Parameter.Type.BOOL, True)])
        self.use_sim_time = use_sim_time
        self.routing = PhaseRouting()
        self.client = self.create_client(SetMode, topics.SET_MODE_SERVICE)
        self.last_step = -1
        self.last_step_wall = None
        self.steps_seen = 0
        self.last_ns = 0
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self._step_topic = self.resolve_topic_name(topics.AGENT_STEP)
        self._loop_subs = []
        for topic, msgtype in topics.LOOP_TOPICS.items():
            resolved = self.resolve_topic_name(topic)
            sub = self.create_subscription(message_class(msgtype), topic,
                                           lambda d, info, t=resolved: self._on_loop(t, d, info), qos,
                                           raw=True)
            self._loop_subs.append((resolved, sub))
        status_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.status_pub = self.create_publisher(String, topics.PROTOCOL_STATUS, status_qos)
        if strict:
            from fish_msgs.msg import LockstepDone
            self._Done = LockstepDone
            handshake = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                                   durability=DurabilityPolicy.TRANSIENT_LOCAL)
            self.done_pub = self.create_publisher(LockstepDone, topics.LOCKSTEP_DONE, handshake)
            # a boundary the agent could not step on (it said so on lockstep/done) is answered too
            self.create_subscription(LockstepDone, topics.LOCKSTEP_DONE, self._on_done, handshake)
            # the boundary whose lockstep/done is held back (None: the clock's now)
            self._held = None
        from .events import EVENTS_QOS, event_text
        self._event_text = event_text
        self.events_pub = self.create_publisher(String, topics.EVENTS, EVENTS_QOS)
        # the nodes' executor (FISHRIG_EXECUTOR, fish_node.executor)
        self.spinner = Spinner(self, chosen_executor())

    def destroy_node(self):
        # the events executor keeps the node's entities in use until it is shut down (a destroyed
        # driver's topics stayed in the graph of the process that made it)
        self.spinner.release()
        if self._sim_clock is not None:
            self._sim_clock.destroy()
        super().destroy_node()

    def _now_ns(self):
        """This process's clock (ns): the graph's sim time (0 before its first /clock), or the wall clock."""
        if self._sim_clock is not None:
            return self._sim_clock.nanoseconds()
        return self.get_clock().now().nanoseconds

    # -- the driver API ----------------------------------------------------------------------------
    def clock_running(self):
        return not self.use_sim_time or self._now_ns() > 0

    def stamp_ns(self, ns=None):
        """The bag's log time now (``ns``: this process's clock, read already): the clock, never going
        back (a step's own stamp may be ahead of it); wall time before any sim time."""
        if ns is None:
            ns = self._now_ns()
        if ns > 0:
            self.last_ns = max(ns, self.last_ns)
            return self.last_ns
        return self.last_ns or time.time_ns()

    def spin(self, seconds):
        self.spinner.spin_for(seconds, check=_unwind_on_stop)

    def send_mode(self, mode, direction, switch_every, timeout):
        """Send SetMode (after waiting for the service) and return its future without waiting."""
        deadline = time.monotonic() + timeout
        while not self.client.service_is_ready():
            if time.monotonic() > deadline:
                raise ProtocolError(f'{self.resolve_service_name(topics.SET_MODE_SERVICE)} is not '
                                    'available (is q_agent running?)')
            self.spin(0.05)
        return self.client.call_async(SetMode.Request(mode=mode, direction=int(direction),
                                                      switch_every=int(switch_every)))

    def request_rest(self, timeout=5.0):
        """Put the agent back into no_stimulus (at the end of a run) and wait a little for the answer."""
        try:
            future = self.send_mode('no_stimulus', 0, -1, timeout)
        except ProtocolError:
            return
        end = time.monotonic() + timeout
        while not future.done() and time.monotonic() < end:
            self.spin(0.02)
        if not future.done():
            self.forget(future)

    def forget(self, future):
        self.client.remove_pending_request(future)

    def publish_status(self, status):
        self.status_pub.publish(String(data=json.dumps(status)))

    # -- callbacks ---------------------------------------------------------------------------------
    def release_boundary(self):
        """Strict lockstep: answer the held boundary (the next phase's mode is in), so the clock moves;
        before any step of this process that is the clock's own time: 0 at a fresh start (the sim waits
        to begin), the boundary a resumed sim publishes again after a restart."""
        done = self._Done(participant='protocol')
        done.header.stamp = (self._held if self._held is not None
                             else Time(nanoseconds=self._now_ns()).to_msg())
        self.done_pub.publish(done)

    def publish_event(self, ev):
        self.events_pub.publish(String(data=self._event_text(ev)))

    def _on_loop(self, topic, data, info):
        """A loop message: take every loop message waiting in DDS and route them all in the order
        they were published (source timestamps: one machine, one clock). The executor takes one
        message per topic per turn, so when this process fell behind, the 10 Hz centroids queued up
        behind the 1 Hz steps and a phase's bag could take centroids of the phase before it (the
        likely cause of 40 virtual centroids in a no_stimulus bag on a loaded CI machine)."""
        batch = [(info['source_timestamp'], topic, data)]
        for name, sub in self._loop_subs:
            while (got := take_waiting(sub)) is not None:
                batch.append((got[1]['source_timestamp'], name, got[0]))
        batch.sort(key=lambda item: item[0])        # stable: each topic keeps its own order
        # sim time: one read per batch (rclpy's sim clock cannot move inside a callback); the wall
        # clock (the rig) is read for each message
        now = self._now_ns() if self.use_sim_time else None
        for _, name, raw in batch:
            if name == self._step_topic:
                self._on_step(raw, now)
            else:
                self.routing.on_other(name, raw, self.stamp_ns(now))

    def _on_step(self, data, now):
        m = deserialize_message(data, AgentStep)
        self.last_step = int(m.step)
        self.last_step_wall = time.monotonic()
        self.steps_seen += 1
        # bag time is sim time; in strict lockstep a step can arrive before this node's first /clock
        self.last_ns = max(self.last_ns, stamp_to_ns(m.header.stamp))
        verdict = self.routing.on_step(m, data, self.stamp_ns(now))
        if self.strict:
            if verdict == LAST:
                self._held = m.header.stamp     # released when the next phase's mode is in
            else:
                done = self._Done(participant='protocol')
                done.header.stamp = m.header.stamp
                self.done_pub.publish(done)


    def _on_done(self, msg):
        if msg.participant == 'agent':
            done = self._Done(participant='protocol')
            done.header.stamp = msg.header.stamp
            self.done_pub.publish(done)


def _unwind_on_stop():
    if take_stop():         # Ctrl-C (fish_node.stop): unwind from here, a known point
        raise KeyboardInterrupt


def start(namespace='', strict=False, use_sim_time=True):
    """rclpy.init for this process (on the namespace's clock) and the driver node (on the wall clock
    for a graph that runs on it: the rig)."""
    from rclpy.signals import SignalHandlerOptions

    from fish_node.parameters import StartupError

    from .cli import UsageError
    try:
        chosen_executor()
    except StartupError as err:         # a bad FISHRIG_EXECUTOR: 'protocol: error: ...', exit 2
        raise UsageError(str(err)) from None
    # no rclpy signal handlers: Ctrl-C is fish_node.stop's (spin() unwinds); rclpy's would shut the
    # context down under a running phase (RCLError "context is invalid" instead of a clean stop)
    rclpy.init(args=['fishrig_protocol', '--ros-args', *namespace_ros_args(namespace)],
               signal_handler_options=SignalHandlerOptions.NO)
    return RosDriver(namespace, use_sim_time=use_sim_time, strict=strict)


def stop(driver):
    if driver is not None:
        driver.destroy_node()
    rclpy.try_shutdown()
