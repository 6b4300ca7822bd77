"""The tracker with the camera in its own process (source:=camera): Basler's camera emulation serves
rendered tank frames (ImageFileMode), the tracker node opens it itself, publishes the school's
centroid for every frame and camera/image_raw only as a low-rate preview. In a loopback-only network
namespace, as the other emulator tests (camera_helpers)."""

import time

import numpy as np
import pytest
from camera_helpers import Probe, rig_frames
from test_tracker_graph import rig_files  # noqa: F401 - the fixture


@pytest.mark.graph
def test_tracker_opens_the_camera_itself_and_publishes_a_preview(pylon_emulation, processes, small_rig,
                                                                 trained, tmp_path):
    folder, truths = rig_frames(tmp_path, small_rig, trained[1])
    probe = Probe(processes)
    tracker = processes.ros2_run('fish_tracker', 'tracker_node', params={
        'background_file': str(tmp_path / 'bg.png'), 'lut_file': str(tmp_path / 'lut.npz'),
        'calibration_file': str(tmp_path / 'cal.yaml'), 'roi': 'tank', 'source': 'camera',
        'camera_source': 'pylon://', 'camera_fps': 30.0, 'camera_width': 320, 'camera_height': 270,
        'camera_pixel_format': 'BGR8Packed', 'preview_rate': 1.0,
        'camera_features': f'TestImageSelector=Off;ImageFilename={folder};ImageFileMode=On'})
    tracker.wait_for_output('camera in this process: pylon:// (pylon, 30 fps)', timeout=30)
    probe.wait(40, timeout=40, proc=tracker, kind='centroid')
    frames, centroids = len(probe.frames), len(probe.records('centroid'))
    window = probe.collect(3.0)
    more = len(probe.records('centroid')) - centroids
    assert more >= 30, f'{more} centroids in 3 s from a 30 fps camera'     # every frame tracked
    assert 2 <= len(window) <= 5 and len(probe.frames) - frames == len(window)   # the 1 Hz preview
    assert {(w, h, enc) for _, _, w, h, enc in window} == {(320, 270, 'bgr8')}
    seen = set()
    for m in probe.records('centroid'):
        d = [np.hypot(m['x'] - tx, m['y'] - ty) for tx, ty in truths]
        assert min(d) < 0.02, (m, truths)                      # each centroid is one rendered school's
        seen.add(int(np.argmin(d)))
    assert len(seen) >= 4
    assert 'Traceback' not in tracker.output and tracker.proc.poll() is None


@pytest.mark.graph
@pytest.mark.parametrize('params, said', [
    ({'source': 'camera'}, 'bad parameter camera_source: required with source:=camera'),
    ({'source': 'camera', 'camera_source': '/nonexistent.avi'}, 'bad parameter camera_source: /nonexistent'),
    ({'source': 'camera', 'camera_source': 'pylon://', 'camera_pixel_format': 'YUV9'},
     'bad parameter camera_pixel_format:'),
    ({'source': 'files'}, 'bad parameter source:'),
    ({'preview_rate': 100.0}, 'bad parameter preview_rate:'),
])
def test_bad_camera_parameters_end_the_tracker_at_start(processes, rig_files, params, said):  # noqa: F811
    proc = processes.ros2_run('fish_tracker', 'tracker_node', params={**rig_files, **params})
    assert proc.proc.wait(60) == 2
    proc.wait_for_output(said, timeout=5)


@pytest.mark.graph
def test_tracker_reads_a_folder_itself_tracks_every_frame_and_ends_with_it(processes, rclpy_node, small_rig,
                                                                           trained, tmp_path):
    """source:=camera on a folder of frames: looping at camera_fps, a centroid per frame with
    increasing capture stamps; not looping (and as fast as tracked: a folder has no rate of its own),
    exit 0 at the folder's end."""
    from geometry_msgs.msg import PointStamped
    from helpers.graph import spin_until

    folder, truths = rig_frames(tmp_path, small_rig, trained[1])
    files = {k: str(tmp_path / v) for k, v in (('background_file', 'bg.png'), ('lut_file', 'lut.npz'),
                                               ('calibration_file', 'cal.yaml'))}
    got = []
    rclpy_node.create_subscription(PointStamped, '/school/centroid', got.append, 100)
    tracker = processes.ros2_run('fish_tracker', 'tracker_node', params={
        **files, 'source': 'camera', 'camera_source': str(folder), 'camera_loop': True, 'camera_fps': 20.0})
    assert spin_until(rclpy_node, lambda: len(got) >= 12, 40), tracker.output
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in got]
    assert stamps == sorted(stamps)
    assert all(min(np.hypot(m.point.x - tx, m.point.y - ty) for tx, ty in truths) < 0.02 for m in got)
    t0 = time.monotonic()
    assert tracker.stop() == 0 and time.monotonic() - t0 < 2.0      # Ctrl-C while the grab thread runs
    once = processes.ros2_run('fish_tracker', 'tracker_node', params={
        **files, 'source': 'camera', 'camera_source': str(folder), 'preview_rate': 0.0})
    assert once.proc.wait(60) == 0
    once.wait_for_output('end of image folder', timeout=5)
    assert 'tracked 6 frames' in once.output and 'Traceback' not in once.output
