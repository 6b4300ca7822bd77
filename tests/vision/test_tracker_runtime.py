"""The tracker's runtime tuning (what the console's set-up page uses): threshold, opening and kernel
set while it runs, background and calibration files re-read on request, the debug image switched on;
bad values refused with the reason and the running tracker left as it was."""

import numpy as np
import pytest
from helpers.graph import set_parameters, spin_until
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image
from test_tracker_graph import rig_files, start_tracker  # noqa: F401 - the fixture

from fish_core.calibration import Calibration, save_calibration
from fish_core.image import fill_image

pytestmark = pytest.mark.graph


def set_params(node, **values):
    return set_parameters(node, '/fish_tracker', **values)[0]


def test_tuning_and_rereading_at_runtime(processes, rclpy_node, rig_files, small_rig, tmp_path):  # noqa: F811
    proc, got, pub = start_tracker(processes, rclpy_node, rig_files)
    debug = []
    rclpy_node.create_subscription(Image, '/tracker/debug_image', debug.append, qos_profile_sensor_data)
    img, truth = small_rig.view.render(small_rig.display((0.63, 0.5), seed=1), (0.6, 0.5))
    msg = fill_image(Image(), img)

    def centroid():
        n = len(got)
        for _ in range(40):
            pub.publish(msg)
            if spin_until(rclpy_node, lambda: len(got) > n, 0.1):
                return got[-1].point.x, got[-1].point.y
        raise AssertionError('no centroid')

    x0, y0 = centroid()
    assert (x0, y0) == pytest.approx(truth, abs=0.01)
    assert not debug
    r = set_params(rclpy_node, threshold=60.0, opening_iterations=1, kernel_size=5, debug=True)
    assert r.successful, r.reason
    assert spin_until(rclpy_node, lambda: 'tracker parameters now' in proc.output, 5)
    centroid()
    assert spin_until(rclpy_node, lambda: bool(debug) or pub.publish(msg), 10)
    assert (debug[-1].width, debug[-1].height) == (img.shape[1], img.shape[0])
    # refused: out of range (descriptor), a missing file, a start-up-only parameter
    assert not set_params(rclpy_node, threshold=500.0).successful
    r = set_params(rclpy_node, background_file=str(tmp_path / 'missing.png'))
    assert not r.successful and 'bad parameter background_file' in r.reason and 'missing.png' in r.reason
    r = set_params(rclpy_node, frame_id='cam')
    assert not r.successful and 'read-only' in r.reason
    r = set_params(rclpy_node, lut_file=str(tmp_path / 'no_lut.npz'))
    assert not r.successful and 'bad parameter lut_file' in r.reason and 'no_lut.npz' in r.reason
    # hostile files: a corrupt LUT and a truncated background are refused with a warning, no traceback
    (tmp_path / 'corrupt_lut.npz').write_bytes(b'PK\x03\x04 not a zip at all' * 10)
    r = set_params(rclpy_node, lut_file=str(tmp_path / 'corrupt_lut.npz'))
    assert not r.successful and 'corrupt_lut.npz' in r.reason
    (tmp_path / 'cut.png').write_bytes(open(rig_files['background_file'], 'rb').read()[:200])
    r = set_params(rclpy_node, background_file=str(tmp_path / 'cut.png'))
    assert not r.successful and 'cut.png' in r.reason
    assert spin_until(rclpy_node, lambda: 'set_parameters: change refused' in proc.output, 5)
    assert centroid() == pytest.approx((x0, y0), abs=0.01)       # still tracking, as it was
    assert set_params(rclpy_node, lut_file=rig_files['lut_file']).successful      # re-read
    # a new calibration file is read when named: the centroid moves by the new map
    shifted = Calibration(
        **{**{k: getattr(small_rig.cal, k) for k in 'abcdefgh'}, 'b': small_rig.cal.b + 0.1},
        camera_size=small_rig.cal.camera_size,
        display_size=small_rig.cal.display_size,
    )
    save_calibration(tmp_path / 'cal2.yaml', shifted)
    r = set_params(rclpy_node, calibration_file=str(tmp_path / 'cal2.yaml'))
    assert r.successful, r.reason
    x1, y1 = centroid()
    assert x1 == pytest.approx(x0 + 0.1, abs=0.01) and y1 == pytest.approx(y0, abs=0.01)
    # the background re-read: an all-black background makes the whole frame foreground
    from fish_vision.background import save_background

    save_background(tmp_path / 'black.png', np.zeros_like(small_rig.background))
    assert set_params(rclpy_node, background_file=str(tmp_path / 'black.png')).successful
    x2, _ = centroid()
    assert abs(x2 - x1) > 0.05
    assert proc.proc.poll() is None
