"""fish_vision.genicam without hardware: source URIs, parameter validation, pixel formats -> bgr8,
the camera -> ROS clock fit and the grab loop."""

import numpy as np
import pytest

from fish_vision.genicam import (
    NO_FRAME,
    CameraSettingError,
    ClockMapper,
    Grab,
    GrabLoop,
    camera_settings,
    fmt_info,
    parse_camera_uri,
    parse_features,
    raw_array,
    to_bgr,
)
from fish_vision.sources import Reopener, SourceError


def test_camera_uris():
    assert parse_camera_uri('aravis://') == ('aravis', None)
    assert parse_camera_uri('aravis://Basler-21234567') == ('aravis', 'Basler-21234567')
    assert parse_camera_uri(' pylon://40012345/ ') == ('pylon', '40012345')
    assert parse_camera_uri('aravis://192.168.3.7') == ('aravis', '192.168.3.7')
    for other in ('/dev/video0', '0', 'tank.avi', 'frames/', 'http://x', 'spinnaker://1'):
        assert parse_camera_uri(other) is None


def test_settings_leave_what_is_not_asked_and_refuse_bad_values():
    s = camera_settings({'width': 0, 'height': 0, 'offset_x': -1, 'offset_y': -1, 'fps': 10.0,
                         'exposure': -1.0, 'auto_exposure': -1, 'gain': -1.0, 'pixel_format': '',
                         'trigger_mode': 'free', 'trigger_source': 'Line1', 'packet_size': 0, 'buffers': 8,
                         'features': ''})
    assert (s.width, s.height, s.offset_x, s.exposure, s.gain, s.pixel_format, s.packet_size) == (None,) * 7
    assert (s.fps, s.trigger, s.buffers, s.features) == (10.0, 'free', 8, ())
    s = camera_settings({'width': 640, 'offset_x': 16, 'exposure': 2500.0, 'pixel_format': 'BayerRG8',
                         'trigger_mode': 'Software', 'fps': 5.0, 'packet_size': 8192,
                         'features': 'TestImageSelector=Off; ImageFilename=/tmp/a b'})
    assert (s.width, s.offset_x, s.exposure, s.pixel_format, s.trigger, s.packet_size) == \
        (640, 16, 2500.0, 'BayerRG8', 'software', 8192)
    assert s.features == (('TestImageSelector', 'Off'), ('ImageFilename', '/tmp/a b'))
    bad = [({'pixel_format': 'YUV422_8'}, 'pixel_format'), ({'pixel_format': 'Mono12p'}, 'pixel_format'),
           ({'trigger_mode': 'external'}, 'trigger_mode'), ({'trigger_mode': 'software', 'fps': 0.0}, 'fps'),
           ({'trigger_source': 'Line 1'}, 'trigger_source'), ({'packet_size': 100}, 'packet_size'),
           ({'features': 'Gain'}, 'features'), ({'features': '1x=3'}, 'features')]
    for params, name in bad:
        with pytest.raises(CameraSettingError, match=f'^bad parameter {name}: '):
            camera_settings(params)
    assert issubclass(CameraSettingError, SourceError)      # the node's SourceError path: exit code 2
    assert parse_features(' ; A=1 ;') == (('A', '1'),)


def mosaic(bgr, order):
    """A GenICam Bayer mosaic (order = colours of the first row's first two pixels, e.g. RG) of ``bgr``."""
    idx = {'B': 0, 'G': 1, 'R': 2}
    rows = {'RG': ('RG', 'GB'), 'BG': ('BG', 'GR'), 'GR': ('GR', 'BG'), 'GB': ('GB', 'RG')}[order]
    out = np.zeros(bgr.shape[:2], bgr.dtype)
    for dy in (0, 1):
        for dx in (0, 1):
            out[dy::2, dx::2] = bgr[dy::2, dx::2, idx[rows[dy][dx]]]
    return out


