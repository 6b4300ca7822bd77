"""Supervision events on the graph (fishrig/events, std_msgs/String with one JSON object each): every
death, restart and give-up of a graph process, so the bags say when the run had a gap and why.

Published by tools/graph and tools/protocol (which also writes them into protocol.json), reliable and
transient local (depth 100), so a recorder that starts or restarts later still records them."""

from __future__ import annotations

import json

import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from fish_core import topics

EVENTS_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)


def event_text(ev: dict) -> str:
    return json.dumps({k: v for k, v in ev.items() if k != 'tail'} | {'tail': ev.get('tail', [])[-5:]})


class EventPublisher:
    """Its own rclpy context and node (tools/graph has no other ROS side); call it with an event."""

    def __init__(self, namespace=''):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, args=['fishrig_graph'])
        self.node = rclpy.create_node('fishrig_graph', namespace=namespace or '/', context=self.context)
        self.pub = self.node.create_publisher(String, topics.EVENTS, EVENTS_QOS)

    def __call__(self, ev: dict) -> None:
        self.pub.publish(String(data=event_text(ev)))

    def close(self):
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
