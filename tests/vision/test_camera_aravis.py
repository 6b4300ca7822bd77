"""aravis:// against Aravis's GigE Vision camera simulator (arv-fake-gv-camera-0.8 on 127.0.0.1, in a
loopback-only network namespace): the source in this process, and the camera node as its own
`ros2 run` process."""

import pytest
from camera_helpers import Probe, check_hardware_trigger_waits, check_stamps, median_interval

from fish_vision.genicam import NO_FRAME, Grab, camera_settings


@pytest.mark.graph
def test_aravis_source_counts_the_incomplete_frames_of_a_lossy_link(fake_camera):
    from fish_vision.aravis_source import AravisSource

    fake_camera.start('LOSSY1', loss_per_thousand=3)   # 0.3 % of GVSP packets lost: ~half the frames
    src = AravisSource('LOSSY1', camera_settings({'fps': 25.0, 'width': 640, 'height': 480}))
    try:
        assert 'Aravis Fake' in src.describe and '640x480' in src.describe
        kinds = [src.read() for _ in range(40)]
        grabs = [k for k in kinds if isinstance(k, Grab)]
        counters = src.counters()
    finally:
        src.close()
    assert NO_FRAME in kinds and None not in kinds          # incomplete frames are not failures
    assert grabs and all(g.image.shape == (480, 640, 3) for g in grabs)
    assert counters['incomplete'] == kinds.count(NO_FRAME) > 0
    assert counters['stream.n_missing_packets'] > 0 and counters['received'] == len(grabs)


@pytest.mark.graph
def test_aravis_node_streams_at_rate_and_size_with_camera_stamps(fake_camera, processes):
    fake_camera.start('FISH01')
    frames = Probe(processes, set_after=(60, 'fish_camera', 'exposure=2500.0'))
    node = processes.ros2_run('fish_camera', 'camera_node', params={
        'source': 'aravis://FISH01', 'fps': 15.0, 'width': 320, 'height': 240, 'offset_x': 16, 'offset_y': 8,
        'exposure': 4000.0, 'gain': 3.0, 'pixel_format': 'BayerRG16', 'stats_period': 2.0})
    node.wait_for_output('camera open', timeout=30)
    frames.wait(5, timeout=30, proc=node)
    window = frames.collect(3.0)
    # asked 320x240+16+8 at 15 fps, exposure 4000 us: the camera reads all of it back
    assert 'Aravis Fake' in node.output and '320x240+16+8 Mono8' in node.output
    assert '15 fps, exposure 4000 us, gain 3 dB' in node.output
    # the simulator has no BayerRG16: refused, logged with what it offers and runs
    node.wait_for_output('camera refused pixel_format=BayerRG16 (runs Mono8; offers', timeout=10)
    assert len(window) >= 10, f'{len(window)} frames in 3 s at 15 fps'
    assert {(w, h, enc) for _, _, w, h, enc in window} == {(320, 240, 'bgr8')}
    assert abs(median_interval(window) - 1 / 15) < 0.2 / 15        # stamps from the camera's clock
    check_stamps(frames.frames, bound_s=0.5)
    assert 'camera exposure timestamps mapped onto the ROS clock' in node.output
    node.wait_for_output('clock offset', timeout=20)
    assert 'incomplete 0' in node.output and 'n_missing_packets' in node.output
    # an exposure change while streaming (the probe sets it after 60 frames), read back by the camera
    assert frames.wait_for('set', lambda r: True, timeout=30, proc=node)['results'][0]['successful']
    node.wait_for_output('exposure set to 2500 us (camera reads back 2500 us)', timeout=10)
    values = frames.wait_for('diag', lambda r: r['values'].get('exposure_us') == '2500', timeout=20)['values']
    assert values['connected'] == 'True' and int(values['received']) > 10 and values['incomplete'] == '0'
    assert 'clock_offset_s' in values and 'stream.n_underruns' in values
    n = len(frames.frames)
    frames.wait(n + 5, timeout=20, proc=node)                        # still streaming
    assert node.proc.poll() is None


@pytest.mark.graph
def test_aravis_node_software_trigger_bayer_and_hardware_trigger_waits(fake_camera, processes):
    fake_camera.start('FISH01')
    frames = Probe(processes)
    node = processes.ros2_run('fish_camera', 'camera_node', params={
        'source': 'aravis://127.0.0.1', 'trigger_mode': 'software', 'fps': 8.0, 'width': 256, 'height': 192,
        'pixel_format': 'BayerGR8'})
    node.wait_for_output('camera open', timeout=30)
    assert '256x192+0+0 BayerGR8, trigger software' in node.output
    frames.wait(6, timeout=30, proc=node)
    window = frames.collect(2.0)
    assert window and {(w, h, enc) for _, _, w, h, enc in window} == {(256, 192, 'bgr8')}
    assert abs(median_interval(window) - 1 / 8) < 0.3 / 8            # one frame per software trigger
    check_stamps(frames.frames, bound_s=0.5)
    node.stop()
    # hardware trigger on Line0: nothing arrives without a pulse, and that is not a failure
    check_hardware_trigger_waits(processes, frames, 'aravis://', 'Line0', quiet_s=2.0)
    # a trigger input the camera does not have: refused with what it offers
    bad = processes.ros2_run('fish_camera', 'camera_node', params={
        'source': 'aravis://', 'trigger_mode': 'hardware', 'trigger_source': 'Line7'})
    bad.wait_for_output('camera refused trigger_source=Line7 (offers Line0, Software); running free',
                        timeout=30)


@pytest.mark.graph
def test_aravis_node_names_the_cameras_there_and_reopens_a_camera_that_comes_back(
        fake_camera, processes):
    fake_camera.start('OTHER9')                     # the wrong camera is there
    frames = Probe(processes)
    node = processes.ros2_run('fish_camera', 'camera_node', params={
        'source': 'aravis://FISH01', 'fps': 20.0, 'width': 160, 'height': 120, 'reopen_max_delay': 1.0})
    node.wait_for_output('cannot open Aravis camera FISH01', timeout=30)
    node.wait_for_output('cameras found: Aravis-Fake-OTHER9', timeout=10)
    assert node.proc.poll() is None                 # no exit: it keeps looking
    fake_camera.kill()
    fake_camera.start('FISH01')                     # the asked camera arrives
    node.wait_for_output('camera reopened', timeout=30)
    frames.wait(5, timeout=30, proc=node)
    fake_camera.kill()                              # ... and vanishes mid-run
    node.wait_for_output('camera lost', timeout=30)
    node.wait_for_output('no GenICam camera found', timeout=30)
    n_gone = len(frames.frames)
    fake_camera.start('FISH01')                     # ... and comes back
    assert node.output.count('camera reopened') == 1
    node.wait_for_output('camera reopened (reopen #2)', timeout=30)
    frames.wait(n_gone + 5, timeout=30, proc=node)
    check_stamps(frames.frames[n_gone:], bound_s=0.5)
    assert node.proc.poll() is None
