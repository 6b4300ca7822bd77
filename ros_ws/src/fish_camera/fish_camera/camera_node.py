"""Thin ROS wrapper of fish_camera.sources: a device, video file or image folder -> /camera/image_raw."""

import array
import sys
import time

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image

from .sources import KINDS, EndOfSource, Prefetcher, Reopener, SourceError, open_source


class Finished(Exception):
    """The file source ended (not looping): the node stops with exit code 0."""


def _float(lo, hi, text):
    return ParameterDescriptor(description=text, floating_point_range=[
        FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)])


def _int(lo, hi, text):
    return ParameterDescriptor(description=text, integer_range=[IntegerRange(from_value=lo, to_value=hi, step=1)])


class CameraNode(Node):
    def __init__(self):
        super().__init__('fish_camera')
        self.declare_parameter('source', '/dev/video0', ParameterDescriptor(
            description='/dev/videoN or a camera index (V4L2/UVC), a video file, or a folder of images'))
        self.declare_parameter('source_type', 'auto', ParameterDescriptor(
            description=f'one of {", ".join(KINDS)}; device = live camera (reopened when it vanishes)'))
        self.declare_parameter('loop', False, ParameterDescriptor(
            description='video file / folder: start again at the end (else the node exits 0)'))
        self.declare_parameter('fps', 10.0, _float(0.0, 1000.0, 'frames per second published (Hz); '
                                                   '0 = the video file\'s own rate'))
        self.declare_parameter('width', 0, _int(0, 16384, 'device: requested frame width in pixels (0 = leave)'))
        self.declare_parameter('height', 0, _int(0, 16384, 'device: requested frame height in pixels (0 = leave)'))
        self.declare_parameter('exposure', -1.0, _float(-1.0, 1e7, 'device: CAP_PROP_EXPOSURE in the '
                                                         'backend\'s units (V4L2: 100 us steps); -1 = leave'))
        self.declare_parameter('auto_exposure', -1, _int(-1, 3, 'device: CAP_PROP_AUTO_EXPOSURE (V4L2: 1 '
                                                          'manual, 3 aperture priority); -1 = leave'))
        self.declare_parameter('gain', -1.0, _float(-1.0, 1e6, 'device: CAP_PROP_GAIN; -1 = leave'))
        self.declare_parameter('frame_id', 'camera', ParameterDescriptor(description='header.frame_id'))
        self.declare_parameter('stats_period', 10.0, _float(0.1, 3600.0, 'seconds between published-rate '
                                                            'log lines (wall clock)'))
        self.declare_parameter('reopen_max_delay', 8.0, _float(0.1, 3600.0, 'device: longest wait between '
                                                                'reopen attempts (s, capped exponential)'))
        g = lambda name: self.get_parameter(name).value  # noqa: E731
        settings = {'width': g('width') or None, 'height': g('height') or None,
                    'fps': g('fps') or None, 'buffersize': 1,
                    'auto_exposure': None if g('auto_exposure') < 0 else g('auto_exposure'),
                    'exposure': None if g('exposure') < 0 else g('exposure'),
                    'gain': None if g('gain') < 0 else g('gain')}
        spec, kind, loop = g('source'), g('source_type'), g('loop')
        self.source = open_source(spec, kind, loop, settings)      # SourceError -> exit 2 in main()
        self.live = self.source.live
        for name, (asked, got) in self.source.refused.items():
            if name != 'buffersize':
                self.get_logger().warn(f'camera refused {name}={asked:g} (backend reports {got:g})')
        if not self.live:
            self.source = Prefetcher(self.source)     # decode the next frame while this one is published
        if self.live:
            self.source = Reopener(self.source, lambda: open_source(spec, 'device', loop, settings),
                                   maximum=g('reopen_max_delay'))
        fps = g('fps')
        if fps <= 0:
            fps = self.source.rate or 10.0
        self.frame_id = g('frame_id')
        self.pub = self.create_publisher(Image, '/camera/image_raw', qos_profile_sensor_data)
        self.count = 0
        self.wait = 0.5 / fps
        self.busy = 0.0
        self.timer = self.create_timer(1.0 / fps, self.on_timer)
        from rclpy.clock import Clock, ClockType
        self._stats = (time.monotonic(), 0)
        self.create_timer(g('stats_period'), self.on_stats, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f'camera ready: source {spec} ({"device" if self.live else "file/folder"}'
                               f'{", loop" if loop else ""}) at {fps:g} fps, frame_id {self.frame_id}')

    def on_timer(self):
        try:
            # a file frame still being decoded is waited for (up to half a period) rather than skipped
            frame = self.source.read() if self.live else self.source.read(self.wait)
        except EndOfSource as end:
            raise Finished(str(end)) from None
        stamp = self.get_clock().now().to_msg()          # at capture, on the node's ROS clock
        if self.live:
            for line in self.source.events:
                self.get_logger().warn(line)
            self.source.events.clear()
        if frame is None:
            return
        msg = Image()
        msg.header.stamp = stamp
        msg.header.frame_id = self.frame_id
        msg.height, msg.width = int(frame.shape[0]), int(frame.shape[1])
        msg.encoding = 'bgr8'
        msg.is_bigendian = 0
        msg.step = int(frame.strides[0])
        data = array.array('B')
        data.frombytes(frame.data)      # one copy, no per-pixel Python
        msg.data = data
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


def describe_parameter_error(err):
    """rclpy's declare-time ParameterException ('<why>: <name>') -> 'bad parameter <name>: <why>'."""
    why, _, name = str(err).rpartition(': ')
    return f'bad parameter {name}: {why}' if why else f'bad parameter: {err}'

def main(args=None):
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = CameraNode()
        rclpy.spin(node)
    except SourceError as err:
        rclpy.logging.get_logger('fish_camera').error(str(err))
        code = 2
    except ParameterException as err:   # a value outside its descriptor's range or of the wrong type
        rclpy.logging.get_logger('fish_camera').error(describe_parameter_error(err))
        code = 2
    except Finished as end:
        rclpy.logging.get_logger('fish_camera').info(f'{end}; published {node.count} frames, exiting')
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:   # a callback publishing while SIGINT/SIGTERM invalidates the context: a normal stop
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    if code:
        sys.exit(code)


if __name__ == '__main__':
    main()
