"""pylon:// against Basler's camera emulation (pypylon, PYLON_CAMEMU=1; in a loopback-only network
namespace, since pylon's GigE transport layer broadcasts discovery): the source in this process, the
camera node as its own `ros2 run` process, and the tracker in the loop on the emulated frames."""

import numpy as np
import pytest
from camera_helpers import Probe, check_hardware_trigger_waits, check_stamps, median_interval, rig_frames

from fish_vision.genicam import NO_FRAME, Grab, GrabLoop, camera_settings
from fish_vision.sources import Reopener

SERIAL = '0815-0000'          # the emulated camera's serial number


@pytest.mark.graph
def test_pylon_source_survives_removal_and_counts_failed_buffers(pylon_emulation):
    """The emulation can fake a device removal (FirePnPCallback) and failed buffers (ForceFailedBuffer):
    the node's own Reopener and grab loop close the removed camera, reopen it and publish again."""
    from fish_vision.pylon_source import PylonSource, list_cameras

    assert any(SERIAL in line for line in list_cameras())
    settings = camera_settings({'fps': 50.0, 'width': 128, 'height': 96, 'pixel_format': 'BayerRG8'})
    opened = []

    def opener():
        opened.append(PylonSource(SERIAL, settings))
        return opened[-1]

    published, logs = [], []
    loop = GrabLoop(Reopener(opener(), opener, failures=3, initial=0.1, maximum=0.2),
                    lambda g, s: published.append(s), lambda lvl, text: logs.append(text))
    try:
        while len(published) < 5:
            loop.step()
        cam = opened[0]
        assert cam.counters()['received'] >= 5 and published == sorted(published)
        cam.cam.ForceFailedBufferCount.Value = 3
        cam.cam.ForceFailedBuffer.Execute()
        kinds = [cam.read() for _ in range(8)]
        assert kinds.count(NO_FRAME) == 3 and all(isinstance(k, Grab) for k in kinds if k is not NO_FRAME)
        counters = cam.counters()
        assert counters['incomplete'] == 3 and counters['stream.Failed_Buffer_Count'] == 3
        try:
            cam.cam.FirePnPCallback.Execute()                 # "the camera has been physically removed"
        except Exception:  # pylon raises the removal out of the command as well
            pass
        n = len(published)
        for _ in range(200):
            loop.step()
            if len(opened) > 1 and len(published) >= n + 5:
                break
        assert any('camera lost after 3 failed reads' in t for t in logs), logs
        assert any('camera reopened (reopen #1)' in t for t in logs) and len(published) >= n + 5
        assert cam.cam is None                                 # the removed camera was closed
    finally:
        loop.reopener.close()


@pytest.mark.graph
def test_pylon_node_streams_bayer_at_rate_and_size_and_reads_back_exposure(pylon_emulation, processes):
    frames = Probe(processes, set_after=(100, 'fish_camera', 'exposure=2500.4'))
    node = processes.ros2_run('fish_camera', 'camera_node', params={
        'source': f'pylon://{SERIAL}', 'fps': 25.0, 'width': 320, 'height': 256, 'offset_x': 64,
        'offset_y': 32, 'exposure': 3000.0, 'gain': 2.0, 'pixel_format': 'BayerRG8', 'stats_period': 1.0})
    node.wait_for_output('camera open', timeout=30)
    assert 'Basler Emulation serial 0815-0000' in node.output
    assert '320x256+64+32 BayerRG8, trigger free, 25 fps, exposure 3000 us' in node.output
    frames.wait(5, timeout=30, proc=node)
    window = frames.collect(3.0)
    assert len(window) >= 25, f'{len(window)} frames in 3 s at 25 fps'
    assert {(w, h, enc) for _, _, w, h, enc in window} == {(320, 256, 'bgr8')}
    assert frames.records('frame')[-1]['std'] > 1.0         # the emulator's test pattern, demosaiced
    # the emulation stamps every frame 0: the node says so and stamps the arrival instead
    assert 'the camera gives no timestamps' in node.output
    check_stamps(frames.frames, bound_s=0.5)
    assert abs(median_interval(window) - 1 / 25) < 0.5 / 25
    assert frames.wait_for('set', lambda r: True, timeout=30, proc=node)['results'][0]['successful']
    node.wait_for_output('exposure set to 2500.4 us (camera reads back 2500 us)', timeout=10)
    values = frames.wait_for('diag', lambda r: r['values'].get('exposure_us') == '2500', timeout=20)['values']
    assert values['stream.Failed_Buffer_Count'] == '0' and int(values['received']) > 25
    assert node.proc.poll() is None


