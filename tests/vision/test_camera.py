"""fish_camera: sources (pure) and the node in its own process."""

import os
import shutil

import cv2
import numpy as np
import pytest
from helpers.graph import spin_until

from fish_vision.sources import (
    EndOfSource,
    FolderSource,
    Reopener,
    SourceError,
    VideoFileSource,
    next_delay,
    open_source,
    resolve_kind,
)


def write_video(path, n=20, size=(64, 48), fps=20.0):
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*'MJPG'), fps, size)
    assert out.isOpened()
    for k in range(n):
        f = np.full((size[1], size[0], 3), 10 * k % 250, np.uint8)
        out.write(f)
    out.release()
    return path


def test_resolve_kind_and_clear_errors(tmp_path):
    assert resolve_kind('0') == ('device', 0)
    assert resolve_kind('/dev/video3') == ('device', '/dev/video3')
    assert resolve_kind(str(tmp_path)) == ('folder', str(tmp_path))
    with pytest.raises(SourceError, match='parameter source: .* does not exist'):
        resolve_kind(str(tmp_path / 'nope.avi'))
    with pytest.raises(SourceError, match='parameter source is empty'):
        resolve_kind('')
    with pytest.raises(SourceError, match='parameter source_type'):
        resolve_kind('x', 'webcam')
    with pytest.raises(SourceError, match='cannot open camera'):
        open_source('/dev/video97')
    (tmp_path / 'bad.avi').write_bytes(b'garbage' * 100)
    with pytest.raises(SourceError, match='cannot open video file|no readable frame'):
        open_source(str(tmp_path / 'bad.avi'))
    with pytest.raises(SourceError, match='holds no images'):
        open_source(str(tmp_path))


def test_video_file_ends_or_loops(tmp_path):
    path = str(write_video(tmp_path / 'v.avi', n=5))
    src = VideoFileSource(path)
    assert src.rate == pytest.approx(20.0)
    frames = [src.read() for _ in range(5)]
    assert all(f.shape == (48, 64, 3) and f.dtype == np.uint8 for f in frames)
    with pytest.raises(EndOfSource, match='after 5 frames'):
        src.read()
    looping = VideoFileSource(path, loop=True)
    assert all(looping.read() is not None for _ in range(12))


def test_folder_source_sorted_skips_unreadable_and_converts(tmp_path):
    cv2.imwrite(str(tmp_path / 'b.png'), np.full((8, 8), 7, np.uint8))          # gray -> bgr8
    cv2.imwrite(str(tmp_path / 'a.png'), np.full((8, 8, 4), 3, np.uint8))       # bgra -> bgr8
    (tmp_path / 'c.png').write_bytes(b'broken')
    src = FolderSource(str(tmp_path))
    a, b = src.read(), src.read()
    assert a.shape == b.shape == (8, 8, 3) and a[0, 0, 0] == 3 and b[0, 0, 0] == 7
    with pytest.raises(EndOfSource):
        src.read()
    assert src.skipped == [str(tmp_path / 'c.png')]


def test_backoff_is_capped_exponential():
    d, seen = 0.0, []
    for _ in range(7):
        d = next_delay(d, 0.5, 2.0, 8.0)
        seen.append(d)
    assert seen == [0.5, 1.0, 2.0, 4.0, 8.0, 8.0, 8.0]


class FakeDevice:
    def __init__(self, world):
        self.world = world
        self.rate = None

    def read(self):
        return np.zeros((2, 2, 3), np.uint8) if self.world['present'] else None

    def close(self):
        pass


def test_reopener_recovers_a_vanished_device():
    world = {'present': True, 't': 0.0, 'opens': []}

    def opener():
        world['opens'].append(world['t'])
        if not world['present']:
            raise SourceError('cannot open camera')
        return FakeDevice(world)

    r = Reopener(FakeDevice(world), opener, clock=lambda: world['t'], failures=2, initial=0.5, maximum=2.0)
    assert r.read() is not None
    world['present'] = False
    for _ in range(40):                     # 4 s of 0.1 s ticks without the camera
        assert r.read() is None
        world['t'] += 0.1
    gaps = np.diff(world['opens'])
    assert list(np.round(gaps, 1)) == [1.0, 2.0]      # back-off 0.5 -> 1 -> 2 (capped)
    world['present'] = True
    t_back = world['t']
    while r.read() is None:
        world['t'] += 0.1
    assert world['t'] - t_back <= 2.0 + 1e-9 and r.reopened == 1
    assert any('lost' in e for e in r.events) and any('reopened' in e for e in r.events)


# --- the node -------------------------------------------------------------------------------------
def test_node_refuses_a_missing_source(processes, tmp_path):
    p = processes.ros2_run('fish_camera', 'camera_node', params={'source': str(tmp_path / 'missing.avi')})
    p.wait_for_output('parameter source', timeout=20)
    assert p.proc.wait(20) != 0


def test_node_publishes_a_file_then_exits_zero(processes, rclpy_node, tmp_path):
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    path = write_video(tmp_path / 'v.avi', n=100)   # 5 s at 20 fps: ample time for discovery
    got = []
    rclpy_node.create_subscription(Image, '/camera/image_raw', got.append, qos_profile_sensor_data)
    # fps 0 = the file's own 20 fps
    p = processes.ros2_run('fish_camera', 'camera_node', params={'source': str(path), 'fps': 0.0,
                                                                 'frame_id': 'cam0'})
    assert spin_until(rclpy_node, lambda: p.proc.poll() is not None, timeout=30)
    assert p.proc.returncode == 0, p.output
    assert 'end of video file' in p.output
    spin_until(rclpy_node, lambda: False, timeout=0.3)
    assert len(got) >= 30       # best effort, late-joining subscriber: most of the 100
    m = got[-1]
    assert (m.encoding, m.width, m.height, m.step, m.header.frame_id) == ('bgr8', 64, 48, 192, 'cam0')
    assert m.header.stamp.sec > 0


def test_node_reopens_a_device_that_vanishes(processes, rclpy_node, tmp_path):
    """A video file opened as a 'device': at its end reads fail like an unplugged camera; while the
    file is gone reopening fails (back-off); once it is back, frames flow again."""
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    path = write_video(tmp_path / 'dev.avi', n=15)
    shutil.copy(path, tmp_path / 'keep.avi')
    got = []
    rclpy_node.create_subscription(Image, '/camera/image_raw', got.append, qos_profile_sensor_data)
    p = processes.ros2_run('fish_camera', 'camera_node', params={
        'source': str(path), 'source_type': 'device', 'fps': 30.0, 'reopen_max_delay': 1.0})
    assert spin_until(rclpy_node, lambda: len(got) > 0, timeout=20), p.output
    os.unlink(path)                                     # the device vanishes
    p.wait_for_output('still unavailable', timeout=20)
    n_gone = len(got)
    spin_until(rclpy_node, lambda: False, timeout=1.0)
    shutil.copy(tmp_path / 'keep.avi', path)            # ... and comes back
    p.wait_for_output('camera reopened', timeout=20)
    assert spin_until(rclpy_node, lambda: len(got) > n_gone + 5, timeout=20), p.output
    assert p.proc.poll() is None                        # it never stopped
