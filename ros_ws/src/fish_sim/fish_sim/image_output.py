"""fish_sim ``output:=image``: the camera's view of the simulated rig on camera/image_raw, so the real
tracker closes the loop (camera_view.py renders; this class only wires ROS).

Per tick: the latest display/image (virtual_fish_display output:=headless) is warped into camera
coordinates as the backlit background, the school's fish are drawn over it as dark silhouettes around
the model's centroid, noise is added, and the frame is published (bgr8, sensor-data QoS, stamp = the
tick). ``truth`` is the centroid of the drawn real-fish pixels (viewport), which sim_node publishes on
sim/school_truth when publish_truth:=true. Until the first display frame arrives nothing is published
(a camera looking at a dark display is not a frame the tracker's background matches).
"""

import os

import cv2
import numpy as np
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image

from fish_core import topics
from fish_core.calibration import CalibrationError, load_calibration
from fish_core.image import FrameError, fill_image, image_to_bgr
from fish_core.paths import default_calibration_path
from fish_core.timing import stamp_to_seconds
from fish_node import Param, StartupError, declare_table
from fish_vision.camera_view import CameraView

FRAME_WAIT = 2.0      # s (wall): strict lockstep's longest wait for the display's frame of a tick

PARAMETERS = (
    Param('calibration', '', "calibration file (a..h, camera and display size; '' = "
          '$FISHRIG_ROOT/config/calibration.yaml)'),
    Param('camera_width', 0, 'image output: frame width (0 = the calibration camera_size)', 'px',
          lo=0, hi=16384),
    Param('camera_height', 0, 'image output: frame height (0 = the calibration camera_size)', 'px',
          lo=0, hi=16384),
    Param('fish_length', 0.12, 'image output, centroid model: real fish length (ibm: the model\'s body '
          'length)', 'viewport widths', lo=0.001, hi=0.5),
    Param('school_spread', 0.06, 'image output, centroid model: max fish offset from the centroid',
          'viewport units', lo=0.0, hi=0.5),
    Param('noise', 3.0, 'image output: sensor noise sigma', '8-bit levels', lo=0.0, hi=100.0),
    Param('camera_frame_id', 'camera', 'image output: header.frame_id'),
)


#: FISHRIG_SIM_IMAGE_FAST=0: the rendering as before issue 20's cuts (OpenCV's own thread count, the
#: camera background warped again every tick), for bench/bench_strict.py's A/B; the pixels are the
#: same either way. The cuts: OpenCV on one thread (a frame's operations are about a millisecond
#: each, and splitting them over threads on the 2 cores that the display, the tracker and the agent
#: share cost more wall, in wake-ups and threads descheduled mid-frame, than it saved), and the
#: background kept while the display's pixels stay the same.
FAST_ENV = 'FISHRIG_SIM_IMAGE_FAST'


