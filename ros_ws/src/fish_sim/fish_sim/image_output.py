"""fish_sim ``output:=image``: the camera's view of the simulated rig on /camera/image_raw, so the real
tracker closes the loop (camera_view.py renders; this class only wires ROS).

Per tick: the latest /display/image (virtual_fish_display output:=headless) is warped into camera
coordinates as the backlit background, the school's fish are drawn over it as dark silhouettes around
the model's centroid, noise is added, and the frame is published (bgr8, sensor-data QoS, stamp = the
tick). ``truth`` is the centroid of the drawn real-fish pixels (viewport), which sim_node publishes on
/sim/school_truth when publish_truth:=true. Until the first display frame arrives nothing is published
(a camera looking at a dark display is not a frame the tracker's background matches).
"""

import array
import os

from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image

from .camera_view import CameraView
from q_agent.ros_params import StartupError, declare


def default_calibration_path():
    return os.path.join(os.environ.get('FISHRIG_ROOT', os.getcwd()), 'config', 'calibration.yaml')


class ImageOutput:
    def __init__(self, node):
        import numpy as np
        from fish_tracker.calibration import CalibrationError, load_calibration
        from fish_tracker.image_msg import image_to_bgr

        self._np = np
        self._decode = image_to_bgr
        self.node = node
        p = {}
        p['calibration'] = declare(node, 'calibration', '', 'calibration file (a..h, camera and display size; '
                                   '"" = $FISHRIG_ROOT/config/calibration.yaml)')
        p['camera_width'] = declare(node, 'camera_width', 0, 'image output: frame width in pixels '
                                    '(0 = the calibration camera_size)', lo=0, hi=16384)
        p['camera_height'] = declare(node, 'camera_height', 0, 'image output: frame height in pixels '
                                     '(0 = the calibration camera_size)', lo=0, hi=16384)
        p['n_fish'] = declare(node, 'n_fish', 3, 'image output: real fish drawn around the centroid', lo=1, hi=50)
        p['fish_length'] = declare(node, 'fish_length', 0.12, 'image output: real fish length (viewport widths)',
                                   lo=0.001, hi=0.5)
        p['school_spread'] = declare(node, 'school_spread', 0.06, 'image output: max fish offset from the '
                                     'centroid (viewport units)', lo=0.0, hi=0.5)
        p['noise'] = declare(node, 'noise', 3.0, 'image output: sensor noise sigma (8-bit levels)', lo=0.0, hi=100.0)
        p['camera_frame_id'] = declare(node, 'camera_frame_id', 'camera', 'image output: header.frame_id')
        path = p['calibration'] or default_calibration_path()
        try:
            cal = load_calibration(path)
        except CalibrationError as err:
            raise StartupError(f'bad parameter calibration: {err}') from None
        size = (p['camera_width'], p['camera_height'])
        if (size[0] == 0) != (size[1] == 0):
            raise StartupError('bad parameter camera_width/camera_height: give both or neither')
        seed = node.get_parameter('seed').value if node.has_parameter('seed') else 0
        self.view = CameraView(cal, size=size if size[0] else None, n_fish=p['n_fish'],
                               fish_length=p['fish_length'], spread=p['school_spread'], noise=p['noise'],
                               seed=None if seed is None or seed < 0 else seed + 1)
        self.pub = node.create_publisher(Image, '/camera/image_raw', qos_profile_sensor_data)
        node.create_subscription(Image, '/display/image', self._on_display, qos_profile_sensor_data)
        self.display = None
        self.truth = None
        self.published = 0
        self._warned = False
        self.msg = Image()
        self.msg.header.frame_id = p['camera_frame_id']
        node.get_logger().info(f'image output: {self.view.size[0]}x{self.view.size[1]} camera view of '
                               f'{cal.display_size[0]}x{cal.display_size[1]} display frames, calibration {path}')

    def _on_display(self, msg):
        try:
            self.display = self._decode(msg)
        except ValueError as err:
            self.node.get_logger().error(f'/display/image unusable: {err}', throttle_duration_sec=10.0)

    def publish(self, stamp, core):
        if self.display is None:
            if not self._warned:
                self._warned = True
                self.node.get_logger().info('image output: waiting for /display/image (display output:=headless)')
            return
        self.view.step_fish(core.dt)
        frame, self.truth = self.view.render(self.display, core.model.position)
        m = self.msg
        m.header.stamp = stamp
        m.height, m.width = int(frame.shape[0]), int(frame.shape[1])
        m.encoding = 'bgr8'
        m.step = int(frame.strides[0])
        data = array.array('B')
        data.frombytes(frame.data)
        m.data = data
        self.pub.publish(m)
        self.published += 1

    def close(self):
        pass
