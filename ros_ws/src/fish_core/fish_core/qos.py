"""QoS profiles as plain dicts (no rclpy): what a recorder subscribes with to match every publisher,
and conversions to and from rosbags' Qos (the offered profiles stored with each topic of a bag).
Keys: history, depth, reliability, durability, deadline, lifespan, liveliness,
liveliness_lease_duration (times as (sec, nsec)), avoid_ros_namespace_conventions.
"""

from __future__ import annotations

from typing import Any

#: history depth of the writers of the loop's measurement and decision streams (centroids, agent
#: steps, actions, rewards): a reliable keep-last writer drops what a reader has not acknowledged once
#: its history is full, so a reader (a recorder on a loaded machine) may lag this many samples and
#: lose nothing
OUTPUT_DEPTH = 1000


def adapt_qos(offers: list[dict], depth: int = 1000) -> dict:
    """The subscription QoS that matches every publisher's offer, as rosbag2's recorder chooses it.

    offers: [{'reliability': 'reliable'|'best_effort', 'durability': 'transient_local'|'volatile', ...}]
    Reliable only if every publisher is reliable (a reliable reader never matches a best-effort
    writer); transient local only if every publisher offers it (else volatile, which matches all).
    """
    reliable = bool(offers) and all(o.get('reliability') == 'reliable' for o in offers)
    transient = bool(offers) and all(o.get('durability') == 'transient_local' for o in offers)
    return {'history': 'keep_last', 'depth': int(depth),
            'reliability': 'reliable' if reliable else 'best_effort',
            'durability': 'transient_local' if transient else 'volatile'}


def rosbags_qos(offer: dict) -> Any:
    """A rosbags Qos from a plain dict (names as in adapt_qos; times as (sec, nsec))."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    def enum(cls, name, default):
        try:
            return cls[str(name).upper()]
        except KeyError:
            return default

    def qtime(value):
        sec, nsec = value if value else (0, 0)
        return QosTime(int(sec), int(nsec))

    return Qos(history=enum(QosHistory, offer.get('history', 'keep_last'), QosHistory.UNKNOWN),
               depth=int(offer.get('depth', 0)),
               reliability=enum(QosReliability, offer.get('reliability'), QosReliability.UNKNOWN),
               durability=enum(QosDurability, offer.get('durability'), QosDurability.UNKNOWN),
               deadline=qtime(offer.get('deadline')), lifespan=qtime(offer.get('lifespan')),
               liveliness=enum(QosLiveliness, offer.get('liveliness', 'automatic'), QosLiveliness.UNKNOWN),
               liveliness_lease_duration=qtime(offer.get('liveliness_lease_duration')),
               avoid_ros_namespace_conventions=bool(offer.get('avoid_ros_namespace_conventions', False)))


def qos_dicts(offered: Any) -> list[dict]:
    """The offered QoS profiles stored with a topic (rosbags Qos list, or the YAML string of a
    salvaged MCAP channel / sqlite3 row) as plain dicts (keys as adapt_qos)."""
    if not offered:
        return []
    if isinstance(offered, str):
        from rosbags.rosbag2.metadata import parse_qos
        try:
            offered = parse_qos(offered)
        except Exception:   # unreadable profile: treated as unknown
            return []

    def name(value):
        return getattr(value, 'name', str(value)).lower()

    def dur(value):
        return (int(getattr(value, 'sec', 0)), int(getattr(value, 'nsec', 0)))

    return [{'history': name(q.history), 'depth': int(q.depth), 'reliability': name(q.reliability),
             'durability': name(q.durability), 'deadline': dur(q.deadline), 'lifespan': dur(q.lifespan),
             'liveliness': name(q.liveliness), 'liveliness_lease_duration': dur(q.liveliness_lease_duration),
             'avoid_ros_namespace_conventions': bool(q.avoid_ros_namespace_conventions)} for q in offered]
