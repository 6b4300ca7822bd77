"""The rig configuration (tools/graph rig) on an emulated machine-vision camera: camera -> tracker ->
agent -> display, as at the rig, with only the camera source (and the display output, the tracker's
rig files) overridden."""

import re
import signal
from pathlib import Path

import cv2
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(params=['aravis', 'pylon'])
def emulated_camera(request):
    if request.param == 'aravis':
        request.getfixturevalue('fake_camera').start('RIG001')
        return 'aravis://'
    request.getfixturevalue('pylon_emulation')
    return 'pylon://'


@pytest.mark.graph
def test_rig_graph_runs_on_an_emulated_camera(emulated_camera, processes, tmp_path):
    background = tmp_path / 'background.png'           # tools/background writes this at the rig
    cv2.imwrite(str(background), np.full((1080, 1280, 3), 128, np.uint8))
    graph = processes.start([str(ROOT / 'tools' / 'graph'), 'rig',
                             '--set', f'fish_camera.source={emulated_camera}',
                             '--set', 'virtual_fish_display.output=none',
                             '--set', f'fish_tracker.background_file={background}',
                             '--set', f'fish_tracker.lut_file={ROOT / "config/sim/classifier_lut.npz"}',
                             '--set', 'fish_tracker.diagnostics_period=2.0',
                             '--set', 'fish_camera.stats_period=2.0'], name='tools/graph rig')
    graph.wait_for_output('camera open', timeout=60)
    # the rig file's 1280x1080 at 10 fps, read back from the emulated camera
    assert re.search(r'camera open: .*1280x1080\+0\+0 Mono8, trigger free, 10 fps', graph.output), \
        graph.output
    graph.wait_for_output('fish_camera]: published', timeout=30)
    tracker_line = re.compile(r'fish_tracker\]: (\d+) frames, (\d+) centroids, \d+ without real fish, '
                              r'0 skipped')
    graph.wait_for_output('centroids', timeout=60)
    m = tracker_line.search(graph.output)
    assert m and int(m.group(1)) > 0 and int(m.group(2)) > 0, graph.output[-3000:]
    assert 'died' not in graph.output and 'Traceback' not in graph.output
    graph.send_signal(signal.SIGINT)
    assert graph.proc.wait(60) == 0, graph.output[-3000:]
    assert re.search(r'exit codes q_agent=0, virtual_fish_display=0, fish_tracker=0, fish_camera=0',
                     graph.output)
