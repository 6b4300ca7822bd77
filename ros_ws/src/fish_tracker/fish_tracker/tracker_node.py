"""Thin ROS wrapper of the tracker pipeline: camera/image_raw -> school/centroid (viewport frame) and
school/spread beside it; or,
with source:=camera, frames from a camera the node opens itself (fish_vision.camera_stream: no image
message per frame), camera/image_raw published as a low-rate preview."""

import fish_node.early  # noqa: F401 - first: a Ctrl-C during the imports below is a quiet stop

# isort: split

import re
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped, Vector3Stamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from rclpy.time import Time
from sensor_msgs.msg import Image

from fish_core import topics, validate
from fish_core.calibration import Calibration, CalibrationError, load_calibration
from fish_core.image import FrameError, fill_image, image_to_bgr
from fish_core.paths import resolve_path
from fish_core.qos import OUTPUT_DEPTH
from fish_core.setup_files import BY_PARAM, missing_message
from fish_node import InputGuard, Param, StartupError, declare_table, run
from fish_vision.background import load_background
from fish_vision.camera_stream import CameraStream, log_with
from fish_vision.classifier import ColourLut, ModelError
from fish_vision.pipeline import Tracker
from fish_vision.sources import SourceError

from .setup_state import FILE_PARAMS, BadSetupFile, missing_files, read_setup_files, signature

# read_only=False: tuned while the tracker runs (the console's set-up page); setting a file parameter
# (even to the same path) re-reads that file (_check_runtime / _apply_runtime)
PARAMETERS = (
    Param('background_file', '', 'background image p~ (PNG from tools/background); required',
          read_only=False),
    Param('lut_file', '', "colour LUT .npz from tools/train_classifier; '' = every foreground pixel is real "
          '(nothing displayed)', read_only=False),
    Param('calibration_file', '', "calibration YAML (tools/calibrate); '' = the camera frame covers the "
          'viewport exactly', read_only=False),
    Param('threshold', 40.0, 'background subtraction threshold theta on ||p - p~||', 'BGR units',
          lo=0.5, hi=441.0, read_only=False),
    Param('opening_iterations', 2, 'erosions (then as many dilations) of the opening, step 3', lo=0, hi=20,
          read_only=False),
    Param('kernel_size', 3, 'opening structuring element (ellipse) size', 'px', lo=1, hi=31,
          read_only=False),
    Param('frame_id', 'viewport', 'frame_id of school/centroid'),
    Param('debug', False, 'publish tracker/debug_image (mask overlay)', read_only=False),
    Param('publish_empty', False, 'a frame without real fish gives a school/centroid with NaN x, y (strict '
          'lockstep: the agent learns at once that the boundary has no observation); else nothing'),
    Param('diagnostics_period', 10.0, 'time between diagnostic summaries and between repeated frame '
          'errors', 's', lo=0.1, hi=3600.0),
    Param('wait_for_files', False, 'a set-up file named but not there yet (a rig not set up): run without '
          'tracking, say what is missing, track once it appears; false = exit 2 as for a bad file'),
    Param('roi', 'frame', 'frame = every pixel of the frame; tank = only the pixels the calibration maps '
          'into the viewport (the tank; faster, foreground outside it is ignored)',
          choices=('frame', 'tank')),
    # source:=camera - the camera in this process (a camera at full rate: no Image message per frame)
    Param('source', 'topic', 'topic = frames from camera/image_raw (a camera node); camera = the tracker '
          'opens camera_source itself and publishes camera/image_raw at preview_rate',
          choices=('topic', 'camera')),
    Param('camera_source', '', "source:=camera: a value of fish_camera's source parameter (/dev/videoN, a "
          'video file, a folder of images, aravis://[ID], pylon://[SERIAL]); required then'),
    Param('camera_fps', 0.0, 'source:=camera: frame rate (aravis/pylon: AcquisitionFrameRate; a file: the '
          "rate it is read at); 0 = the camera's own, the file's own (none: as fast as tracked)", 'Hz',
          lo=0.0, hi=1000.0),
    Param('camera_width', 0, 'source:=camera: frame width asked of the camera (0 = leave)', 'px', lo=0,
          hi=16384),
    Param('camera_height', 0, 'source:=camera: frame height asked of the camera (0 = leave)', 'px', lo=0,
          hi=16384),
    Param('camera_pixel_format', '', "source:=camera, aravis/pylon: GenICam PixelFormat ('' = leave)"),
    Param('camera_features', '', 'source:=camera, aravis/pylon: more GenICam features, "Name=Value; ..."'),
    Param('camera_loop', False, 'source:=camera, a file or folder: start again at the end (else the node '
          'exits 0)'),
    Param('preview_rate', 2.0, 'source:=camera: camera/image_raw published this often (the console\'s live '
          'view); 0 = never', 'Hz', lo=0.0, hi=60.0),
)
CAMERA_PARAMS = ('source', 'fps', 'width', 'height', 'pixel_format', 'features', 'loop')
RUNTIME = {p.name: p for p in PARAMETERS if not p.read_only}
TUNING = ('threshold', 'opening_iterations', 'kernel_size', 'roi')
POLL_PERIOD = 2.0      # s between looks for the missing set-up files (a stat each)


