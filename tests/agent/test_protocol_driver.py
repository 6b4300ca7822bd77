"""The protocol's ROS driver over real DDS: loop messages reach the phase routing in the order they
were published, however far behind the driver is (a phase bag must not take another phase's
messages)."""

import time

import pytest
from geometry_msgs.msg import Point, PointStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

pytestmark = pytest.mark.timeout(60)


class RecordingRouting:
    """Stands in for PhaseRouting: keeps what the driver hands it, in order."""

    def __init__(self):
        self.seen = []

    def on_step(self, msg, data, stamp_ns):
        self.seen.append(('step', int(msg.step)))
        return 'ignored'

    def on_other(self, topic, data, stamp_ns):
        if topic.endswith('virtual/centroid'):
            self.seen.append(('virtual', int(round(deserialize_message(data, PointStamped).point.x * 1000))))
        return None


def test_a_driver_that_fell_behind_routes_the_backlog_in_publication_order(rclpy_node):
    from fish_msgs.msg import AgentStep
    from fishrig_tools.protocol_driver import RosDriver

    driver = RosDriver('', use_sim_time=False)
    routing = driver.routing = RecordingRouting()
    try:
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        step_pub = rclpy_node.create_publisher(AgentStep, '/agent/step', qos)
        virt_pub = rclpy_node.create_publisher(PointStamped, '/virtual/centroid', qos)
        deadline = time.monotonic() + 20
        while (step_pub.get_subscription_count() < 1 or virt_pub.get_subscription_count() < 1) \
                and time.monotonic() < deadline:
            driver.spin(0.05)
        assert step_pub.get_subscription_count() == 1 and virt_pub.get_subscription_count() == 1

        # the driver does not spin while this is published: a backlog of 10 centroids per step, as
        # the 10 Hz centroids and the 1 Hz steps of a run the driver cannot keep up with
        expected = []
        for step in range(4):
            for k in range(10):
                v = step * 10 + k
                virt_pub.publish(PointStamped(point=Point(x=v / 1000)))
                expected.append(('virtual', v))
            step_pub.publish(AgentStep(step=step))
            expected.append(('step', step))
        deadline = time.monotonic() + 20
        while len(routing.seen) < len(expected) and time.monotonic() < deadline:
            driver.spin(0.05)
        assert routing.seen == expected
    finally:
        driver.destroy_node()
