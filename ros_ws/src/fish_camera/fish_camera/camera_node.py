"""Thin ROS wrapper of fish_camera.sources: a device, video file or image folder -> camera/image_raw."""

import sys
import time

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image

from fish_core import topics
from fish_core.image import fill_image
from fish_node import Param, StartupError, declare_table, run

from .sources import KINDS, EndOfSource, Prefetcher, Reopener, SourceError, open_source

PARAMETERS = (
    Param('source', '/dev/video0', '/dev/videoN or a camera index (V4L2/UVC), a video file, or a folder '
          'of images'),
    Param('source_type', 'auto', 'device = live camera (reopened when it vanishes)', choices=KINDS),
    Param('loop', False, 'video file / folder: start again at the end (else the node exits 0)'),
    Param('fps', 10.0, "frames per second published; 0 = the video file's own rate", 'Hz', lo=0.0, hi=1000.0),
    Param('width', 0, 'device: requested frame width (0 = leave)', 'px', lo=0, hi=16384),
    Param('height', 0, 'device: requested frame height (0 = leave)', 'px', lo=0, hi=16384),
    Param('exposure', -1.0, "device: CAP_PROP_EXPOSURE in the backend's units (V4L2: 100 us steps); "
          '-1 = leave', lo=-1.0, hi=1e7),
    Param('auto_exposure', -1, 'device: CAP_PROP_AUTO_EXPOSURE (V4L2: 1 manual, 3 aperture priority); '
          '-1 = leave', lo=-1, hi=3),
    Param('gain', -1.0, 'device: CAP_PROP_GAIN; -1 = leave', lo=-1.0, hi=1e6),
    Param('frame_id', 'camera', 'header.frame_id'),
    Param('stats_period', 10.0, 'time between published-rate log lines', 's (wall)', lo=0.1, hi=3600.0),
    Param('reopen_max_delay', 8.0, 'device: longest wait between reopen attempts (capped exponential)',
          's', lo=0.1, hi=3600.0),
)


class Finished(Exception):
    """The file source ended (not looping): the node stops with exit code 0."""


class CameraNode(Node):
    def __init__(self):
        super().__init__('fish_camera')
        p = declare_table(self, PARAMETERS)
        settings = {'width': p['width'] or None, 'height': p['height'] or None,
                    'fps': p['fps'] or None, 'buffersize': 1,
                    'auto_exposure': None if p['auto_exposure'] < 0 else p['auto_exposure'],
                    'exposure': None if p['exposure'] < 0 else p['exposure'],
                    'gain': None if p['gain'] < 0 else p['gain']}
        spec, kind, loop = p['source'], p['source_type'], p['loop']
        try:
            self.source = open_source(spec, kind, loop, settings)
        except SourceError as err:
            raise StartupError(str(err)) from None
        self.live = self.source.live
        for name, (asked, got) in self.source.refused.items():
            if name != 'buffersize':
                self.get_logger().warning(f'camera refused {name}={asked:g} (backend reports {got:g})')
        if not self.live:
            self.source = Prefetcher(self.source)     # decode the next frame while this one is published
        if self.live:
            self.source = Reopener(self.source, lambda: open_source(spec, 'device', loop, settings),
                                   maximum=p['reopen_max_delay'])
        fps = p['fps']
        if fps <= 0:
            fps = self.source.rate or 10.0
        self.frame_id = p['frame_id']
        self.pub = self.create_publisher(Image, topics.CAMERA_IMAGE, qos_profile_sensor_data)
        self.count = 0
        self.wait = 0.5 / fps
        self.busy = 0.0
        self.timer = self.create_timer(1.0 / fps, self.on_timer)
        self._stats = (time.monotonic(), 0)
        self.create_timer(p['stats_period'], self.on_stats, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f'camera ready: source {spec} ({"device" if self.live else "file/folder"}'
                               f'{", loop" if loop else ""}) at {fps:g} fps, frame_id {self.frame_id}')

    def on_timer(self):
        try:
            # a file frame still being decoded is waited for (up to half a period) rather than skipped
            frame = self.source.read() if self.live else self.source.read(self.wait)
        except EndOfSource as end:
            raise Finished(f'{end}; published {self.count} frames, exiting') from None
        stamp = self.get_clock().now().to_msg()          # at capture, on the node's ROS clock
        if self.live:
            for line in self.source.events:
                self.get_logger().warning(line)
            self.source.events.clear()
        if frame is None:
            return
        msg = Image()
        msg.header.stamp = stamp
        msg.header.frame_id = self.frame_id
        fill_image(msg, frame)          # one copy, no per-pixel Python
        t0 = time.perf_counter()
        self.pub.publish(msg)
        self.busy += time.perf_counter() - t0
        self.count += 1

    def on_stats(self):
        t0, n0 = self._stats
        now = time.monotonic()
        self._stats = (now, self.count)
        self.get_logger().info(f'published {self.count - n0} frames in {now - t0:.1f} s '
                               f'({(self.count - n0) / max(now - t0, 1e-9):.1f} fps; publish '
                               f'{1e3 * self.busy / max(1, self.count):.1f} ms per frame)')

    def destroy_node(self):
        self.source.close()
        return super().destroy_node()


def main(args=None):
    return run(CameraNode, 'fish_camera', quiet_exceptions=(Finished,))


if __name__ == '__main__':
    sys.exit(main())
