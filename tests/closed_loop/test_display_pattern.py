"""virtual_fish_display's runtime parameters for the console: the ArUco calibration pattern at the
pixels it announces on display/calibration_pattern, and the pause (background only). Separate
process, real DDS, the test owns /clock."""

import json

import cv2
import numpy as np
import pytest
from helpers.graph import LARGE_IMAGES_ENV, set_parameters, spin_until
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from test_display_node import Rig

pytestmark = pytest.mark.graph


def set_params(node, **values):
    return set_parameters(node, '/virtual_fish_display', **values)


@pytest.fixture
def display(processes, rclpy_node):
    proc = processes.ros2_run(
        'virtual_fish_display',
        'display_node',
        params=dict(output='headless', frame_rate=10.0, use_sim_time='true'),
        env=LARGE_IMAGES_ENV,
    )
    proc.wait_for_output('virtual_fish_display ready')
    rig = Rig(rclpy_node)
    while not rig.virtual:
        rig.tick()
        spin_until(rclpy_node, lambda: bool(rig.virtual), 0.1)
    rig.proc = proc
    return rig


def test_aruco_pattern_is_shown_where_announced_and_pause_hides_the_fish(display):
    rig, node = display, display.node
    infos = []
    latched = QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
    )
    node.create_subscription(
        String, '/display/calibration_pattern', lambda m: infos.append(json.loads(m.data)), latched
    )
    assert spin_until(node, lambda: infos, 10) and infos[-1] == {'shown': False}
    assert all(r.successful for r in set_params(node, calibration_pattern='aruco'))
    assert spin_until(node, lambda: infos[-1].get('shown'), 10)
    info = infos[-1]
    assert (
        info['dictionary'] == 'DICT_4X4_50'
        and info['display_size'] == [1366, 768]
        and len(info['markers']) == 12
    )
    t_on = rig.t
    _, img = rig.image_after(t_on + 0.2)
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    corners, ids, _ = det.detectMarkers(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    assert ids is not None and len(ids) == 12
    shown = {m['id']: np.array(m['corners']) for m in info['markers']}
    for c, i in zip(corners, ids.ravel()):
        assert np.abs(c.reshape(4, 2) - shown[int(i)]).max() < 1.0  # found where announced
    for _ in range(5):
        rig.tick()
        spin_until(node, lambda: False, 0.05)
    spin_until(node, lambda: False, 0.3)
    assert not [s for s, _, _ in rig.virtual if s > t_on + 0.15]  # no virtual fish while the markers show
    # refused values say why, and leave the pattern as it was
    res = set_params(node, calibration_pattern='chessboard')
    assert not res[0].successful and 'calibration_pattern' in res[0].reason
    assert not set_params(node, paused='yes')[0].successful
    assert spin_until(node, lambda: 'set_parameters: change refused' in rig.proc.output, 5), rig.proc.output
    assert all(r.successful for r in set_params(node, calibration_pattern='none'))
    assert spin_until(node, lambda: infos[-1] == {'shown': False}, 10)
    # paused: background only, no /virtual/centroid
    assert all(r.successful for r in set_params(node, paused=True))
    t_p = rig.t
    for _ in range(5):
        rig.tick()
        spin_until(node, lambda: False, 0.05)
    _, img = rig.image_after(t_p + 0.3)
    assert (img == img[0, 0]).all()
    spin_until(node, lambda: False, 0.3)
    assert not [s for s, _, _ in rig.virtual if s > t_p + 0.15]
    assert all(r.successful for r in set_params(node, paused=False))
    rig.run(0.5)
    assert [s for s, _, _ in rig.virtual if s > t_p + 0.3]
    assert 'display paused' in rig.proc.output and 'ArUco calibration pattern' in rig.proc.output


def test_no_pattern_without_pixels(processes, rclpy_node):
    proc = processes.ros2_run('virtual_fish_display', 'display_node', params=dict(output='none'))
    proc.wait_for_output('virtual_fish_display ready')
    res = set_params(rclpy_node, calibration_pattern='aruco')
    assert not res[0].successful and 'output none' in res[0].reason
    # and at start-up: one line naming the parameter, exit code 2
    bad = processes.ros2_run('virtual_fish_display', 'display_node',
                             params=dict(output='none', calibration_pattern='aruco'))
    assert bad.proc.wait(30) == 2
    assert 'bad parameter calibration_pattern' in bad.output and 'Traceback' not in bad.output, bad.output
