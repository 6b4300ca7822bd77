"""fish_sim output modes: what the sim publishes for each tick of the school.

An output is a class with ``__init__(node)`` (create its publishers/subscriptions; may raise
StartupError), ``publish(stamp, core)`` (called once per tick with the tick's builtin_interfaces/Time
and the SimCore; keep it lean: it runs rate x speedup times per wall second), ``republish()`` (send
the last message again, unchanged), ``ready(t, waited)`` (strict lockstep: whether tick t can be
published now; ``on_ready`` is set to a callable to call when that changes) and ``close()``.
Register new modes in OUTPUTS as 'module:Class' (imported on demand, so a mode's heavy imports cost
nothing to the others):

- ``centroid`` (here): school/centroid, geometry_msgs/PointStamped, frame_id "viewport", and beside it
  school/spread (geometry_msgs/Vector3Stamped, same stamp) when the school has one (the IBM's)
- ``image`` (fish_sim/image_output.py, class ImageOutput): camera/image_raw
"""

import importlib

from geometry_msgs.msg import PointStamped, Vector3Stamped

from fish_core import topics
from fish_core.qos import OUTPUT_DEPTH
from fish_node import StartupError

OUTPUTS = {
    'centroid': 'fish_sim.outputs:CentroidOutput',
    'image': 'fish_sim.image_output:ImageOutput',
}


class CentroidOutput:
    """The school's centroid itself, as the tracker would measure it (no camera, no tracker)."""

    def __init__(self, node):
        self.pub = node.create_publisher(PointStamped, topics.SCHOOL_CENTROID, OUTPUT_DEPTH)
        self.msg = PointStamped()
        self.msg.header.frame_id = 'viewport'
        # only a school with a spread (the IBM's) offers school/spread: an agent (policy ppo) that sees
        # a publisher in strict lockstep waits for each boundary's, and the centroid model has none
        self.spread_pub = (node.create_publisher(Vector3Stamped, topics.SCHOOL_SPREAD, OUTPUT_DEPTH)
                           if node.core.model.school_model != 'centroid' else None)
        self.spread_msg = Vector3Stamped()
        self.spread_msg.header.frame_id = 'viewport'
        self.spread_sent = False        # the school has a spread (the centroid model has none)

    def publish(self, stamp, core):
        m = self.msg
        m.header.stamp = stamp
        m.point.x, m.point.y = core.model.position
        self.pub.publish(m)
        spread = core.model.spread() if self.spread_pub is not None else None
        if spread is not None:
            s = self.spread_msg
            s.header.stamp = stamp
            s.vector.x, s.vector.y, s.vector.z = (float(v) for v in spread)
            self.spread_pub.publish(s)
            self.spread_sent = True

    def republish(self):
        """Send the last message again, unchanged (strict lockstep's resend of a boundary tick)."""
        self.pub.publish(self.msg)
        if self.spread_sent:
            self.spread_pub.publish(self.spread_msg)

    def ready(self, t, waited):
        """Strict lockstep: whether the tick at sim time t can be published now (always, here)."""
        return True

    def close(self):
        pass


def create_output(name, node):
    spec = OUTPUTS.get(name)
    if spec is None:
        raise StartupError(f"bad parameter output: {name!r} is not one of {', '.join(OUTPUTS)}")
    module_name, cls_name = spec.split(':')
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name != module_name:
            raise
        raise StartupError(f'bad parameter output: {name!r} is not available in this build '
                           f'({module_name} is missing)') from None
    return getattr(module, cls_name)(node)
