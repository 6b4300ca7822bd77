"""A scripted environment for graph tests of the q_agent node: an rclpy node in the test process that
publishes /clock, /school/centroid and /virtual/centroid frame by frame (sim time under the test's
control) and collects /agent/action, /agent/step and /agent/reward."""

import math
import time

from helpers.graph import call_service, spin_until

FRAME = 0.1     # s of sim time per camera frame (10 fps)


class ScriptedEnv:
    def __init__(self, node):
        from geometry_msgs.msg import PointStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float32, Int8

        from fish_msgs.msg import AgentStep
        from fish_msgs.srv import SetMode

        self.node = node
        self.PointStamped = PointStamped
        self.Clock = Clock
        self.SetMode = SetMode
        rel = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.pub_clock = node.create_publisher(Clock, '/clock', 10)
        self.pub_school = node.create_publisher(PointStamped, '/school/centroid', rel)
        self.pub_virtual = node.create_publisher(PointStamped, '/virtual/centroid', rel)
        self.steps, self.actions, self.rewards = [], [], []
        node.create_subscription(AgentStep, '/agent/step', self.steps.append, rel)
        node.create_subscription(Int8, '/agent/action', lambda m: self.actions.append(m.data), rel)
        node.create_subscription(Float32, '/agent/reward', lambda m: self.rewards.append(m.data), rel)
        self.client = node.create_client(SetMode, '/q_agent/set_mode')
        self.frame = 0
        self.x_of = lambda t: 0.5 + 0.4 * math.sin(t / 3.0)
        self.xv_of = lambda t: 0.5 + 0.3 * math.cos(t / 2.0)

    @property
    def t(self):
        return self.frame * FRAME

    def wait_connected(self, timeout=20.0):
        ok = spin_until(self.node, lambda: (
            self.node.count_subscribers('/school/centroid') >= 1
            and self.node.count_publishers('/agent/step') >= 1
            and self.client.service_is_ready()), timeout)
        assert ok, 'q_agent did not connect (subscriptions / service) in time'
        # publish the clock once so the agent's sim time is defined
        self.publish_clock()
        self.spin(0.5)          # and let the agent's service discover our client's response reader

    def publish_clock(self):
        from builtin_interfaces.msg import Time
        sec = int(self.frame * FRAME)
        nsec = int(round((self.frame * FRAME - sec) * 1e9))
        if nsec >= 10**9:
            sec, nsec = sec + 1, nsec - 10**9
        stamp = Time(sec=sec, nanosec=nsec)
        self.pub_clock.publish(self.Clock(clock=stamp))
        return stamp

    def spin(self, wall_seconds):
        import rclpy
        end = time.monotonic() + wall_seconds
        while time.monotonic() < end:
            rclpy.spin_once(self.node, timeout_sec=0.005)

    def _publish_point(self, pub, stamp, x, y):
        m = self.PointStamped()
        m.header.stamp = stamp
        m.header.frame_id = 'viewport'
        m.point.x, m.point.y = float(x), float(y)
        pub.publish(m)

    def run(self, sim_seconds, centroid=True, virtual=True, wall_per_frame=0.01):
        """Advance sim time by sim_seconds, frame by frame; returns the steps received meanwhile."""
        import rclpy
        n0 = len(self.steps)
        for _ in range(int(round(sim_seconds / FRAME))):
            stamp = self.publish_clock()
            t = self.t
            if virtual:
                self._publish_point(self.pub_virtual, stamp, self.xv_of(t), 0.5)
            if centroid:
                self._publish_point(self.pub_school, stamp, self.x_of(t), 0.4)
            end = time.monotonic() + wall_per_frame
            while True:
                rclpy.spin_once(self.node, timeout_sec=0.001)
                if time.monotonic() >= end:
                    break
            self.frame += 1
        # let the last step's messages arrive: until none has come for 0.3 s (a loaded machine
        # delays them; counted in the next run() they would start the next phase with a stale step)
        last, quiet_since = len(self.steps), time.monotonic()
        give_up = quiet_since + 5.0
        while time.monotonic() - quiet_since < 0.3 and time.monotonic() < give_up:
            rclpy.spin_once(self.node, timeout_sec=0.01)
            if len(self.steps) != last:
                last, quiet_since = len(self.steps), time.monotonic()
        return self.steps[n0:]

    def set_mode(self, mode='', direction=0, timeout=10.0):
        req = self.SetMode.Request(mode=mode, direction=direction)
        fut = self.client.call_async(req)
        assert spin_until(self.node, fut.done, timeout), 'set_mode service did not answer'
        return fut.result()

    def set_params(self, **values):
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        cli = self.node.create_client(SetParameters, '/q_agent/set_parameters')
        assert cli.wait_for_service(timeout_sec=10.0)
        req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                                for k, v in values.items()])
        res = call_service(self.node, cli, req, timeout=10.0)
        assert res is not None, 'set_parameters did not answer'
        self.node.destroy_client(cli)
        return res.results


def agent_params(**kw):
    p = {'use_sim_time': True, 'seed': 1, 'log_every': 0}
    p.update(kw)
    return p