class TrackerNode(Node):
    def __init__(self):
        super().__init__('fish_tracker')
        self._log = log_with(self.get_logger())
        p = declare_table(self, PARAMETERS)
        self.wait = bool(p['wait_for_files'])
        self.files = {k: p[k] for k in FILE_PARAMS}        # the set-up files named (re-read on change)
        self.tuning = {k: p[k] for k in TUNING}             # in force once there is a tracker
        self.tuning['roi'] = None if p['roi'] == 'frame' else p['roi']
        files = self._read_or_refuse()
        self.frame_id = p['frame_id']
        self.debug = bool(p['debug'])
        self.publish_empty = bool(p['publish_empty'])
        self.period = float(p['diagnostics_period'])
        self.guard = InputGuard(self.get_logger(), self.period)
        self.pub = self.create_publisher(PointStamped, topics.SCHOOL_CENTROID, OUTPUT_DEPTH)
        self.spread_pub = self.create_publisher(Vector3Stamped, topics.SCHOOL_SPREAD, OUTPUT_DEPTH)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.debug_pub = None
        if self.debug:
            self._debug_publisher()
        self.tracker, self.lut = None, None
        self.missing = {}              # parameter -> path of the set-up files not there yet
        self._failed = None            # signature of the files a read last failed on (retried on change)
        self._next = None             # the tracker a checked parameter change will put in force
        if files.missing:
            self._wait_for(files.missing)
        else:
            try:
                self._start(files)
            except ValueError as err:
                raise StartupError(f'bad parameter {err}') from None
        self.add_on_set_parameters_callback(self._check_runtime)
        self.add_post_set_parameters_callback(self._apply_runtime)
        self.counts = dict(frames=0, published=0, no_fish=0, skipped=0, waiting=0)
        self.busy = 0.0
        self.stream = None
        if p['source'] == 'camera':
            self._open_camera(p)
        else:
            self.sub = self.create_subscription(Image, topics.CAMERA_IMAGE, self.on_image,
                                                qos_profile_sensor_data)
        self.create_timer(self.period, self.report)
        if self.wait:
            self.create_timer(POLL_PERIOD, self._poll)
        if self.stream is not None:
            self.stream.start()

    # --- source:=camera: the camera in this process ------------------------------------------------
    def _open_camera(self, p):
        if not p['camera_source'].strip():
            raise StartupError('bad parameter camera_source: required with source:=camera (a video file, '
                               'a folder, /dev/videoN, aravis://[ID] or pylon://[SERIAL])')
        self.preview_pub = self.create_publisher(Image, topics.CAMERA_IMAGE, qos_profile_sensor_data)
        self.preview_period = 1.0 / p['preview_rate'] if p['preview_rate'] > 0 else None
        self._next_preview = 0.0
        clock_ns = lambda: self.get_clock().now().nanoseconds  # noqa: E731 - capture time, ROS clock
        try:
            self.stream = CameraStream(p['camera_source'].strip(), self.on_frame, self._log, clock_ns,
                                       **{k: p[f'camera_{k}'] for k in CAMERA_PARAMS if k != 'source'})
        except SourceError as err:      # the camera's messages name its parameters: name the tracker's
            names = r'parameter (' + '|'.join(CAMERA_PARAMS) + r')\b'
            raise StartupError(re.sub(names, r'parameter camera_\1', str(err))) from None
        self.create_timer(0.2, self._watch_stream)
        self.get_logger().info(f'camera in this process: {p["camera_source"]} ({self.stream.kind}'
                               f'{f", {self.stream.rate:g} fps" if self.stream.rate else ""}), preview on '
                               f'{self.preview_pub.topic_name} at {p["preview_rate"]:g} Hz')

    def _watch_stream(self):
        if self.stream.finished:
            if self.stream.failed:
                raise RuntimeError(self.stream.finished)
            raise Finished(f'{self.stream.finished}, exiting')

    def on_frame(self, frame, stamp_ns):
        """A frame from the camera in this process (its grab thread): tracked, and now and then shown."""
        if not self.context.ok():           # shutting down (Ctrl-C): the grab thread is being stopped
            return
        stamp = Time(nanoseconds=stamp_ns).to_msg()
        self._track(frame, stamp)
        now = time.monotonic()
        if self.preview_period is not None and now >= self._next_preview:
            self._next_preview = now + self.preview_period
            msg = Image()
            msg.header.stamp = stamp
            msg.header.frame_id = 'camera'
            fill_image(msg, frame)
            self.preview_pub.publish(msg)

    def destroy_node(self):
        if self.stream is not None:
            self.stream.stop()
        return super().destroy_node()

    def _read_or_refuse(self):
        try:
            return read_setup_files(self.files, self.wait)
        except BadSetupFile as err:
            raise StartupError(str(err)) from None

    # --- set-up files: start tracking once they are all there ----------------------------------------
    def _start(self, files):
        """Track with these files from the next frame (ValueError on a tuning value Tracker refuses)."""
        background, lut = files.background, files.lut
        calibration = files.calibration
        self.tracker = Tracker(background, lut, calibration=calibration, **self.tuning)
        self.lut, self.missing = lut, {}
        if tuple(calibration.camera_size) != (background.shape[1], background.shape[0]):
            cw, ch = calibration.camera_size
            self.get_logger().warning(
                f'calibration was measured at {cw}x{ch}, frames are {background.shape[1]}x'
                f'{background.shape[0]}: pixel coordinates are rescaled before mapping')
        self.get_logger().info(
            f'tracker ready: background {resolve_path(self.files["background_file"])} '
            f'({self.tracker.width}x{self.tracker.height}), '
            f'classifier {lut.source if lut else "none (all foreground real)"}, '
            f'threshold {self.tracker.threshold}, opening {self.tracker.opening_iterations}x '
            f'kernel {self.tracker.kernel_size}')
        self._publish_diagnostics()

    def _wait_for(self, missing):
        """Say once (log and /diagnostics) which files are missing and how to make them."""
        if missing == self.missing:
            return
        self.missing = dict(missing)
        lines = [missing_message(k, v) for k, v in missing.items()]
        self.get_logger().warning('waiting for set-up, no centroids until then: ' + '; '.join(lines))
        self._publish_diagnostics()

    def _poll(self):
        """While waiting: a stat per named file every POLL_PERIOD; all there -> read them and track
        (a file a tool or the console has just written is picked up without a restart)."""
        if self.tracker is not None:
            return
        missing = missing_files(self.files, self.wait)
        if missing:
            self._wait_for(missing)
            return
        sig = signature(self.files)
        if sig == self._failed:
            return
        try:
            self._start(read_setup_files(self.files, self.wait))
        except (BadSetupFile, ValueError) as err:
            self._failed = sig
            self.get_logger().error(f'still not tracking: {err}')
            self._publish_diagnostics(str(err))

    def _publish_diagnostics(self, error=None):
        st = DiagnosticStatus(name=f'{self.get_name()}: tracker')
        if error or self.missing:
            st.level = DiagnosticStatus.ERROR if error else DiagnosticStatus.WARN
            st.message = error or ('waiting for set-up: ' + ', '.join(
                BY_PARAM[k].what for k in self.missing) + ' missing')
            st.values = [KeyValue(key=k, value=missing_message(k, v)) for k, v in self.missing.items()]
        else:
            c = getattr(self, 'counts', {})
            st.level, st.message = DiagnosticStatus.OK, 'tracking'
            st.values = [KeyValue(key=k, value=str(v)) for k, v in c.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(arr)

    def _debug_publisher(self):
        self.debug_pub = self.create_publisher(Image, topics.TRACKER_DEBUG_IMAGE, qos_profile_sensor_data)

    # --- runtime tuning (the console's set-up page, or any set_parameters call) --------------------
    def _check_runtime(self, params):
        """Check a change as a whole before anything is set: every value against its row, every file
        named read (a background of another size than the frames is refused). A refusal names the
        parameter and the reason, is logged as a warning, and leaves the running tracker as it was."""
        new = {p.name: p.value for p in params if p.name in RUNTIME}
        if not new:
            return SetParametersResult(successful=True)
        if self.tracker is None:
            return self._check_waiting(new)
        t = self.tracker
        background, calibration, lut = t.background, t.calibration, self.lut
        name = None
        try:
            for name, value in new.items():
                RUNTIME[name].check(value)
            name = 'lut_file'
            if name in new:
                lut = ColourLut.load(resolve_path(new[name])) if new[name] else None
            name = 'background_file'
            if name in new:
                path = resolve_path(new[name])
                if not path:
                    raise ValueError('required (a PNG written by tools/background)')
                background = load_background(path)
                if background.shape != t.background.shape:
                    h, w = background.shape[:2]
                    raise ValueError(f'{path} is {w}x{h}, the frames are {t.width}x{t.height}')
            name = 'calibration_file'
            if name in new:
                calibration = load_calibration(resolve_path(new[name])) if new[name] \
                    else Calibration.for_sizes((t.width, t.height))
            name = 'threshold'
            tracker = Tracker(background, lut, threshold=float(new.get('threshold', t.threshold)),
                              opening_iterations=int(new.get('opening_iterations', t.opening_iterations)),
                              kernel_size=int(new.get('kernel_size', t.kernel_size)), calibration=calibration,
                              roi=self.tuning['roi'])
        except StartupError as err:
            reason = str(err)
        except (FrameError, CalibrationError, ModelError, ValueError, TypeError) as err:
            reason = f'bad parameter {name}: {err}'
        else:
            self._next = (tracker, lut)
            return SetParametersResult(successful=True)
        self._next = None
        self.guard.reject('set_parameters', validate.Invalid(name or 'parameter', reason), 'change refused')
        return SetParametersResult(successful=False, reason=reason)

    def _check_waiting(self, new):
        """Not tracking yet: the values against their rows, and each file named that exists read (a
        bad one is refused); a file still missing is accepted (the tracker keeps waiting for it)."""
        name = None
        try:
            for name, value in new.items():
                RUNTIME[name].check(value)
            read_setup_files({**self.files, **{k: v for k, v in new.items() if k in FILE_PARAMS}}, True)
        except BadSetupFile as err:
            reason = str(err)
        except (ValueError, TypeError) as err:
            reason = f'bad parameter {name}: {err}'
        else:
            self._next = None
            return SetParametersResult(successful=True)
        self.guard.reject('set_parameters', validate.Invalid(name or 'parameter', reason), 'change refused')
        return SetParametersResult(successful=False, reason=reason)

    def _apply_runtime(self, params):
        """The checked change in force at once: a frame sees the old or the new tracker, never a mix."""
        new = {p.name: p.value for p in params if p.name in RUNTIME}
        self.files.update({k: v for k, v in new.items() if k in FILE_PARAMS})
        if new and self.tracker is None:          # waiting: keep the values, try to start at once
            self.tuning.update({k: v for k, v in new.items() if k in TUNING})
            self._set_debug(new)
            self._failed = None
            self._poll()
            return
        if not new or self._next is None:
            return
        self.tracker, self.lut = self._next
        self._next = None
        self._set_debug(new)
        t = self.tracker
        self.get_logger().info(
            'tracker parameters now: ' + ', '.join(f'{k}={v}' for k, v in new.items())
            + f' (threshold {t.threshold}, opening {t.opening_iterations}x kernel {t.kernel_size})')

    def _set_debug(self, new):
        if 'debug' in new:
            self.debug = bool(new['debug'])
            if self.debug and self.debug_pub is None:
                self._debug_publisher()

    def on_image(self, msg):
        try:
            frame = image_to_bgr(msg)
        except FrameError as err:
            self.counts['frames'] += 1
            self.counts['skipped'] += 1
            self.guard.reject(topics.CAMERA_IMAGE, err, 'frame skipped')
            return
        self._track(frame, msg.header.stamp, msg.header)

    def _track(self, frame, stamp, header=None):
        self.counts['frames'] += 1
        tracker = self.tracker
        if tracker is None:       # waiting for set-up files: no centroid (said once, and in diagnostics)
            self.counts['waiting'] += 1
            return
        t0 = time.perf_counter()
        try:
            result = tracker.process(frame, want_mask=self.debug)
        except FrameError as err:
            self.counts['skipped'] += 1
            self.guard.reject(topics.CAMERA_IMAGE, err, 'frame skipped')
            return
        if result.centroid is None and self.publish_empty:
            self._publish(stamp, (float('nan'), float('nan')))
        if result.centroid is None:
            self.counts['no_fish'] += 1
            self.get_logger().warning(
                f'no real-fish pixels (foreground {result.n_foreground}, real {result.n_real}); no centroid '
                f'({self.counts["no_fish"]} such frames so far)', throttle_duration_sec=self.period)
        else:
            self._publish(stamp, result.centroid)
            self._publish_spread(stamp, result.spread)
            self.counts['published'] += 1
        if self.debug and self.debug_pub is not None:
            dbg = Image()
            if header is not None:
                dbg.header = header
            else:
                dbg.header.stamp, dbg.header.frame_id = stamp, 'camera'
            fill_image(dbg, tracker.debug_image(frame, result))
            self.debug_pub.publish(dbg)
        self.busy += time.perf_counter() - t0

    def _publish(self, stamp, xy):
        out = PointStamped()
        out.header.stamp = stamp
        out.header.frame_id = self.frame_id
        out.point.x, out.point.y = xy
        self.pub.publish(out)

    def _publish_spread(self, stamp, spread):
        """Beside each centroid, stamped alike: the school's (var_x, var_y, cov_xy) in the viewport."""
        out = Vector3Stamped()
        out.header.stamp = stamp
        out.header.frame_id = self.frame_id
        out.vector.x, out.vector.y, out.vector.z = spread
        self.spread_pub.publish(out)

    def report(self):
        c = self.counts
        self._publish_diagnostics()
        if c['frames'] and self.tracker is not None:
            self.get_logger().info(
                f'{c["frames"]} frames, {c["published"]} centroids, {c["no_fish"]} without real fish, '
                f'{c["skipped"]} skipped; {1e3 * self.busy / c["frames"]:.2f} ms per frame')


class Finished(Exception):
    """The in-process camera's file ended (not looping): the node stops with exit code 0."""


def main(args=None):
    return run(TrackerNode, 'fish_tracker', quiet_exceptions=(Finished,))


if __name__ == '__main__':
    sys.exit(main())