class ImageOutput:
    def __init__(self, node):
        self.node = node
        self.fast = os.environ.get(FAST_ENV, '1') != '0'
        self.pipelined = self.fast      # strict lockstep: the next in-between tick's /clock goes out
        # before this tick's frame is rendered (sim_node._clock_ahead)
        if self.fast:
            cv2.setNumThreads(1)
        p = declare_table(node, PARAMETERS)
        path = p['calibration'] or default_calibration_path()
        try:
            cal = load_calibration(path)
        except CalibrationError as err:
            raise StartupError(f'bad parameter calibration: {err}') from None
        size = (p['camera_width'], p['camera_height'])
        if (size[0] == 0) != (size[1] == 0):
            raise StartupError('bad parameter camera_width/camera_height: give both or neither')
        seed = node.get_parameter('seed').value if node.has_parameter('seed') else 0
        self.view = CameraView(cal, size=size if size[0] else None, n_fish=node.cfg['n_fish'],
                               fish_length=p['fish_length'], spread=p['school_spread'], noise=p['noise'],
                               seed=None if seed is None or seed < 0 else seed + 1)
        self.pub = node.create_publisher(Image, topics.CAMERA_IMAGE, qos_profile_sensor_data)
        node.create_subscription(Image, topics.DISPLAY_IMAGE, self._on_display, qos_profile_sensor_data)
        self.display = None
        self.display_stamp = -1.0
        self.on_ready = None
        self.late_frames = 0
        self.truth = None
        self.published = 0
        self._warned = False
        self.msg = Image()
        self.msg.header.frame_id = p['camera_frame_id']
        self._background = None         # (display frame, the camera's view of it) of the last tick
        self.backgrounds_reused = 0
        node.get_logger().info(f'image output: {self.view.size[0]}x{self.view.size[1]} camera view of '
                               f'{cal.display_size[0]}x{cal.display_size[1]} display frames, '
                               f'calibration {path}')

    def _on_display(self, msg):
        try:
            frame = image_to_bgr(msg)
        except FrameError as err:
            self.node.guard.reject(topics.DISPLAY_IMAGE, err, 'display frame ignored')
            return
        if (frame.shape[1], frame.shape[0]) != tuple(self.view.cal.display_size):
            w, h = self.view.cal.display_size
            self.node.guard.reject(topics.DISPLAY_IMAGE, FrameError(
                f'frame is {frame.shape[1]}x{frame.shape[0]}, the calibration\'s display is {w}x{h}', 'size'),
                'display frame ignored')
            return
        self.display = frame
        self.display_stamp = stamp_to_seconds(msg.header.stamp)
        if self.on_ready is not None:
            self.on_ready()

    def ready(self, t, waited):
        """Strict lockstep: the camera frame of tick t shows the display's frame of tick t, so it waits
        for that one; after FRAME_WAIT wall seconds (a best-effort frame lost) it goes on with the
        latest, counted in ``late_frames``."""
        if self.display is not None and abs(self.display_stamp - t) < 1e-6:
            return True
        if waited > FRAME_WAIT and self.display is not None:
            self.late_frames += 1
            self.node.get_logger().warning(f'strict lockstep: no display/image for t={t:g} s '
                                           f'after {waited:.1f} s; '
                                           f'the camera frame shows the latest ({self.late_frames} so far)',
                                           throttle_duration_sec=10.0)
            return True
        return False

    def publish(self, stamp, core):
        if self.display is None:
            if not self._warned:
                self._warned = True
                self.node.get_logger().info('image output: waiting for display/image '
                                            '(display output:=headless)')
            return
        fish = core.model.fish()
        background = self._camera_background()
        if fish is None:        # the centroid model: fish of the view's own wander about its centroid
            self.view.step_fish(core.dt)
            frame, self.truth = self.view.render(self.display, core.model.position, background=background)
        else:                   # individual fish: each at its own place and heading; the truth is the
            # school's own measured centroid (its silhouettes in the model's raster), which the
            # drawn pixels' centroid matches to the rasters' resolution
            frame, _ = self.view.render(self.display, None, fish=fish, background=background)
            self.truth = core.model.position
        m = self.msg
        m.header.stamp = stamp
        fill_image(m, frame)
        self.pub.publish(m)
        self.published += 1

    def _camera_background(self):
        """The camera's view of the display frame (warp, gain, blur: most of a frame's rendering),
        computed again only when the display's pixels changed since the last tick (a hidden or
        resting group, a no-stimulus phase: the same frame); a copy, which render draws into."""
        if not self.fast:
            return None
        last = self._background
        if last is None or (last[0] is not self.display and not np.array_equal(last[0], self.display)):
            last = self._background = (self.display, self.view.background(self.display))
        else:
            self.backgrounds_reused += 1
            self._background = (self.display, last[1])
        return last[1].copy()

    def republish(self):
        if self.published:
            self.pub.publish(self.msg)

    def close(self):
        pass