@pytest.mark.graph
def test_pylon_node_software_and_hardware_trigger_and_a_wrong_serial(pylon_emulation, processes):
    frames = Probe(processes)
    node = processes.ros2_run('fish_camera', 'camera_node', params={
        'source': 'pylon://', 'trigger_mode': 'software', 'fps': 8.0, 'width': 200, 'height': 100,
        'pixel_format': 'Mono14'})
    node.wait_for_output('camera open', timeout=30)
    # the notes are logged just after 'camera open': waited for, not looked up at once
    node.wait_for_output('camera refused pixel_format=Mono14 (runs Mono8; offers Mono8, Mono10, Mono12',
                         timeout=10)
    frames.wait(6, timeout=30, proc=node)
    window = frames.collect(2.0)
    assert window and {(w, h, enc) for _, _, w, h, enc in window} == {(200, 100, 'bgr8')}
    assert abs(median_interval(window) - 1 / 8) < 0.3 / 8
    node.stop()
    check_hardware_trigger_waits(processes, frames, f'pylon://{SERIAL}', 'Line1', quiet_s=1.5)
    wrong = processes.ros2_run('fish_camera', 'camera_node', params={
        'source': 'pylon://21999999', 'reopen_max_delay': 1.0})
    wrong.wait_for_output('no Basler camera 21999999; cameras found: Emulation serial 0815-0000', timeout=30)
    wrong.wait_for_output('still unavailable', timeout=20)
    assert wrong.proc.poll() is None                      # it keeps looking


@pytest.mark.graph
def test_tracker_in_the_loop_on_emulated_camera_frames(pylon_emulation, processes, small_rig, trained,
                                                       tmp_path):
    """The emulated camera serves rendered tank frames (ImageFileMode) through the camera node to the
    real tracker node, which finds the school in them."""
    folder, truths = rig_frames(tmp_path, small_rig, trained[1])
    frames = Probe(processes)
    tracker = processes.ros2_run('fish_tracker', 'tracker_node', params={
        'background_file': str(tmp_path / 'bg.png'), 'lut_file': str(tmp_path / 'lut.npz'),
        'calibration_file': str(tmp_path / 'cal.yaml'), 'kernel_size': 3, 'diagnostics_period': 1.0})
    tracker.wait_for_output('tracker ready', timeout=30)
    camera = processes.ros2_run('fish_camera', 'camera_node', params={
        'source': 'pylon://', 'fps': 10.0, 'width': 320, 'height': 270, 'pixel_format': 'BGR8Packed',
        'features': f'TestImageSelector=Off;ImageFilename={folder};ImageFileMode=On'})
    camera.wait_for_output('camera open', timeout=30)
    assert 'camera refused' not in camera.output and 'camera changed' not in camera.output
    frames.wait(12, timeout=40, proc=tracker, kind='centroid')
    frames.wait(3, timeout=20, proc=camera)
    assert {(w, h, enc) for _, _, w, h, enc in frames.frames} == {(320, 270, 'bgr8')}
    seen = set()
    for m in frames.records('centroid'):
        d = [np.hypot(m['x'] - tx, m['y'] - ty) for tx, ty in truths]
        assert min(d) < 0.02, (m, truths)                      # each centroid is one rendered school's
        seen.add(int(np.argmin(d)))
    assert len(seen) >= 4                                      # the emulator cycles through the frames
    assert 'frame skipped' not in tracker.output and 'Traceback' not in tracker.output
    assert tracker.proc.poll() is None and camera.proc.poll() is None
