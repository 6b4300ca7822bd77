"""Thin ROS wrapper of fish_camera.sources: a device, video file or image folder -> camera/image_raw;
machine-vision cameras (aravis://, pylon://; fish_vision.genicam) -> camera/image_raw from a grab thread."""

import fish_node.early  # noqa: F401 - first: a Ctrl-C during the imports below is a quiet stop

# isort: split

import sys
import threading
import time

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from rclpy.time import Time
from sensor_msgs.msg import Image

from fish_core import topics
from fish_core.image import fill_image
from fish_node import Param, StartupError, declare_table, run
from fish_vision import genicam
from fish_vision.camera_stream import camera_reopener, log_with
from fish_vision.sources import KINDS, EndOfSource, Prefetcher, Reopener, SourceError, open_source

PARAMETERS = (
    Param('source', '/dev/video0', '/dev/videoN or a camera index (V4L2/UVC), a video file, a folder of '
          'images, aravis://[ID] (GenICam camera through Aravis) or pylon://[SERIAL] (Basler)'),
    Param('source_type', 'auto', 'device = live camera (reopened when it vanishes)', choices=KINDS),
    Param('loop', False, 'video file / folder: start again at the end (else the node exits 0)'),
    Param('fps', 10.0, "frames per second published; 0 = the video file's own rate", 'Hz', lo=0.0, hi=1000.0),
    Param('width', 0, 'device: requested frame width (0 = leave)', 'px', lo=0, hi=16384),
    Param('height', 0, 'device: requested frame height (0 = leave)', 'px', lo=0, hi=16384),
    Param('exposure', -1.0, "device: CAP_PROP_EXPOSURE in the backend's units (V4L2: 100 us steps; "
          'aravis/pylon: us, settable while running); -1 = leave', lo=-1.0, hi=1e7, read_only=False),
    Param('auto_exposure', -1, 'device: CAP_PROP_AUTO_EXPOSURE (V4L2: 1 manual, 3 aperture priority); '
          '-1 = leave', lo=-1, hi=3),
    Param('gain', -1.0, 'device: CAP_PROP_GAIN (aravis/pylon: dB, settable while running); -1 = leave',
          lo=-1.0, hi=1e6, read_only=False),
    Param('frame_id', 'camera', 'header.frame_id'),
    Param('stats_period', 10.0, 'time between published-rate log lines', 's (wall)', lo=0.1, hi=3600.0),
    Param('reopen_max_delay', 8.0, 'device: longest wait between reopen attempts (capped exponential)',
          's', lo=0.1, hi=3600.0),
    # machine-vision cameras (aravis://, pylon://)
    Param('pixel_format', '', "aravis/pylon: GenICam PixelFormat (Mono8, BayerRG8, ...; converted to bgr8); "
          "'' = leave"),
    Param('offset_x', -1, 'aravis/pylon: region of interest OffsetX; -1 = 0 when width/height are set, else '
          'leave', 'px', lo=-1, hi=16384),
    Param('offset_y', -1, 'aravis/pylon: region of interest OffsetY; -1 = as offset_x', 'px',
          lo=-1, hi=16384),
    Param('trigger_mode', 'free', 'aravis/pylon: free (camera runs at fps), software (node triggers at fps), '
          'hardware (trigger_source)', choices=genicam.TRIGGERS),
    Param('trigger_source', 'Line1', 'aravis/pylon: hardware trigger input'),
    Param('packet_size', 0, 'aravis/pylon GigE: GevSCPSPacketSize (<= NIC MTU - 28); 0 = negotiate / leave',
          'bytes', lo=0, hi=65535),
    Param('features', '', 'aravis/pylon: more GenICam features written at open, "Name=Value; Name2=Value2" '
          '(read back; refusals logged)'),
    Param('buffers', 8, 'aravis/pylon: stream buffers queued', lo=2, hi=256),
    Param('stamp_source', 'camera', 'aravis/pylon: camera = exposure timestamps mapped onto the ROS clock; '
          'receive = arrival', choices=genicam.STAMP_SOURCES),
    Param('clock_window', 30.0, 'aravis/pylon: frames in the camera->ROS clock fit', 's', lo=2.0, hi=3600.0),
)


class Finished(Exception):
    """The file source ended (not looping): the node stops with exit code 0."""


class CameraNode(Node):
    def __init__(self):
        super().__init__('fish_camera')
        self._log = log_with(self.get_logger())
        p = declare_table(self, PARAMETERS)
        self.grab = None
        if genicam.parse_camera_uri(p['source']) is not None:
            try:
                self._start_camera(p)
            except SourceError as err:       # genicam.CameraSettingError included: names the parameter
                raise StartupError(str(err)) from None
            return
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

    # --- machine-vision cameras (aravis://, pylon://): logic in fish_vision.genicam ----------------
    def _start_camera(self, p):
        from diagnostic_msgs.msg import DiagnosticArray

        scheme, ident = genicam.parse_camera_uri(p['source'])
        names = ('width', 'height', 'offset_x', 'offset_y', 'fps', 'exposure', 'auto_exposure', 'gain',
                 'pixel_format', 'trigger_mode', 'trigger_source', 'packet_size', 'buffers', 'features')
        settings = genicam.camera_settings({n: p[n] for n in names})   # CameraSettingError -> exit 2
        stamp_source = p['stamp_source']
        genicam.check_bindings(scheme)                                   # SourceError -> exit 2
        self.live = True
        self.frame_id = p['frame_id']
        self.pub = self.create_publisher(Image, topics.CAMERA_IMAGE, qos_profile_sensor_data)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.count = 0
        self.busy = 0.0
        clock_ns = lambda: self.get_clock().now().nanoseconds  # noqa: E731 - receive time on the ROS clock
        self.source = reopener = camera_reopener(scheme, ident, settings, clock_ns, p['reopen_max_delay'],
                                                 self._log)
        self.grab = genicam.GrabLoop(reopener, self._publish_grab, self._log,
                                     stamp_source=stamp_source, clock_window=p['clock_window'])
        self.add_on_set_parameters_callback(self._on_camera_parameters)
        self._stats = (time.monotonic(), 0)
        self.create_timer(p['stats_period'], self.on_stats, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._grab_thread = threading.Thread(target=self.grab.run, name='fish_camera-grab', daemon=True)
        self._grab_thread.start()
        self.get_logger().info(f'camera ready: source {p["source"]} ({scheme}, trigger {settings.trigger}'
                               f'{f" at {settings.fps:g} fps" if settings.fps else ""}), publishing '
                               f'{self.pub.topic_name}, frame_id {self.frame_id}')

    def _publish_grab(self, grab, stamp_ns):
        if not self.context.ok():           # shutting down (Ctrl-C): the grab thread stops here
            self.grab.stop()
            return
        frame = grab.image
        msg = Image()
        msg.header.stamp = Time(nanoseconds=stamp_ns).to_msg()
        msg.header.frame_id = self.frame_id
        fill_image(msg, frame)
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


def main(args=None):
    return run(CameraNode, 'fish_camera', quiet_exceptions=(Finished,))


if __name__ == '__main__':
    sys.exit(main())
