"""control.Controller, the console's request handling, without ROS: every refusal before anything
reaches the graph, results written only after their confirmation (atomically, to the configured
paths) and the tracker asked to re-read them, the display paused and the pattern switched off again
whatever happens, pending results expiring, the tracker's debug image following the mask view.

The port here is an in-process simulated rig: the camera frames are fish_sim's real rendering
(CameraView) of what the display shows (fish_vision's markers and renderer), and the
parameter calls are applied to it as the nodes would apply them."""

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from fish_console.control import PENDING_TTL, Controller
from fish_console.server import ControlError
from fish_console.state import ConsoleState
from fish_core.calibration import load_calibration
from fish_core.learner import save_q
from fish_vision.background import load_background, median_background, save_background
from fish_vision.camera_view import CameraView
from fish_vision.markers import DICTIONARY, marker_layout, render_pattern

ROOT = Path(__file__).resolve().parents[2]
CAL = load_calibration(ROOT / 'config' / 'calibration.yaml')


class RigPort:
    """What console_node gives the controller, for a simulated rig in this process."""

    def __init__(self, tmp_path, refuse=()):
        self.tank = ''
        self.calls = []                      # (what, args) in order
        self.refuse = set(refuse)            # nodes that refuse every parameter change
        self.view = CameraView(CAL, seed=5)
        self.display = {'paused': False, 'calibration_pattern': 'none'}
        self.layout = marker_layout(CAL.display_size)
        self.blank = False                   # the camera sees nothing of the display
        self.agent_params = {}
        self.tracker_params = {'background_file': str(tmp_path / 'bg.png'), 'threshold': 40.0,
                               'calibration_file': str(tmp_path / 'cal.yaml'),
                               'lut_file': str(tmp_path / 'lut.npz')}
        self.logs = []

    def tanks(self):
        return ['/', '/tank2']

    def switch_tank(self, ns):
        self.calls.append(('tank', ns))

    def set_mode(self, mode, direction):
        self.calls.append(('mode', (mode, direction)))
        return f'mode={mode} direction={direction}'

    def set_params(self, node, values):
        self.calls.append((node, dict(values)))
        if node in self.refuse:
            raise ControlError(f'{node} refused: no', 409)
        if node == 'virtual_fish_display':
            self.display.update(values)

    def send_params(self, node, values):
        self.calls.append((node, dict(values)))
        return node not in self.refuse

    def _frame(self):
        if self.blank:
            return np.full((540, 640, 3), 30, np.uint8)
        if self.display['calibration_pattern'] == 'aruco':
            shown = render_pattern(CAL.display_size, self.layout)
        else:
            shown = np.full((CAL.display_size[1], CAL.display_size[0], 3), (240, 230, 220), np.uint8)
        img, _ = self.view.render(shown, (0.4, 0.55))
        return img

    def camera_frame(self, after_wall=0.0, timeout=5.0):
        return self._frame(), time.time()

    def newest(self, channel):
        return self._frame(), 0.0

    def decode(self, raw):
        return raw, 0.0                      # this port's raw frames are arrays already

    def pattern(self):
        if self.display['calibration_pattern'] != 'aruco':
            return {'shown': False}
        return {'shown': True, 'dictionary': DICTIONARY, 'display_size': list(CAL.display_size),
                'markers': self.layout}

    def info(self, text):
        self.logs.append(text)

    def warning(self, text):
        self.logs.append('WARN ' + text)


class Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


@pytest.fixture
def rig(tmp_path):
    port = RigPort(tmp_path)
    clock = Clock()
    state = ConsoleState(step_period=1.0)
    ctl = Controller(state, port, {'manage_tracker_debug': True}, recorder=None, clock=clock,
                     sleep=lambda s: None)
    ctl.clock_ = clock
    return ctl, port, state


def feed_camera(ctl, port, stop):
    """The node's topic reader: every camera frame is offered to the active captures."""
    while not stop.is_set():
        for cap in list(ctl.captures):
            cap.offer(port._frame(), 1)
        time.sleep(0.002)


