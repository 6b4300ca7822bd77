"""Thin ROS wrapper of the tracker pipeline: camera/image_raw -> school/centroid (viewport frame)."""

import fish_node.early  # noqa: F401 - first: a Ctrl-C during the imports below is a quiet stop

# isort: split

import sys
import time

from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image

from fish_core import topics, validate
from fish_core.calibration import Calibration, CalibrationError, load_calibration
from fish_core.image import FrameError, fill_image, image_to_bgr
from fish_core.paths import resolve_path
from fish_core.qos import OUTPUT_DEPTH
from fish_node import InputGuard, Param, StartupError, declare_table, run
from fish_vision.background import load_background
from fish_vision.classifier import ColourLut, ModelError
from fish_vision.pipeline import Tracker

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
)
RUNTIME = {p.name: p for p in PARAMETERS if not p.read_only}


class TrackerNode(Node):
    def __init__(self):
        super().__init__('fish_tracker')
        p = declare_table(self, PARAMETERS)
        bg_path = resolve_path(p['background_file'])
        if not bg_path:
            raise StartupError('bad parameter background_file: required (a PNG written by tools/background)')
        try:
            background = load_background(bg_path)
        except FrameError as err:
            raise StartupError(f'bad parameter background_file: {err}') from None
        lut = None
        if p['lut_file']:
            try:
                lut = ColourLut.load(resolve_path(p['lut_file']))
            except ModelError as err:
                raise StartupError(f'bad parameter lut_file: {err}') from None
        calibration = None
        if p['calibration_file']:
            try:
                calibration = load_calibration(resolve_path(p['calibration_file']))
            except CalibrationError as err:
                raise StartupError(f'bad parameter calibration_file: {err}') from None
        else:
            calibration = Calibration.for_sizes((background.shape[1], background.shape[0]))
        try:
            self.tracker = Tracker(background, lut, threshold=p['threshold'],
                                   opening_iterations=p['opening_iterations'], kernel_size=p['kernel_size'],
                                   calibration=calibration)
        except ValueError as err:
            raise StartupError(f'bad parameter {err}') from None
        if tuple(calibration.camera_size) != (background.shape[1], background.shape[0]):
            cw, ch = calibration.camera_size
            self.get_logger().warning(
                f'calibration was measured at {cw}x{ch}, frames are {background.shape[1]}x'
                f'{background.shape[0]}: pixel coordinates are rescaled before mapping')
        self.frame_id = p['frame_id']
        self.debug = bool(p['debug'])
        self.publish_empty = bool(p['publish_empty'])
        self.period = float(p['diagnostics_period'])
        self.guard = InputGuard(self.get_logger(), self.period)
        self.pub = self.create_publisher(PointStamped, topics.SCHOOL_CENTROID, OUTPUT_DEPTH)
        self.debug_pub = None
        if self.debug:
            self._debug_publisher()
        self.lut = lut
        self._next = None             # the tracker a checked parameter change will put in force
        self.add_on_set_parameters_callback(self._check_runtime)
        self.add_post_set_parameters_callback(self._apply_runtime)
        self.sub = self.create_subscription(Image, topics.CAMERA_IMAGE, self.on_image,
                                            qos_profile_sensor_data)
        self.counts = dict(frames=0, published=0, no_fish=0, skipped=0)
        self.busy = 0.0
        self.create_timer(self.period, self.report)
        self.get_logger().info(
            f'tracker ready: background {bg_path} ({self.tracker.width}x{self.tracker.height}), '
            f'classifier {lut.source if lut else "none (all foreground real)"}, '
            f'threshold {self.tracker.threshold}, opening {self.tracker.opening_iterations}x '
            f'kernel {self.tracker.kernel_size}')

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
                              kernel_size=int(new.get('kernel_size', t.kernel_size)), calibration=calibration)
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

    def _apply_runtime(self, params):
        """The checked change in force at once: a frame sees the old or the new tracker, never a mix."""
        new = {p.name: p.value for p in params if p.name in RUNTIME}
        if not new or self._next is None:
            return
        self.tracker, self.lut = self._next
        self._next = None
        if 'debug' in new:
            self.debug = bool(new['debug'])
            if self.debug and self.debug_pub is None:
                self._debug_publisher()
        t = self.tracker
        self.get_logger().info(
            'tracker parameters now: ' + ', '.join(f'{k}={v}' for k, v in new.items())
            + f' (threshold {t.threshold}, opening {t.opening_iterations}x kernel {t.kernel_size})')

    def on_image(self, msg):
        self.counts['frames'] += 1
        t0 = time.perf_counter()
        try:
            frame = image_to_bgr(msg)
            result = self.tracker.process(frame, want_mask=self.debug)
        except FrameError as err:
            self.counts['skipped'] += 1
            self.guard.reject(topics.CAMERA_IMAGE, err, 'frame skipped')
            return
        if result.centroid is None and self.publish_empty:
            self._publish(msg.header.stamp, (float('nan'), float('nan')))
        if result.centroid is None:
            self.counts['no_fish'] += 1
            self.get_logger().warning(
                f'no real-fish pixels (foreground {result.n_foreground}, real {result.n_real}); no centroid '
                f'({self.counts["no_fish"]} such frames so far)', throttle_duration_sec=self.period)
        else:
            self._publish(msg.header.stamp, result.centroid)
            self.counts['published'] += 1
        if self.debug and self.debug_pub is not None:
            dbg = Image()
            dbg.header = msg.header
            fill_image(dbg, self.tracker.debug_image(frame, result))
            self.debug_pub.publish(dbg)
        self.busy += time.perf_counter() - t0

    def _publish(self, stamp, xy):
        out = PointStamped()
        out.header.stamp = stamp
        out.header.frame_id = self.frame_id
        out.point.x, out.point.y = xy
        self.pub.publish(out)

    def report(self):
        c = self.counts
        if c['frames']:
            self.get_logger().info(
                f'{c["frames"]} frames, {c["published"]} centroids, {c["no_fish"]} without real fish, '
                f'{c["skipped"]} skipped; {1e3 * self.busy / c["frames"]:.2f} ms per frame')


def main(args=None):
    return run(TrackerNode, 'fish_tracker')


if __name__ == '__main__':
    sys.exit(main())
