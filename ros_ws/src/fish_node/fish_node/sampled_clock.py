"""Sim time read when it is needed, not on every /clock: for a node that acts at moments other
messages bring (strict lockstep's agent and protocol driver, which act on the step boundaries).

rclpy's time source (``use_sim_time``) takes every /clock in the node's executor: in strict lockstep
ten messages a step, each a wake-up of the process's Python thread and a callback, for a time read
once or twice a step. A :class:`SampledClock` keeps the newest /clock in a reader of its own that no
executor serves (a hidden node of the same context: Fast DDS writes each message into its history of
one, keep last, as rclpy's time source does, and nothing runs in Python) and takes it when asked.
The value is the same definition as rclpy's sim clock, the newest /clock this process has received
(at least as fresh: nothing waits for an executor turn); 0 before the first one.
"""

from __future__ import annotations

import itertools
import os

from .drain import take_waiting

#: FISHRIG_SAMPLED_CLOCK=1 turns the sampled clock on; the default is rclpy's time source (every /clock
#: in a callback). Off by default: with it on, a strict graph on a quiet host ran so fast from its first
#: boundary that tools/soak's node, 2.4 s late to hear /clock, saw the suite's 0.1-sim-hour campaign
#: end before its faults came due (1 of 27 injected); bench/bench_strict.py --compare-env measures it
ENV = 'FISHRIG_SAMPLED_CLOCK'
_serial = itertools.count()


def wanted(environ=os.environ) -> bool:
    """Whether the nodes that can sample the clock do (``FISHRIG_SAMPLED_CLOCK=1``; default off)."""
    return environ.get(ENV, '').strip() == '1'


class SampledClock:
    """The newest /clock of ``node``'s graph (its remapped /clock), read on demand: ``seconds()``."""

    def __init__(self, node):
        import rclpy
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        topic = node.resolve_topic_name('/clock')       # the namespace's clock when /clock is remapped
        # hidden (a leading _), no parameters, no rosout, none of the process's arguments (its
        # parameter file and remaps are the node's own; the topic above is resolved already)
        self._reader = rclpy.create_node(f'_{node.get_name()}_clock_{next(_serial)}',
                                         namespace=node.get_namespace(), context=node.context,
                                         use_global_arguments=False, start_parameter_services=False,
                                         enable_rosout=False)
        self._sub = self._reader.create_subscription(
            Clock, topic, lambda msg: None,
            QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))   # rclpy's time source's
        self._ns = 0

    def nanoseconds(self) -> int:
        """The newest /clock received (ns; 0 before the first)."""
        while (got := take_waiting(self._sub)) is not None:
            clock = got[0].clock
            self._ns = clock.sec * 1_000_000_000 + clock.nanosec
        return self._ns

    def seconds(self) -> float:
        return self.nanoseconds() * 1e-9

    def destroy(self):
        """Before the owner's destroy_node (the reader's node goes first)."""
        if self._reader is not None:
            self._reader.destroy_node()
            self._reader = None
