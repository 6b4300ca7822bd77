"""Thin ROS wrapper of the tracker pipeline: /camera/image_raw -> /school/centroid (viewport frame)."""

import os
import sys
import time

import rclpy
from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image

from .calibration import Calibration, CalibrationError, load_calibration
from .classifier import ColourLut, ModelError
from .image_msg import fill_image, image_to_bgr
from .pipeline import FrameError, Tracker, load_background


class StartupError(Exception):
    pass


def resolve_path(path):
    """A relative path that does not exist from the working directory is tried under $FISHRIG_ROOT
    (graph configurations name files like config/sim/background.png)."""
    if path and not os.path.isabs(path) and not os.path.exists(path) and os.environ.get('FISHRIG_ROOT'):
        candidate = os.path.join(os.environ['FISHRIG_ROOT'], path)
        if os.path.exists(candidate):
            return candidate
    return path


class TrackerNode(Node):
    def __init__(self):
        super().__init__('fish_tracker')
        P = ParameterDescriptor
        self.declare_parameter('background_file', '', P(
            description='background image p~ (PNG from tools/background); required'))
        self.declare_parameter('lut_file', '', P(
            description='colour LUT .npz from tools/train_classifier; empty = every foreground pixel is real '
                        '(nothing displayed)'))
        self.declare_parameter('calibration_file', '', P(
            description='calibration YAML (tools/calibrate); empty = camera frame covers the viewport exactly'))
        self.declare_parameter('threshold', 40.0, P(
            description='background subtraction threshold theta on ||p - p~|| (BGR units, 0..441.7)',
            floating_point_range=[FloatingPointRange(from_value=0.5, to_value=441.0, step=0.0)]))
        self.declare_parameter('opening_iterations', 2, P(
            description='erosions (then as many dilations) of the opening, step 3',
            integer_range=[IntegerRange(from_value=0, to_value=20, step=1)]))
        self.declare_parameter('kernel_size', 3, P(
            description='opening structuring element (ellipse) size in pixels',
            integer_range=[IntegerRange(from_value=1, to_value=31, step=1)]))
        self.declare_parameter('frame_id', 'viewport', P(description='frame_id of /school/centroid'))
        self.declare_parameter('debug', False, P(description='publish /tracker/debug_image (mask overlay)'))
        self.declare_parameter('diagnostics_period', 10.0, P(
            description='seconds between diagnostic summaries and between repeated frame errors',
            floating_point_range=[FloatingPointRange(from_value=0.1, to_value=3600.0, step=0.0)]))
        g = lambda name: self.get_parameter(name).value  # noqa: E731
        bg_path = resolve_path(g('background_file'))
        if not bg_path:
            raise StartupError('parameter background_file is required (a PNG written by tools/background)')
        try:
            background = load_background(bg_path)
        except FrameError as err:
            raise StartupError(f'parameter background_file: {err}') from None
        lut = None
        if g('lut_file'):
            try:
                lut = ColourLut.load(resolve_path(g('lut_file')))
            except ModelError as err:
                raise StartupError(f'parameter lut_file: {err}') from None
        calibration = None
        if g('calibration_file'):
            try:
                calibration = load_calibration(resolve_path(g('calibration_file')))
            except CalibrationError as err:
                raise StartupError(f'parameter calibration_file: {err}') from None
        else:
            calibration = Calibration.for_sizes((background.shape[1], background.shape[0]))
        try:
            self.tracker = Tracker(background, lut, threshold=g('threshold'),
                                   opening_iterations=g('opening_iterations'), kernel_size=g('kernel_size'),
                                   calibration=calibration)
        except ValueError as err:
            raise StartupError(str(err)) from None
        if tuple(calibration.camera_size) != (background.shape[1], background.shape[0]):
            self.get_logger().warn(
                f'calibration was measured at {calibration.camera_size[0]}x{calibration.camera_size[1]}, frames '
                f'are {background.shape[1]}x{background.shape[0]}: pixel coordinates are rescaled before mapping')
        self.frame_id = g('frame_id')
        self.debug = bool(g('debug'))
        self.period = float(g('diagnostics_period'))
        self.pub = self.create_publisher(PointStamped, '/school/centroid', 10)
        self.debug_pub = self.create_publisher(Image, '/tracker/debug_image', qos_profile_sensor_data) \
            if self.debug else None
        self.sub = self.create_subscription(Image, '/camera/image_raw', self.on_image, qos_profile_sensor_data)
        self.counts = dict(frames=0, published=0, no_fish=0, skipped=0)
        self.busy = 0.0
        self.create_timer(self.period, self.report)
        self.get_logger().info(
            f'tracker ready: background {bg_path} ({self.tracker.width}x{self.tracker.height}), '
            f'classifier {lut.source if lut else "none (all foreground real)"}, threshold {self.tracker.threshold}, '
            f'opening {self.tracker.opening_iterations}x kernel {self.tracker.kernel_size}')

    def on_image(self, msg):
        self.counts['frames'] += 1
        t0 = time.perf_counter()
        try:
            frame = image_to_bgr(msg)
            result = self.tracker.process(frame, want_mask=self.debug)
        except FrameError as err:
            self.counts['skipped'] += 1
            self.get_logger().error(f'frame skipped: {err}', throttle_duration_sec=self.period)
            return
        if result.centroid is None:
            self.counts['no_fish'] += 1
            self.get_logger().warn(
                f'no real-fish pixels (foreground {result.n_foreground}, real {result.n_real}); no centroid '
                f'({self.counts["no_fish"]} such frames so far)', throttle_duration_sec=self.period)
        else:
            out = PointStamped()
            out.header.stamp = msg.header.stamp
            out.header.frame_id = self.frame_id
            out.point.x, out.point.y = result.centroid
            self.pub.publish(out)
            self.counts['published'] += 1
        if self.debug_pub is not None:
            dbg = Image()
            dbg.header = msg.header
            fill_image(dbg, self.tracker.debug_image(frame, result))
            self.debug_pub.publish(dbg)
        self.busy += time.perf_counter() - t0

    def report(self):
        c = self.counts
        if c['frames']:
            self.get_logger().info(
                f'{c["frames"]} frames, {c["published"]} centroids, {c["no_fish"]} without real fish, '
                f'{c["skipped"]} skipped; {1e3 * self.busy / c["frames"]:.2f} ms per frame')


def describe_parameter_error(err):
    """rclpy's declare-time ParameterException ('<why>: <name>') -> 'bad parameter <name>: <why>'."""
    why, _, name = str(err).rpartition(': ')
    return f'bad parameter {name}: {why}' if why else f'bad parameter: {err}'

def main(args=None):
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = TrackerNode()
        rclpy.spin(node)
    except StartupError as err:
        rclpy.logging.get_logger('fish_tracker').error(str(err))
        code = 2
    except ParameterException as err:   # a value outside its descriptor's range or of the wrong type
        rclpy.logging.get_logger('fish_tracker').error(describe_parameter_error(err))
        code = 2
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
