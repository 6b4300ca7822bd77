"""A rig not set up yet (issue 22): with wait_for_files the tracker starts without its background,
classifier and calibration, publishes no centroid, says once (log and /diagnostics) what is missing and
how to make it, and tracks as soon as the files appear (polled, or re-read when the console sets the
parameter); a file that exists but is bad is still refused (exit 2 at start)."""

import shutil

import pytest
from helpers.graph import spin_until
from test_tracker_graph import rig_files  # noqa: F401 - the fixture
from test_tracker_runtime import set_params

from fish_core.image import fill_image

pytestmark = pytest.mark.graph


def _absent(files, tmp_path):
    """The rig files moved aside: the parameters name paths that do not exist yet."""
    aside = tmp_path / 'aside'
    aside.mkdir()
    for key in ('background_file', 'lut_file', 'calibration_file'):
        shutil.move(files[key], aside)
    return aside


def _start_waiting(processes, rclpy_node, params):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PointStamped
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    diags, got = [], []
    rclpy_node.create_subscription(DiagnosticArray, '/diagnostics', diags.append, 10)
    rclpy_node.create_subscription(PointStamped, '/school/centroid', got.append, 10)
    pub = rclpy_node.create_publisher(Image, '/camera/image_raw', qos_profile_sensor_data)
    node = processes.ros2_run('fish_tracker', 'tracker_node', params=dict(params, wait_for_files=True))
    node.wait_for_output('waiting for set-up', timeout=30)
    assert spin_until(rclpy_node, lambda: pub.get_subscription_count() > 0, timeout=20)
    return node, diags, got, pub


def _feed(rclpy_node, pub, msg, until, timeout):
    def step():
        pub.publish(msg)
        return until()
    return spin_until(rclpy_node, step, timeout=timeout)


def test_waits_for_missing_files_then_tracks(processes, rclpy_node, rig_files, small_rig, tmp_path):  # noqa: F811
    from sensor_msgs.msg import Image

    aside = _absent(rig_files, tmp_path)
    node, diags, got, pub = _start_waiting(processes, rclpy_node, rig_files)
    out = node.output
    assert out.count('waiting for set-up') == 1
    for what, tool in (('background', 'tools/background'), ('classifier', 'tools/train_classifier'),
                       ('calibration', 'tools/calibrate')):
        assert f'no {what} yet' in out and tool in out and "console's Set-up tab" in out
    img, truth = small_rig.view.render(small_rig.display((0.63, 0.5), seed=1), (0.6, 0.5))
    msg = fill_image(Image(), img)

    def waiting_diag():
        return any(s.message.startswith('waiting for set-up') and 'background' in s.message
                   for d in diags for s in d.status)
    assert _feed(rclpy_node, pub, msg, waiting_diag, 15)
    assert got == [] and node.proc.poll() is None
    # the files appear (as tools/background etc. write them): picked up by the poll, no restart
    shutil.move(str(aside / 'lut.npz'), rig_files['lut_file'])
    shutil.move(str(aside / 'cal.yaml'), rig_files['calibration_file'])
    node.wait_for_output('no background yet', timeout=5)
    spin_until(rclpy_node, lambda: False, timeout=3)
    assert got == []
    shutil.move(str(aside / 'bg.png'), rig_files['background_file'])
    node.wait_for_output('tracker ready', timeout=15)
    assert _feed(rclpy_node, pub, msg, lambda: bool(got), 15), node.output[-2000:]
    assert (got[-1].point.x, got[-1].point.y) == pytest.approx(truth, abs=0.01)
    assert node.output.count('waiting for set-up') == 2        # once at start, once after the LUT + cal


def test_console_reread_starts_tracking_and_bad_files_are_refused(processes, rclpy_node, rig_files,  # noqa: F811
                                                                   small_rig, tmp_path):
    from sensor_msgs.msg import Image

    aside = _absent(rig_files, tmp_path)
    params = dict(rig_files, diagnostics_period=30.0)     # the poll, not a report, must do it
    node, diags, got, pub = _start_waiting(processes, rclpy_node, params)
    # a bad file named while waiting is refused with the reason, the tracker keeps waiting
    (tmp_path / 'cut.png').write_bytes(open(aside / 'bg.png', 'rb').read()[:200])
    r = set_params(rclpy_node, background_file=str(tmp_path / 'cut.png'))
    assert not r.successful and 'bad parameter background_file' in r.reason and 'cut.png' in r.reason
    # the console writes the files and names them: tracking at once
    for key, name in (('lut_file', 'lut.npz'), ('calibration_file', 'cal.yaml'),
                      ('background_file', 'bg.png')):
        shutil.copy(aside / name, tmp_path / ('new_' + name))
        assert set_params(rclpy_node, **{key: str(tmp_path / ('new_' + name))}).successful
    node.wait_for_output('tracker ready', timeout=5)
    img, truth = small_rig.view.render(small_rig.display((0.63, 0.5), seed=1), (0.6, 0.5))
    assert _feed(rclpy_node, pub, fill_image(Image(), img), lambda: bool(got), 15)
    assert (got[-1].point.x, got[-1].point.y) == pytest.approx(truth, abs=0.01)


def test_bad_file_is_refused_at_start_even_when_waiting(processes, rig_files, tmp_path):  # noqa: F811
    (tmp_path / 'cut.png').write_bytes(open(rig_files['background_file'], 'rb').read()[:200])
    params = dict(rig_files, background_file=str(tmp_path / 'cut.png'), wait_for_files=True)
    node = processes.ros2_run('fish_tracker', 'tracker_node', params=params)
    node.wait_for_output('bad parameter background_file', timeout=30)
    assert node.proc.wait(20) == 2