def test_bad_requests_are_refused_before_anything_reaches_the_graph(rig):
    ctl, port, _ = rig
    bad = [
        (ctl.set_mode, {'mode': 'dance'}, 'mode must be one of'),
        (ctl.set_mode, {'mode': 'train', 'direction': True}, 'direction must be'),
        (ctl.set_mode, {'direction': 2}, 'direction must be'),
        (ctl.tracker, {'theshold': 50}, "unknown tracker setting 'theshold'"),
        (ctl.tracker, {'threshold': True}, 'threshold must be a number'),
        (ctl.tracker, {'threshold': float('nan')}, 'threshold must be a number'),
        (ctl.tracker, {'kernel_size': 4.5}, 'kernel_size must be a whole number'),
        (ctl.tracker, {}, 'nothing to set'),
        (ctl.display, {'paused': 'yes'}, 'paused must be true or false'),
        (ctl.display, {'pattern': 'chessboard'}, 'pattern must be none or aruco'),
        (ctl.display, {}, 'give paused and/or pattern'),
        (ctl.set_tank, {'namespace': '/etc/passwd'}, "unknown tank '/etc/passwd'"),
        (ctl.set_tank, {'namespace': '../x'}, 'unknown tank'),
        (ctl.set_tank, {'namespace': 7}, 'unknown tank'),
        (ctl.record, {'action': 'start'}, 'recording is not available'),
        (ctl.background_capture, {'frames': 1}, 'frames must be 3..200'),
        (ctl.background_capture, {'frames': 5, 'every': True}, 'every 1..100'),
        (ctl.calibration_auto, {'mode': 'guess'}, 'mode must be one of'),
        (ctl.calibration_auto, {'mode': 'keep_camera_map'}, 'needs a calibration file'),
        (ctl.calibration_manual, {'bounds': [0, 1, 2, 3]}, 'no camera frame seen yet'),
        (ctl.classifier_train, {'id': 'nope'}, 'freeze a camera frame first'),
        (ctl.background_confirm, {'id': 'nope'}, 'no pending background'),
        (ctl.calibration_confirm, {'id': ['a']}, 'no pending calibration'),
        (ctl.discard, {'id': 'nope'}, 'nothing pending'),
        (ctl.qtable, None, 'q_agent has not answered yet'),
    ]
    for fn, data, message in bad:
        with pytest.raises(ControlError, match=message):
            fn() if data is None else fn(data)
    assert port.calls == [], 'a refused request reached the graph'


def test_mode_direction_tank_and_tracker_reach_the_graph(rig):
    ctl, port, state = rig
    assert ctl.set_mode({'mode': 'stay_at_edge', 'direction': -1})['message'].startswith('mode=stay_at_edge')
    assert ctl.set_tank({'namespace': 'tank2'}) == {'namespace': '/tank2'}
    assert ctl.set_tank({'namespace': '/'}) == {'namespace': '/'}
    got = ctl.tracker({'threshold': 55, 'kernel_size': 5.0})
    assert got == {'tracker': {'threshold': 55.0, 'kernel_size': 5}}
    assert port.calls == [('mode', ('stay_at_edge', -1)), ('tank', '/tank2'), ('tank', ''),
                          ('fish_tracker', {'threshold': 55.0, 'kernel_size': 5})]
    assert state.tracker_params['threshold'] == 55.0
    port.refuse.add('virtual_fish_display')
    with pytest.raises(ControlError, match='virtual_fish_display refused'):
        ctl.display({'paused': True})
    assert state.display_paused is None      # not shown as paused: the display said no


def test_background_is_written_only_after_it_is_confirmed(rig, tmp_path):
    ctl, port, state = rig
    bg_file = Path(port.tracker_params['background_file'])
    save_background(bg_file, np.zeros((540, 640, 3), np.uint8))
    before = bg_file.read_bytes()
    stop = threading.Event()
    feeder = threading.Thread(target=feed_camera, args=(ctl, port, stop), daemon=True)
    feeder.start()
    try:
        res = ctl.background_capture({'frames': 5, 'every': 2})
    finally:
        stop.set()
        feeder.join()
    # the display was paused for the capture and resumed after it
    assert port.calls == [('virtual_fish_display', {'paused': True}),
                          ('virtual_fish_display', {'paused': False})]
    assert res['size'] == [640, 540] and res['path'] == str(bg_file)
    assert state.setup['background']['frames'] == 5
    assert bg_file.read_bytes() == before, 'written before it was confirmed'
    assert ctl.preview(res['id'])[:2] == b'\xff\xd8'          # a JPEG preview meanwhile
    out = ctl.background_confirm({'id': res['id']})
    assert 'the tracker re-read it' in out['message']
    assert port.calls[-1] == ('fish_tracker', {'background_file': str(bg_file)})
    written = load_background(bg_file)
    assert written.shape == (540, 640, 3) and written.mean() > 100    # the lit display, not the zeros
    assert not list(bg_file.parent.glob('.*.tmp')), 'a temp file was left behind'
    with pytest.raises(ControlError, match='no pending background'):
        ctl.background_confirm({'id': res['id']})               # once only
    assert 'background' not in state.setup


def test_background_capture_resumes_the_display_when_frames_do_not_come(rig, monkeypatch):
    ctl, port, _ = rig
    import fish_console.control as control

    class NeverDone(control.Capture):
        def __init__(self, n, every):
            super().__init__(n, every)
            self.done.wait = lambda timeout: False
    monkeypatch.setattr(control, 'Capture', NeverDone)
    with pytest.raises(ControlError, match='only 0 of 5 camera frames arrived'):
        ctl.background_capture({'frames': 5, 'every': 2})
    assert port.calls[-1] == ('virtual_fish_display', {'paused': False}) and port.display['paused'] is False
    assert ctl.captures == []


def test_median_background_matches_the_tracker_tools(rig):
    ctl, port, _ = rig
    frames = [port._frame() for _ in range(3)]
    np.testing.assert_array_equal(median_background(frames), np.median(np.stack(frames), axis=0).round())


