"""fish_node.drain: a burst of messages is handled in one executor cycle, in order, over real DDS."""

import time

from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int32

from fish_node import create_draining_subscription

QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)


def _burst_then_one_cycle(node, make_subscription, topic):
    got = []
    sub = make_subscription(node, Int32, topic, lambda m: got.append(m.data), QOS)
    pub = node.create_publisher(Int32, topic, QOS)
    deadline = time.monotonic() + 10.0
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    for i in range(20):
        pub.publish(Int32(data=i))
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    time.sleep(0.2)     # intra-process delivery is synchronous; a margin for the reader's listener
    executor.spin_once(timeout_sec=5.0)
    executor.remove_node(node)
    node.destroy_subscription(sub)
    node.destroy_publisher(pub)
    return got


def test_a_draining_subscription_takes_the_whole_burst_in_one_callback(rclpy_node):
    got = _burst_then_one_cycle(rclpy_node, create_draining_subscription, 'drain_burst')
    assert got == list(range(20))


def test_a_plain_subscription_takes_one_message_per_cycle(rclpy_node):
    # the executor behaviour the drain is for: if rclpy ever takes a burst by itself, the drain is moot
    def plain(node, msg_type, topic, callback, qos):
        return node.create_subscription(msg_type, topic, callback, qos)
    got = _burst_then_one_cycle(rclpy_node, plain, 'plain_burst')
    assert got == [0]