@pytest.mark.parametrize('order', ['RG', 'BG', 'GR', 'GB'])
def test_bayer_orders_give_the_right_colours(order):
    for colour in ((0, 0, 200), (0, 200, 0), (200, 0, 0), (30, 90, 160)):     # BGR
        img = np.zeros((16, 16, 3), np.uint8)
        img[:] = colour
        out = to_bgr(mosaic(img, order), f'Bayer{order}8')
        assert out.shape == (16, 16, 3) and out.dtype == np.uint8 and out.flags['C_CONTIGUOUS']
        assert np.abs(out[4:12, 4:12].astype(int) - colour).max() <= 2, (order, colour, out[8, 8])
    img16 = (np.zeros((16, 16, 3), np.uint16) + np.array([0, 0, 4000], np.uint16))      # 12-bit red
    out = to_bgr(mosaic(img16, order), f'Bayer{order}12')
    assert tuple(out[8, 8]) == (0, 0, 250)


def test_mono_and_colour_formats():
    mono = np.arange(12, dtype=np.uint8).reshape(3, 4)
    out = to_bgr(mono, 'Mono8')
    assert out.shape == (3, 4, 3) and (out[..., 0] == mono).all() and (out[..., 2] == mono).all()
    assert to_bgr(np.full((2, 2), 4095, np.uint16), 'Mono12')[0, 0].tolist() == [255, 255, 255]
    assert to_bgr(np.full((2, 2), 1023, np.uint16), 'Mono10')[0, 0].tolist() == [255, 255, 255]
    assert to_bgr(np.full((2, 2), 256, np.uint16), 'Mono16')[0, 0].tolist() == [1, 1, 1]
    rgb = np.zeros((2, 2, 3), np.uint8)
    rgb[..., 0] = 200                                             # red in RGB order
    assert to_bgr(rgb, 'RGB8')[0, 0].tolist() == [0, 0, 200]
    assert to_bgr(rgb, 'RGB8Packed')[0, 0].tolist() == [0, 0, 200]
    assert to_bgr(rgb, 'BGR8')[0, 0].tolist() == [200, 0, 0]
    bgra = np.zeros((2, 2, 4), np.uint8)
    bgra[..., 1] = 99
    assert to_bgr(bgra, 'BGRa8').shape == (2, 2, 3) and to_bgr(bgra, 'BGRA8Packed')[0, 0, 1] == 99
    # raw bytes as a camera buffer holds them (16-bit little-endian words)
    raw = raw_array(np.array([4095, 0, 2048, 1], '<u2').tobytes(), 2, 2, 'Mono12')
    assert raw.tolist() == [[4095, 0], [2048, 1]]
    assert raw_array(bytes(range(6)), 3, 2, 'BayerGR8').shape == (2, 3)
    with pytest.raises(SourceError, match='short'):
        raw_array(bytes(5), 3, 2, 'Mono8')
    with pytest.raises(SourceError, match='cannot be converted'):
        raw_array(bytes(8), 2, 2, 'YUV422_8')
    assert fmt_info('Mono12Packed') is None and fmt_info('BayerRG10') == (10, 1, fmt_info('BayerRG8')[2])