def test_automatic_calibration_shows_the_markers_and_recovers_the_maps(rig):
    ctl, port, state = rig
    res = ctl.calibration_auto({'mode': 'viewport_is_display'})
    # the pattern was switched on, and off again
    assert port.calls[0] == ('virtual_fish_display', {'calibration_pattern': 'aruco'})
    assert port.calls[-1] == ('virtual_fish_display', {'calibration_pattern': 'none'})
    assert port.display['calibration_pattern'] == 'none'
    rep = res['report']
    assert rep['markers_found'] >= 10 and rep['frames'] == 5 and rep['rms_px'] < 1.5
    new = res['compare']['constants']
    assert new['a']['new'] == pytest.approx(CAL.a, rel=3e-3)
    assert new['c']['new'] == pytest.approx(CAL.c, rel=3e-3)
    assert abs(new['b']['new']) < 3e-3 and abs(new['d']['new']) < 3e-3
    path = Path(res['path'])
    assert not path.exists()                                   # nothing written yet
    out = ctl.calibration_confirm({'id': res['id']})
    written = load_calibration(path)
    assert written.a == pytest.approx(new['a']['new']) and written.notes['tool'] == 'fish_console (ArUco)'
    assert port.calls[-1] == ('fish_tracker', {'calibration_file': str(path)})
    assert 'the tracker re-read it' in out['message'] and state.calibration is not None


def test_automatic_calibration_switches_the_pattern_off_when_nothing_is_found(rig):
    ctl, port, _ = rig
    port.blank = True
    with pytest.raises(ControlError, match='no ArUco markers found'):
        ctl.calibration_auto({})
    assert port.display['calibration_pattern'] == 'none' and ctl.frame_waiters == 0


def test_clicked_calibration_and_a_tracker_that_does_not_reread(rig):
    ctl, port, state = rig
    state.on_frame_size('camera', 640, 540)
    res = ctl.calibration_manual({'bounds': [64, 576, 54, 486]})
    assert res['compare']['constants']['a']['new'] == pytest.approx(1 / 512)
    port.refuse.add('fish_tracker')
    out = ctl.calibration_confirm({'id': res['id']})
    assert 'the tracker did not re-read it: fish_tracker refused' in out['message']
    assert load_calibration(res['path']).b == pytest.approx(-64 / 512)   # written all the same
    with pytest.raises(ControlError, match='far outside'):
        ctl.calibration_manual({'bounds': [-5000, 576, 54, 486]})


def test_classifier_request_checks_and_expiry(rig):
    ctl, port, _ = rig
    frozen = ctl.classifier_freeze({})
    assert frozen['size'] == [640, 540]
    for points, message in (([[700, 10]], 'is not a point in the 640x540 frame'),
                            ([[1, float('inf')]], 'is not a point'), ('x', 'must be a list'),
                            ([[1, 2]] * 501, 'at most 500')):
        with pytest.raises(ControlError, match=message):
            ctl.classifier_train({'id': frozen['id'], 'real': points, 'virtual': [[5, 5]]})
    with pytest.raises(ControlError, match='radius must be'):
        ctl.classifier_train({'id': frozen['id'], 'real': [[5, 5]], 'virtual': [[9, 9]], 'radius': 0})
    # an unconfirmed result goes after PENDING_TTL
    ctl.clock_.t += PENDING_TTL + 1
    ctl.housekeeping()
    with pytest.raises(ControlError, match='freeze a camera frame first'):
        ctl.classifier_train({'id': frozen['id'], 'real': [[5, 5]], 'virtual': [[9, 9]]})


def test_tracker_debug_image_follows_the_mask_view(rig):
    ctl, port, _ = rig
    ctl.housekeeping()
    assert port.calls == []                  # nobody shows the mask: the console leaves debug alone
    ctl.channels_changed({'camera', 'mask'})
    ctl.housekeeping()
    assert port.calls == [('fish_tracker', {'debug': True})]
    ctl.channels_changed({'camera'})
    ctl.clock_.t += 2.0
    ctl.housekeeping()
    assert len(port.calls) == 1              # kept on for a while (a page switching views)
    ctl.clock_.t += 4.0
    ctl.housekeeping()
    assert port.calls[-1] == ('fish_tracker', {'debug': False})
    ctl.clock_.t += 10.0
    ctl.housekeeping()
    assert len(port.calls) == 2


def test_q_table_view_of_the_agents_newest_file(rig, tmp_path):
    ctl, port, state = rig
    q = np.zeros((10, 10, 7))
    q[3, 4] = np.arange(7)
    save_q(tmp_path / 'q.npz', q, {'source': 'q_agent', 'train_steps_done': 12})
    port.agent_params = {'q_table': str(tmp_path / 'q.npz'), 'checkpoint': str(tmp_path / 'none.npz')}
    state.step = {'w_real': 3, 'w_virtual': 4}
    view = ctl.qtable()
    assert view['state_q'] == list(range(7)) and view['step'] == 12
    (tmp_path / 'ckpt.npz').write_bytes(b'not a zip')
    port.agent_params['checkpoint'] = str(tmp_path / 'ckpt.npz')      # newer, and corrupt
    with pytest.raises(ControlError, match='ckpt.npz') as err:
        ctl.qtable()
    assert err.value.status == 422
