"""Thin ROS wrapper of fish_camera.sources: a device, video file or image folder -> /camera/image_raw;
machine-vision cameras (aravis://, pylon://; fish_camera.genicam) -> camera/image_raw from a grab thread."""

import array
import sys
import threading
import time

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from rclpy.time import Time
from sensor_msgs.msg import Image

from . import genicam
from .sources import KINDS, EndOfSource, Prefetcher, Reopener, SourceError, next_delay, open_source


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
            description='/dev/videoN or a camera index (V4L2/UVC), a video file, a folder of images, '
                        'aravis://[ID] (GenICam camera through Aravis) or pylon://[SERIAL] (Basler)'))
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
        self._declare_camera_parameters()
        g = lambda name: self.get_parameter(name).value  # noqa: E731
        self.grab = None
        if genicam.parse_camera_uri(g('source')) is not None:
            self._start_camera(g)
            return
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
        camera = ''
        if self.grab is not None:
            camera = '; ' + self.grab.summary()
            self._publish_diagnostics(self.grab.status())
        self.get_logger().info(f'published {self.count - n0} frames in {now - t0:.1f} s '
                               f'({(self.count - n0) / max(now - t0, 1e-9):.1f} fps; publish '
                               f'{1e3 * self.busy / max(1, self.count):.1f} ms per frame){camera}')

    def destroy_node(self):
        if self.grab is not None:
            self.grab.stop()
            self._grab_thread.join(5.0)
        self.source.close()
        return super().destroy_node()

    # --- machine-vision cameras (aravis://, pylon://): logic in fish_camera.genicam ----------------
    def _declare_camera_parameters(self):
        d = lambda text: ParameterDescriptor(description=text)  # noqa: E731
        self.declare_parameter('pixel_format', '', d('aravis/pylon: GenICam PixelFormat (Mono8, BayerRG8, '
                                                    '...; converted to bgr8); empty = leave'))
        self.declare_parameter('offset_x', -1, _int(-1, 16384, 'aravis/pylon: region of interest OffsetX '
                                                     '(px); -1 = 0 when width/height are set, else leave'))
        self.declare_parameter('offset_y', -1, _int(-1, 16384, 'aravis/pylon: region of interest OffsetY '
                                                     '(px); -1 = as offset_x'))
        self.declare_parameter('trigger_mode', 'free', d('aravis/pylon: free (camera runs at fps), software '
                                                        '(node triggers at fps), hardware (trigger_source)'))
        self.declare_parameter('trigger_source', 'Line1', d('aravis/pylon: hardware trigger input'))
        self.declare_parameter('packet_size', 0, _int(0, 65535, 'aravis/pylon GigE: GevSCPSPacketSize '
                                                       '(bytes, <= NIC MTU - 28); 0 = negotiate / leave'))
        self.declare_parameter('features', '', d('aravis/pylon: more GenICam features written at open, '
                                                 '"Name=Value; Name2=Value2" (read back; refusals logged)'))
        self.declare_parameter('buffers', 8, _int(2, 256, 'aravis/pylon: stream buffers queued'))
        self.declare_parameter('stamp_source', 'camera', d('aravis/pylon: camera = exposure timestamps '
                                                          'mapped onto the ROS clock; receive = arrival'))
        self.declare_parameter('clock_window', 30.0, _float(2.0, 3600.0, 'aravis/pylon: seconds of '
                                                             'frames in the camera->ROS clock fit'))

    def _start_camera(self, g):
        from diagnostic_msgs.msg import DiagnosticArray

        scheme, ident = genicam.parse_camera_uri(g('source'))
        names = ('width', 'height', 'offset_x', 'offset_y', 'fps', 'exposure', 'auto_exposure', 'gain',
                 'pixel_format', 'trigger_mode', 'trigger_source', 'packet_size', 'buffers', 'features')
        settings = genicam.camera_settings({n: g(n) for n in names})   # ParameterError -> exit 2
        stamp_source = g('stamp_source')
        if stamp_source not in genicam.STAMP_SOURCES:
            raise genicam.ParameterError('stamp_source', f'{stamp_source!r} is not one of '
                                         f'{", ".join(genicam.STAMP_SOURCES)}')
        genicam.check_bindings(scheme)                                   # SourceError -> exit 2
        self.live = True
        self.frame_id = g('frame_id')
        self.pub = self.create_publisher(Image, 'camera/image_raw', qos_profile_sensor_data)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.count = 0
        self.busy = 0.0
        clock_ns = lambda: self.get_clock().now().nanoseconds  # noqa: E731 - receive time on the ROS clock
        opener = lambda: genicam.open_camera(scheme, ident, settings, clock_ns)  # noqa: E731
        reopener = Reopener(None, opener, maximum=g('reopen_max_delay'))
        try:
            reopener.source = opener()
        except genicam.ParameterError:
            raise
        except SourceError as err:          # no camera, wrong id: say which are there, then keep trying
            reopener.delay = next_delay(0.0, reopener.initial, 2.0, reopener.maximum)
            reopener.retry_at = time.monotonic() + reopener.delay
            self.get_logger().error(f'{err}; retrying in {reopener.delay:g} s, then with back-off')
        self.source = reopener
        self.grab = genicam.GrabLoop(reopener, self._publish_grab, self._log,
                                     stamp_source=stamp_source, clock_window=g('clock_window'))
        self.add_on_set_parameters_callback(self._on_camera_parameters)
        from rclpy.clock import Clock, ClockType
        self._stats = (time.monotonic(), 0)
        self.create_timer(g('stats_period'), self.on_stats, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._grab_thread = threading.Thread(target=self.grab.run, name='fish_camera-grab', daemon=True)
        self._grab_thread.start()
        self.get_logger().info(f'camera ready: source {g("source")} ({scheme}, trigger {settings.trigger}'
                               f'{f" at {settings.fps:g} fps" if settings.fps else ""}), publishing '
                               f'{self.pub.topic_name}, frame_id {self.frame_id}')

    def _log(self, level, text):
        # one call site per severity: rclpy refuses a severity change at the same caller
        if level == 'error':
            self.get_logger().error(text)
        elif level == 'warn':
            self.get_logger().warn(text)
        else:
            self.get_logger().info(text)

    def _publish_grab(self, grab, stamp_ns):
        if not rclpy.ok():                  # shutting down (Ctrl-C): the grab thread stops here
            self.grab.stop()
            return
        frame = grab.image
        msg = Image()
        msg.header.stamp = Time(nanoseconds=stamp_ns).to_msg()
        msg.header.frame_id = self.frame_id
        msg.height, msg.width = int(frame.shape[0]), int(frame.shape[1])
        msg.encoding = 'bgr8'
        msg.is_bigendian = 0
        msg.step = int(frame.strides[0])
        data = array.array('B')
        data.frombytes(frame.data)
        msg.data = data
        t0 = time.perf_counter()
        self.pub.publish(msg)
        self.busy += time.perf_counter() - t0
        self.count += 1

    def _on_camera_parameters(self, params):
        from rcl_interfaces.msg import SetParametersResult

        reasons = []
        cam = self.source.source
        for p in params:
            if p.name not in ('exposure', 'gain') or p.value is None or p.value < 0:
                continue
            if cam is None:
                return SetParametersResult(successful=False, reason='camera not connected')
            got = cam.set_exposure(p.value) if p.name == 'exposure' else cam.set_gain(p.value)
            unit = 'us' if p.name == 'exposure' else 'dB'
            reasons.append(f'{p.name}: camera reads back {got:g} {unit}')
            self.get_logger().info(f'{p.name} set to {p.value:g} {unit} (camera reads back {got:g} {unit})')
        return SetParametersResult(successful=True, reason='; '.join(reasons))

    def _publish_diagnostics(self, status):
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        st = DiagnosticStatus(name=f'{self.get_name()}: camera',
                              hardware_id=str(self.get_parameter('source').value))
        bad = status.get('incomplete', 0) + status.get('missing', 0)
        st.level = DiagnosticStatus.ERROR if not status['connected'] else \
            DiagnosticStatus.WARN if bad else DiagnosticStatus.OK
        st.message = 'camera not connected' if not status['connected'] else \
            f'{bad} frames incomplete or dropped' if bad else 'streaming'
        st.values = [KeyValue(key=k, value=f'{v:.9g}' if isinstance(v, float) else str(v))
                     for k, v in status.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(arr)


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
