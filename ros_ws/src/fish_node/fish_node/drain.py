"""Subscriptions whose callback also takes every message already waiting behind the first one.

rclpy's executor takes ONE message per subscription per wait-set cycle, and each cycle rebuilds the
node's whole wait set in Python (the heaviest cost of a busy node). A topic that comes in bursts
(strict lockstep publishes a step's ten ticks back to back) then costs one cycle per message. A
draining subscription handles the burst in one cycle, in the order it was received.
"""

from __future__ import annotations


def take_waiting(subscription):
    """(message, message info) of the next message already waiting in ``subscription``'s reader (raw
    bytes for a raw subscription), or None when there is none. Never blocks."""
    with subscription.handle:
        return subscription.handle.take_message(subscription.msg_type, subscription.raw)


def create_draining_subscription(node, msg_type, topic, callback, qos, **kwargs):
    """``node.create_subscription`` whose ``callback(msg)`` runs for the message the executor took and
    then for each one already waiting, before the executor's next cycle."""
    created = []

    def on_message(msg):
        while True:
            callback(msg)
            got = take_waiting(created[0])
            if got is None:
                return
            msg = got[0]

    created.append(node.create_subscription(msg_type, topic, on_message, qos, **kwargs))
    return created[0]