def simulate(mapper, seconds=60.0, fps=30.0, drift_ppm=50.0, offset_s=1234.5, seed=0, t0_cam=7_000_000_000):
    """Frames with camera timestamps; the host receives each after 3 ms + random delay (sometimes 60 ms).
    Returns [(true host time of the exposure, stamp, receive time)] in ns."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(int(seconds * fps)):
        c = t0_cam + int(k * 1e9 / fps)
        true = int(offset_s * 1e9) + int((c - t0_cam) * (1 + drift_ppm * 1e-6)) + t0_cam
        delay = 3_000_000 + int(rng.exponential(2e6)) + (60_000_000 if rng.random() < 0.05 else 0)
        h = true + delay
        out.append((true, mapper.add(c, h), h))
    return out


def test_clock_mapper_estimates_offset_and_drift_and_stamps_the_exposure():
    m = ClockMapper(window_s=30.0)
    rows = simulate(m, seconds=60.0, drift_ppm=50.0)
    true, stamp, recv = (np.array(c, dtype=np.int64) for c in zip(*rows))
    assert np.all(np.diff(stamp) > 0)                                  # monotonic
    assert np.all(stamp <= recv)                                       # never after the arrival
    err = (stamp - true)[len(rows) // 2:] / 1e6                        # ms, once the fit has 30 s
    assert err.min() >= 2.5 and err.max() <= 4.0, (err.min(), err.max())  # + the 3 ms minimal delay
    assert abs(m.drift_ppm - 50.0) < 5.0, m.drift_ppm
    assert abs(m.offset_ns / 1e9 - (1234.5 + 50e-6 * 60 + 0.003)) < 0.001
    assert 'drift +' in m.describe() and 'clock offset +1234.5' in m.describe()
    # the receive times themselves scatter far more than the stamps
    assert (recv - true)[len(rows) // 2:].max() / 1e6 > 50


def test_clock_mapper_without_drift_fit_early_and_restart_on_camera_clock_reset():
    m = ClockMapper(window_s=30.0)
    rows = simulate(m, seconds=3.0, drift_ppm=0.0)
    assert m.drift_ppm == 0.0                       # 3 s of frames: too short to fit a drift
    err = np.array([s - t for t, s, _ in rows[5:]]) / 1e6
    assert err.min() >= 2.9 and err.max() < 6.0
    last = rows[-1][1]
    stamp = m.add(1_000, last + 10_000_000)         # camera clock restarted (reset, another camera)
    assert m.resets == 1 and stamp > last and len(m.samples) == 1


class ScriptedCamera:
    """A camera source double for the grab loop (the real ones are tested against the emulators)."""
    live = streaming = True
    rate = None

    def __init__(self, script, camera_ns_step=33_000_000):
        self.script = list(script)
        self.notes = ['camera refused fps=500 (runs 100)']
        self.describe = 'scripted camera'
        self.step = camera_ns_step
        self.k = 0
        self.closed = False

    def read(self):
        item = self.script.pop(0) if self.script else None
        if item == 'frame':
            self.k += 1
            delay = 2_000_000 + (5_000_000 if self.k % 2 == 0 else 0)    # even frames wait 5 ms more
            c = self.k * self.step
            return Grab(np.zeros((2, 2, 3), np.uint8), c, 10**12 + c + delay, self.k)
        if item == 'zero':
            self.k += 1
            return Grab(np.zeros((2, 2, 3), np.uint8), 0, 10**12 + self.k, self.k)
        return NO_FRAME if item == 'idle' else None

    def counters(self):
        return {'received': self.k, 'incomplete': 0, 'missing': 0, 'timeouts': 0, 'stream.n_failures': 0}

    def close(self):
        self.closed = True


def test_grab_loop_stamps_logs_and_survives_a_reopen():
    cams = [ScriptedCamera(['frame', 'frame', 'idle', 'frame', None, None, None]),
            ScriptedCamera(['zero', 'zero'])]
    t = [0.0]
    opened = []

    def opener():
        if len(opened) == 0:
            opened.append(1)
            raise SourceError('no camera X; cameras found: Y')
        opened.append(1)
        return cams[1]

    published, logs = [], []
    r = Reopener(cams[0], opener, clock=lambda: t[0], failures=3, initial=0.5)
    loop = GrabLoop(r, lambda g, s: published.append((g, s)), lambda lvl, text: logs.append((lvl, text)),
                    idle=0.0)
    for _ in range(7):
        loop.step()
    assert [g.frame_id for g, _ in published] == [1, 2, 3]
    # camera stamps: the frame that waited 5 ms longer is stamped 5 ms before its arrival
    assert [g.host_ns - s for g, s in published] == [0, 5_000_000, 0]
    assert ('warn', 'camera refused fps=500 (runs 100)') in logs
    assert any('mapped onto the ROS clock' in text for _, text in logs)
    assert any('camera lost after 3 failed reads' in text for _, text in logs) and cams[0].closed
    assert 'camera not connected' in loop.summary()
    t[0] = 0.6
    loop.step()                                                   # first reopen fails: names the cameras
    assert any('cameras found: Y' in text for _, text in logs)
    t[0] = 5.0
    loop.step()                                                   # reopened: camera gives stamps 0
    loop.step()
    assert [g.frame_id for g, _ in published[3:]] == [1, 2]
    assert [s for _, s in published[3:]] == [g.host_ns for g, _ in published[3:]]
    assert any('no timestamps' in text for lvl, text in logs if lvl == 'warn')
    status = loop.status()
    assert status['reopened'] == 1 and status['published'] == 5 and status['connected']
    assert 'received 2' in loop.summary() and 'n_failures 0' in loop.summary()
