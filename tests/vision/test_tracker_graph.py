"""The tracker node in its own process (ros2 run), fed rendered frames by a test publisher."""

import numpy as np
import pytest
from helpers.graph import spin_until

from fish_core.calibration import save_calibration
from fish_core.image import fill_image, image_to_bgr
from fish_vision.background import save_background


@pytest.fixture
def rig_files(tmp_path, small_rig, trained):   # the LUT is colour-only: the 640x540 rig's serves
    save_background(tmp_path / 'bg.png', small_rig.background)
    trained[1].save(tmp_path / 'lut.npz')
    save_calibration(tmp_path / 'cal.yaml', small_rig.cal)
    return {'background_file': str(tmp_path / 'bg.png'), 'lut_file': str(tmp_path / 'lut.npz'),
            'calibration_file': str(tmp_path / 'cal.yaml'), 'kernel_size': 3, 'diagnostics_period': 1.0}


def start_tracker(processes, rclpy_node, rig_files):
    """The tracker node running on the rig files -> (process, received centroids, image publisher)."""
    from geometry_msgs.msg import PointStamped, Vector3Stamped
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    node = processes.ros2_run('fish_tracker', 'tracker_node', params=rig_files)
    node.wait_for_output('tracker ready', timeout=30)
    got = []
    rclpy_node.create_subscription(PointStamped, '/school/centroid', got.append, 10)
    node.spreads = []
    rclpy_node.create_subscription(Vector3Stamped, '/school/spread', node.spreads.append, 10)
    pub = rclpy_node.create_publisher(Image, '/camera/image_raw', qos_profile_sensor_data)
    assert spin_until(rclpy_node, lambda: pub.get_subscription_count() > 0, timeout=20)
    return node, got, pub


def test_tracker_node_publishes_centroids_and_survives_bad_frames(processes, rclpy_node, rig_files,
                                                                  small_rig, trained):
    from sensor_msgs.msg import Image

    from fish_vision.pipeline import Tracker

    node, got, pub = start_tracker(processes, rclpy_node, rig_files)

    frames = {}
    rng = np.random.default_rng(4)
    for k in range(8):
        school = tuple(rng.uniform(0.2, 0.8, 2))
        img, truth = small_rig.view.render(small_rig.display((school[0] + 0.03, school[1]), seed=k), school)
        msg = fill_image(Image(), img)
        msg.header.stamp.sec, msg.header.stamp.nanosec = 1000 + k, 5
        msg.header.frame_id = 'camera'
        frames[1000 + k] = (msg, truth)

    bad = Image()
    fill_image(bad, np.zeros((10, 10, 3), np.uint8))                   # wrong size vs background
    mono = Image(height=270, width=320, encoding='mono8', step=320, data=bytes(320 * 270))
    empty = Image()

    seen = {}

    def send(msg):                   # paced: the subscriber keeps the last 5 (sensor-data QoS)
        pub.publish(msg)
        spin_until(rclpy_node, lambda: False, timeout=0.05)

    for b in (bad, mono, empty):
        send(b)
    for _ in range(10):              # best effort: resend until every frame had its centroid
        for sec, (msg, _) in frames.items():
            if sec not in seen:
                send(msg)
        spin_until(rclpy_node, lambda: False, timeout=0.5)
        for m in got:
            seen[m.header.stamp.sec] = m
        if len(seen) == len(frames):
            break
    assert set(seen) == set(frames), node.output[-3000:]
    for sec, m in seen.items():
        truth = frames[sec][1]
        assert m.header.frame_id == 'viewport' and m.header.stamp.nanosec == 5
        assert np.isfinite(m.point.x) and np.isfinite(m.point.y)
        assert np.hypot(m.point.x - truth[0], m.point.y - truth[1]) < 0.01
    # beside each centroid its spread, stamped alike: the pipeline's second-order moments of that frame
    spreads = {m.header.stamp.sec: m for m in node.spreads}
    assert set(frames) <= set(spreads), sorted(spreads)
    local = Tracker(small_rig.background, trained[1], calibration=small_rig.cal, kernel_size=3)
    for sec in frames:
        m = spreads[sec]
        assert m.header.frame_id == 'viewport' and m.header.stamp.nanosec == 5
        want = local.process(image_to_bgr(frames[sec][0])).spread
        assert np.allclose((m.vector.x, m.vector.y, m.vector.z), want, rtol=1e-12, atol=0)
        assert m.vector.x > 0 and m.vector.y > 0
    node.wait_for_output('frame skipped', timeout=10)
    out = node.output
    assert 'unsupported encoding' in out or 'empty image' in out or 'background' in out
    assert node.proc.poll() is None        # still running after the bad frames


def test_virtual_only_frames_give_no_centroid_but_a_diagnostic(processes, rclpy_node, rig_files, small_rig):
    from sensor_msgs.msg import Image

    node, got, pub = start_tracker(processes, rclpy_node, rig_files)
    img, truth = small_rig.view.render(small_rig.display((0.5, 0.5)), None)
    msg = fill_image(Image(), img)
    for _ in range(10):
        pub.publish(msg)
        spin_until(rclpy_node, lambda: False, timeout=0.2)
    node.wait_for_output('no real-fish pixels', timeout=10)
    assert got == []


@pytest.mark.parametrize('param,value,why', [
    ('background_file', '/nonexistent/bg.png', 'parameter background_file'),
    ('lut_file', '/nonexistent/lut.npz', 'parameter lut_file'),
    ('calibration_file', '/nonexistent/cal.yaml', 'parameter calibration_file'),
])
def test_tracker_node_refuses_bad_files(processes, rig_files, param, value, why):
    params = dict(rig_files, **{param: value})
    node = processes.ros2_run('fish_tracker', 'tracker_node', params=params)
    node.wait_for_output(why, timeout=30)
    assert node.proc.wait(20) != 0
