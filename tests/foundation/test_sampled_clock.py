"""fish_node.sampled_clock: the newest /clock, read when asked, with no executor, over real DDS."""

import time

from builtin_interfaces.msg import Time
from rclpy.time import Time as RclpyTime
from rosgraph_msgs.msg import Clock

from fish_node.sampled_clock import SampledClock


def _publish_until(pub, clock, stamp, expected_ns):
    """Publish ``stamp`` on /clock (best effort: again until read) until the clock reads it."""
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        pub.publish(Clock(clock=stamp))
        time.sleep(0.02)
        if clock.nanoseconds() == expected_ns:
            return True
    return False


def test_the_sampled_clock_reads_the_newest_clock_and_never_needs_a_spin(rclpy_node):
    clock = SampledClock(rclpy_node)
    try:
        assert clock.nanoseconds() == 0 and clock.seconds() == 0.0      # no /clock yet
        pub = rclpy_node.create_publisher(Clock, '/clock', 10)
        assert _publish_until(pub, clock, Time(sec=3, nanosec=500_000_000), 3_500_000_000)
        for sec in (4, 5, 6):           # a burst: only the newest counts
            pub.publish(Clock(clock=Time(sec=sec)))
        assert _publish_until(pub, clock, Time(sec=7), 7_000_000_000)
        assert clock.seconds() == 7.0
        assert clock.nanoseconds() == 7_000_000_000     # kept when nothing new came
        # the clock goes back with the sim (a sim restarted afresh), to the ns rclpy's time source gives
        stamp = Time(sec=1, nanosec=123_456_789)
        assert _publish_until(pub, clock, stamp, RclpyTime.from_msg(stamp).nanoseconds)
        rclpy_node.destroy_publisher(pub)
    finally:
        clock.destroy()
