"""The agent's step record on agent/step: fish_msgs/msg/AgentStep's fields in one table, and the one
pair of conversions, record -> message (:func:`to_message`) and message -> values (:func:`from_message`).

Messages are duck-typed (an rclpy message, a rosbags-decoded one, anything with the fields), like
``timing``'s stamps, so this module needs no message package and no rclpy. The agent's core fills a
``q_agent.agent_core.StepRecord`` (every field named here, a few of its own); its node publishes it with
:func:`to_message`; the console, the golden run, the benchmarks and the tests read steps with
:func:`from_message` and take their columns from :data:`FIELDS`. tests/foundation/test_messages.py
checks :data:`FIELD_TYPES` against AgentStep.msg and the generated class.
"""

from __future__ import annotations

from typing import Any

from . import timing

#: AgentStep's fields after its header, in the message's order, with their ROS types
FIELD_TYPES = (
    ('step', 'uint64'),
    ('episode_step', 'uint64'),
    ('mode', 'string'),
    ('direction', 'int8'),
    ('num_cells', 'uint8'),
    ('w_real', 'int8'),
    ('w_virtual', 'int8'),
    ('action', 'int8'),
    ('action_absolute', 'int8'),
    ('w_target', 'int8'),
    ('x_target', 'double'),
    ('y_target', 'double'),
    ('reward', 'float'),
    ('epsilon', 'float'),
    ('learned', 'boolean'),
    ('x_real', 'double'),
    ('y_real', 'double'),
    ('x_virtual', 'double'),
    ('y_virtual', 'double'),
    ('q_max', 'double'),
)
FIELDS = tuple(name for name, _ in FIELD_TYPES)
FRAME_ID = 'viewport'
# floats and the flag are converted (numpy values from the core); integers and the mode go in as they
# are, so the message's setters still refuse a core that computed a float cell or an int8 out of range
_AS_SENT = {'double': float, 'float': float, 'boolean': bool}
_CONVERT = tuple((name, _AS_SENT.get(kind)) for name, kind in FIELD_TYPES)


def to_message(record: Any, msg: Any, stamp: Any = None) -> Any:
    """Fill ``msg`` (a fresh fish_msgs/msg/AgentStep) from ``record`` (anything with :data:`FIELDS`
    and ``stamp`` in seconds); returns ``msg``. The header's stamp is ``stamp`` (the centroid's, a
    builtin_interfaces/Time) unless that is missing or zero, then the record's own."""
    for name, convert in _CONVERT:
        value = getattr(record, name)
        setattr(msg, name, value if convert is None else convert(value))
    if stamp is not None and (stamp.sec or stamp.nanosec):
        msg.header.stamp = stamp
    else:
        ns = int(record.stamp * 1e9)      # truncated, as rclpy.time.Time(nanoseconds=...) was given
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, timing.NS_PER_S)
    msg.header.frame_id = FRAME_ID
    return msg


def from_message(msg: Any) -> dict:
    """{field: value} of an AgentStep's :data:`FIELDS`, in the message's order (the header apart)."""
    return {name: getattr(msg, name) for name in FIELDS}
