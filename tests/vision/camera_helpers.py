"""Helpers for the machine-vision camera tests: a loopback-only network namespace, Aravis's GigE Vision
camera simulator (arv-fake-gv-camera-0.8, Debian aravis-tools, installed when missing), pylon's camera
emulation (PYLON_CAMEMU) and a subscriber that records what the camera node publishes.

The emulators, every node of a test and a subscriber process (``Probe``) run inside the namespace
(``netns`` fixture), so camera discovery broadcasts never leave the machine. The pytest process itself
does not join that graph (Fast DDS keeps process-wide state from the first namespace it used)."""

import errno
import json
import os
import signal
import socket
import sys
import time
from pathlib import Path

import pytest
from helpers.graph import wait_for
from helpers.netns import interfaces, loopback_netns
from helpers.sysdeps import ensure

FAKE_CAMERA = 'arv-fake-gv-camera-0.8'
PYLON_ENV = {'PYLON_CAMEMU': '1'}


def require_aravis():
    try:
        import gi
        gi.require_version('Aravis', '0.8')
        from gi.repository import Aravis  # noqa: F401
    except (ImportError, ValueError) as err:
        pytest.fail(f'the Aravis bindings are missing ({err}): run scripts/setup --cameras')


def require_pypylon():
    try:
        import pypylon.pylon  # noqa: F401
    except ImportError as err:
        pytest.fail(f'pypylon is missing ({err}): run scripts/setup --cameras')


@pytest.fixture
def netns():
    with loopback_netns():
        assert interfaces() == ['lo']
        yield


def gvcp_port_bound():
    """Whether a GigE Vision control port (UDP 3956 on 127.0.0.1) is taken: the fake camera is up."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(('127.0.0.1', 3956))
        except OSError as err:
            return err.errno == errno.EADDRINUSE
    return False


class FakeCamera:
    """arv-fake-gv-camera-0.8 on 127.0.0.1, started, killed (a camera that vanishes) and restarted."""

    def __init__(self, processes):
        self.processes = processes
        self.proc = None

    def start(self, serial='FISH01', loss_per_thousand=0):
        assert self.proc is None or self.proc.proc.poll() is not None
        cmd = [FAKE_CAMERA, '-i', '127.0.0.1', '-s', serial]
        if loss_per_thousand:
            cmd += ['-r', str(loss_per_thousand)]
        self.proc = self.processes.start(cmd, name=f'fake camera {serial}')
        wait_for(gvcp_port_bound, 15, 'the fake camera did not bind 127.0.0.1:3956')
        return self

    def kill(self):
        """SIGKILL: the camera is gone at once, as when its cable is pulled."""
        self.proc.stop(signal.SIGKILL)
        wait_for(lambda: not gvcp_port_bound(), 15, 'the killed fake camera still holds its port')


@pytest.fixture
def fake_camera(netns, processes):
    ensure('aravis-tools')
    require_aravis()
    return FakeCamera(processes)


@pytest.fixture
def pylon_emulation(netns, monkeypatch):
    require_pypylon()
    monkeypatch.setitem(os.environ, 'PYLON_CAMEMU', '1')


class Probe:
    """tests/vision/camera_probe.py inside the namespace: what it received, parsed from its JSON lines.

    ``frames``: [(header stamp ns, receive ns, width, height, encoding)]; ``records(kind)`` the raw
    dicts ('frame', 'diag', 'centroid', 'set'). ``set_after=(N, NODE, 'NAME=VALUE', ...)`` makes it
    call NODE's set_parameters once N frames arrived."""

    def __init__(self, processes, set_after=None):
        cmd = [sys.executable, str(Path(__file__).with_name('camera_probe.py'))]
        if set_after:
            cmd += ['--set-after', *map(str, set_after)]
        self.proc = processes.start(cmd, name='camera probe')
        self.proc.wait_for_output('PROBE {"t": "ready"}', timeout=30)

    def records(self, kind):
        with self.proc._lock:
            lines = list(self.proc.lines)
        out = []
        for line in lines:
            if line.startswith('PROBE '):
                rec = json.loads(line[6:])
                if rec['t'] == kind:
                    out.append(rec)
        return out

    @property
    def frames(self):
        return [(r['stamp'], r['recv'], r['w'], r['h'], r['enc']) for r in self.records('frame')]

    def wait(self, n, timeout, proc=None, kind='frame'):
        wait_for(lambda: len(self.records(kind)) >= n, timeout,
                 f'fewer than {n} {kind} records' + (f':\n{proc.output[-4000:]}' if proc else ''))

    def wait_for(self, kind, predicate, timeout, proc=None):
        wait_for(lambda: any(predicate(r) for r in self.records(kind)), timeout,
                 f'no such {kind} record; last: {self.records(kind)[-1:]}' +
                 (f'\n{proc.output[-3000:]}' if proc else ''))
        return next(r for r in self.records(kind) if predicate(r))

    def collect(self, seconds):
        """Frames received during the next ``seconds``."""
        start = len(self.frames)
        time.sleep(seconds)
        return self.frames[start:]


def check_stamps(frames, bound_s=1.0):
    """Header stamps strictly increase, never lie after their frame was received here and never more
    than ``bound_s`` before (stamps and receive times are both on the wall clock: no use_sim_time)."""
    stamps = [f[0] for f in frames]
    assert all(b > a for a, b in zip(stamps, stamps[1:])), 'stamps not strictly increasing'
    lags = [(recv - stamp) / 1e9 for stamp, recv, *_ in frames]
    assert min(lags) >= 0.0, f'a stamp lies after its frame was received ({min(lags):.4f} s)'
    assert max(lags) < bound_s, f'a stamp lies {max(lags):.3f} s before its frame was received'
    return lags


def median_interval(frames):
    import numpy as np
    return float(np.median(np.diff([f[0] for f in frames]))) / 1e9


def check_hardware_trigger_waits(processes, frames, source, line, quiet_s):
    """A camera node on ``line``'s hardware trigger without a pulse: it starts, publishes nothing for
    ``quiet_s`` s, and does not take that for a lost camera."""
    before = len(frames.frames)
    hw = processes.ros2_run('fish_camera', 'camera_node', params={
        'source': source, 'trigger_mode': 'hardware', 'trigger_source': line, 'fps': 8.0,
        'stats_period': 1.0})
    hw.wait_for_output(f'trigger hardware ({line})', timeout=30)
    hw.wait_for_output('published 0 frames', timeout=20)
    assert len(frames.collect(quiet_s)) == 0 and len(frames.frames) == before
    assert 'camera lost' not in hw.output and hw.proc.poll() is None
    hw.stop()


def rig_frames(tmp_path, rig, lut):
    """Six rendered tank frames (PNG, in tmp_path/frames, for the emulator's ImageFileMode), their true
    school centroids, and the tracker's background, LUT and calibration files beside them."""
    import cv2

    from fish_core.calibration import save_calibration
    from fish_vision.background import save_background

    folder = tmp_path / 'frames'
    folder.mkdir()
    truths = []
    for k in range(6):
        school = (0.25 + 0.1 * k, 0.4 + 0.04 * k)
        img, truth = rig.view.render(rig.display((0.8 - 0.1 * k, 0.3), seed=k), school)
        cv2.imwrite(str(folder / f'{k:03d}.png'), img)
        truths.append(truth)
    save_background(tmp_path / 'bg.png', rig.background)
    lut.save(tmp_path / 'lut.npz')
    save_calibration(tmp_path / 'cal.yaml', rig.cal)
    return folder, truths
