"""fish_console's plain modules, without ROS: security rules, frames, overlays, calibration (ArUco on
the simulated camera's real rendering), health figures, the aggregated state, the Q table view."""

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from builtin_interfaces.msg import Time

from fish_console import calib, classify, frames, health, overlay, qtable, security
from fish_console.state import ConsoleState, step_to_dict
from fish_core.calibration import Calibration, CalibrationError, load_calibration
from fish_msgs.msg import AgentStep
from fish_vision.camera_view import CameraView
from fish_vision.markers import average_detections, detect_markers, marker_layout, render_pattern

ROOT = Path(__file__).resolve().parents[2]


CAL = load_calibration(ROOT / 'config' / 'calibration.yaml')


# --- security -----------------------------------------------------------------------------------
def test_token_rules_per_bind_address():
    tok, gen = security.resolve_token('127.0.0.1', '', environ={})
    assert gen and len(tok) >= 16
    tok2, _ = security.resolve_token('127.0.0.1', '', environ={})
    assert tok2 != tok  # a new secret every start
    with pytest.raises(security.SecurityConfigError, match='bad parameter token: host 0.0.0.0'):
        security.resolve_token('0.0.0.0', '', environ={})
    with pytest.raises(security.SecurityConfigError, match='too short'):
        security.resolve_token('192.0.2.7', 'short', environ={})
    assert security.resolve_token('0.0.0.0', 'generate', environ={})[1] is True
    assert security.resolve_token('0.0.0.0', '', environ={security.ENV_TOKEN: 'x' * 20}) == ('x' * 20, False)
    assert security.resolve_token('::1', 'abc', environ={}) == ('abc', False)  # loopback: any token
    with pytest.raises(security.SecurityConfigError, match='spaces'):
        security.resolve_token('127.0.0.1', 'a b c d e f g h i j', environ={})
    assert security.token_ok('secret-token', 'secret-token')
    assert not security.token_ok('secret-token', 'secret-tokem')
    assert not security.token_ok('secret-token', None) and not security.token_ok('', '')


def test_origin_and_host_checks():
    p = security.AccessPolicy('127.0.0.1', 8080, 't' * 20)
    assert p.origin_ok('http://127.0.0.1:8080', '127.0.0.1:8080')
    assert p.origin_ok('http://localhost:8080', 'localhost:8080')
    assert not p.origin_ok('http://evil.example:8080', '127.0.0.1:8080')  # another site
    assert not p.origin_ok('http://127.0.0.1:9999', '127.0.0.1:8080')  # another local app
    assert not p.origin_ok('null', '127.0.0.1:8080') and not p.origin_ok(None, '127.0.0.1:8080')
    assert not p.origin_ok('file://', '127.0.0.1:8080')
    assert p.host_ok('127.0.0.1:8080') and p.host_ok('localhost:8080') and p.host_ok('[::1]:8080')
    assert not p.host_ok('attacker.example:8080')  # DNS rebinding to 127.0.0.1
    assert not p.host_ok(None)
    q = security.AccessPolicy(
        '0.0.0.0', 8080, 't' * 20, allowed_origins=['http://rig-pc.lab:8080'], allowed_hosts=['rig-pc.lab']
    )
    assert q.origin_ok('http://rig-pc.lab:8080', 'rig-pc.lab:8080')
    assert not q.host_ok('other.lab:8080')
    assert p.url().startswith('http://127.0.0.1:8080/#token=') and '#token' not in p.url(with_token=False)


# --- frames -------------------------------------------------------------------------------------
def test_throttle_keeps_the_rate_without_drift():
    th = frames.FrameThrottle(10.0)
    taken = [t for t in np.arange(0, 2.0, 0.02) if th.take(round(t, 6))]  # 50 frames/s offered
    assert len(taken) == 20
    # each frame within one offered interval of its nominal time: no drift
    assert np.abs(np.array(taken) - 0.1 * np.arange(20)).max() <= 0.0201
    th = frames.FrameThrottle(10.0)
    assert th.take(0.0) and not th.take(0.05) and th.take(0.5) and not th.take(0.55)  # a late frame


def test_jpeg_packet_round_trip_and_scaling():
    img = cv2.imread(str(ROOT / 'config' / 'sim' / 'background.png'))
    pkt = frames.make_packet('camera', img, stamp=12.5, recv=100.0, seq=7, max_width=320, quality=70)
    ch, head, jpg = frames.unpack_frame(pkt)
    assert ch == 'camera' and head['seq'] == 7 and head['stamp'] == 12.5
    assert (head['width'], head['height'], head['src_width'], head['src_height']) == (320, 270, 640, 540)
    dec = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
    assert dec.shape == (270, 320, 3)
    small = cv2.resize(img, (320, 270), interpolation=cv2.INTER_AREA)
    assert np.abs(dec.astype(int) - small).mean() < 4  # a faithful preview
    with pytest.raises(frames.EncodeError):
        frames.encode_jpeg(np.zeros((0, 0, 3), np.uint8))
    with pytest.raises(ValueError):
        frames.unpack_frame(b'\x09\x00\x00\x00\x05\x00\x00\x00{}')


def test_serialized_images_are_read_without_deserializing_them():
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Image

    from fish_core.image import FrameError, fill_image, image_to_bgr

    rng = np.random.default_rng(1)
    for frame_id, encoding, shape in (('', 'bgr8', (5, 7, 3)), ('cam', 'rgb8', (54, 64, 3)),
                                      ('viewport_x', 'bgr8', (77, 137, 3))):   # every string alignment
        img = rng.integers(0, 255, shape, dtype=np.uint8)
        msg = fill_image(Image(), img, encoding)
        msg.header.frame_id = frame_id
        msg.header.stamp = Time(sec=12, nanosec=345)
        raw = serialize_message(msg)
        view = frames.parse_image_cdr(raw)
        got = (view.width, view.height, view.step, view.encoding)
        assert got == (msg.width, msg.height, msg.step, encoding)
        assert (view.header.frame_id, view.header.stamp.sec, view.header.stamp.nanosec) == (frame_id, 12, 345)
        np.testing.assert_array_equal(image_to_bgr(view), image_to_bgr(msg))
        for cut in (3, 20, len(raw) - 1):
            with pytest.raises(FrameError):
                image_to_bgr(frames.parse_image_cdr(raw[:cut]))
    with pytest.raises(FrameError, match='little-endian'):
        frames.parse_image_cdr(b'\x00\x00\x00\x00' + raw[4:])        # big-endian CDR


# --- overlays -----------------------------------------------------------------------------------
def test_overlay_geometry_in_camera_and_display_pixels():
    cam = overlay.ViewMap.camera(CAL, (640, 540))
    assert cam(0, 0) == pytest.approx([0, 0]) and cam(1, 1) == pytest.approx([640, 540])
    assert overlay.ViewMap.camera(CAL, (320, 270))(1, 1) == pytest.approx([320, 270])  # a scaled frame
    step = {'w_target': 8, 'direction': -1, 'x_target': 0.15, 'y_target': 0.4}
    p = overlay.primitives(cam, 10, step, real=(0.25, 0.5), virtual=(0.15, 0.45))
    assert p['target']['cell'] == 1  # mirrored cell 8 guiding left = absolute cell 1
    assert p['target']['rect'][0] == pytest.approx([64, 0]) and p['target']['rect'][2] == pytest.approx(
        [128, 540]
    )
    assert p['real'] == pytest.approx([160, 270]) and p['virtual']['point'] == pytest.approx([96, 243])
    assert len(p['grid']) == 9 and p['grid'][0] == pytest.approx([64, 0, 64, 540])
    assert overlay.primitives(cam, 10, {'w_target': -1}, real=(math.nan, 0.5))['target'] is None
    disp = overlay.ViewMap.display(CAL)
    assert disp(0.5, 0.5) == pytest.approx([683, 384])
    img = np.zeros((540, 640, 3), np.uint8)
    drawn = overlay.draw(img, p)
    assert (drawn != 0).any() and not img.any()
    assert tuple(drawn[270, 154]) != (0, 0, 0)  # the real-centroid cross
    assert not overlay.draw(img, p, layers=()).any()


# --- calibration --------------------------------------------------------------------------------
def camera_frame_of_pattern(cal, truth_cal=None, rotate_deg=0.0, seed=3):
    """What the simulated camera sees while the display shows the ArUco pattern (fish_sim's renderer:
    warp through the TRUE calibration, blur, gain, noise, three fish in front)."""
    layout = marker_layout(cal.display_size)
    pattern = render_pattern(cal.display_size, layout)
    view = CameraView(truth_cal or cal, seed=seed)
    img, _ = view.render(pattern, (0.3, 0.6))
    if rotate_deg:
        h, w = img.shape[:2]
        M = cv2.getRotationMatrix2D((w / 2, h / 2), rotate_deg, 1.0)
        img = cv2.warpAffine(img, M, (w, h), borderValue=(40, 40, 40))
    return img, layout


def test_aruco_calibration_recovers_the_simulated_rigs_maps():
    img, layout = camera_frame_of_pattern(CAL)
    found = detect_markers(img)
    assert len(found) >= 10
    cal, report = calib.fit_maps(found, layout, (640, 540), CAL.display_size)
    assert cal.a == pytest.approx(CAL.a, rel=2e-3) and cal.c == pytest.approx(CAL.c, rel=2e-3)
    assert abs(cal.b) < 2e-3 and abs(cal.d) < 2e-3  # viewport units (1 px = 0.0016)
    assert (cal.e, cal.f, cal.g, cal.h) == (1366.0, 0.0, 768.0, 0.0)
    assert report['rms_px'] < 1.5 and abs(report['rotation_deg']) < 0.2
    assert not [w for w in report['warnings'] if 'not found' not in w]  # a fish may hide a marker
    # the same recovers a camera that sees a shifted, smaller part of the display
    truth = Calibration(
        a=1 / 560,
        b=-0.05,
        c=1 / 500,
        d=-0.03,
        e=1366.0,
        f=0.0,
        g=768.0,
        h=0.0,
        camera_size=(640, 540),
        display_size=(1366, 768),
    )
    img, layout = camera_frame_of_pattern(CAL, truth)
    cal, _ = calib.fit_maps(detect_markers(img), layout, (640, 540), CAL.display_size)
    assert cal.a == pytest.approx(truth.a, rel=3e-3) and cal.b == pytest.approx(truth.b, abs=2e-3)
    assert cal.c == pytest.approx(truth.c, rel=3e-3) and cal.d == pytest.approx(truth.d, abs=2e-3)
    # keep a..d (clicked boundaries), fit e..h: the display's own map comes out
    base = Calibration(
        **{k: getattr(truth, k) for k in 'abcd'}, camera_size=(640, 540), display_size=(1366, 768)
    )
    cal, _ = calib.fit_maps(
        detect_markers(img), layout, (640, 540), CAL.display_size, 'keep_camera_map', base
    )
    assert cal.e == pytest.approx(1366, rel=3e-3) and abs(cal.f) < 3 and cal.g == pytest.approx(768, rel=3e-3)
    comp = calib.compare(cal, CAL)
    assert comp['constants']['a']['old'] == CAL.a and comp['max_viewport_shift'] > 0.03


def test_aruco_calibration_says_what_is_wrong():
    img, layout = camera_frame_of_pattern(CAL, rotate_deg=4.0)
    cal, report = calib.fit_maps(detect_markers(img), layout, (640, 540), CAL.display_size)
    # cv2 turns +4 deg counter-clockwise; the report counts clockwise on screen (y down) as positive
    assert report['rotation_deg'] == pytest.approx(-4.0, abs=0.3) and any(
        'turned' in w for w in report['warnings']
    )
    blank = np.full((540, 640, 3), 200, np.uint8)
    with pytest.raises(CalibrationError, match='found 0 of the 12 markers'):
        calib.fit_maps(detect_markers(blank), layout, (640, 540), CAL.display_size)
    with pytest.raises(CalibrationError, match='mode'):
        calib.fit_maps({}, layout, (640, 540), CAL.display_size, mode='guess')
    avg = average_detections([{1: np.zeros((4, 2))}, {1: np.ones((4, 2)), 2: np.ones((4, 2))}], 2)
    assert list(avg) == [1] and avg[1] == pytest.approx(np.full((4, 2), 0.5))


def test_clicked_calibration_is_tools_calibrates_procedure():
    cal = calib.manual(
        (640, 540),
        (1366, 768),
        (40, 600, 20, 520),
        display_points=[(200, 150), (1100, 600)],
        camera_points=[(100, 100), (500, 400)],
    )
    assert cal.a == pytest.approx(1 / 560) and cal.b == pytest.approx(-40 / 560)
    x0, y0 = cal.camera_to_viewport(100, 100)
    assert cal.viewport_to_display(x0, y0) == pytest.approx((200, 150))
    assert calib.manual((640, 540), (1366, 768), (0, 640, 0, 540)).e == 1366.0
    with pytest.raises(CalibrationError, match='left boundary'):
        calib.manual((640, 540), (1366, 768), (-5000, 600, 20, 520))
    with pytest.raises(CalibrationError, match='two each'):
        calib.manual((640, 540), (1366, 768), (40, 600, 20, 520), display_points=[(1, 2)])


# --- health -------------------------------------------------------------------------------------
def test_rates_stalls_gaps_and_tracker_report():
    m = health.RateMeter(window=3.0)
    for i in range(31):
        m.tick(i * 0.1)
    assert m.rate(3.0) == pytest.approx(10.0, rel=0.05) and not m.stalled(3.0)
    assert m.stalled(3.0 + 2.5) and m.stall_limit() == 2.0
    assert not health.RateMeter().stalled(100.0)  # never seen: not a stall
    once = health.RateMeter()
    once.tick(1.0)
    assert not once.stalled(60.0)  # seen once: no rate to miss
    rep = health.parse_tracker_report(
        '396 frames, 396 centroids, 2 without real fish, 1 skipped; 3.68 ms per frame'
    )
    assert rep == {'frames': 396, 'centroids': 396, 'no_fish': 2, 'skipped': 1, 'ms_per_frame': 3.68}
    assert health.parse_tracker_report('tracker ready') is None
    assert health.moving_average([1, 3, None, 5], 2) == [1, 2, 3, 5]


def test_step_health_counts_missed_boundaries_and_latency():
    h = health.StepHealth(period=1.0)
    for k, t in enumerate([0.0, 1.0, 2.0, 5.0, 6.0]):
        h.on_centroid(t + 0.01, 10.0 + k)
        assert h.on_step(t + 0.01, 10.0 + k + 0.004) == pytest.approx(0.004)
    assert h.missed == 2
    assert h.on_step(0.0, 20.0) is None and h.missed == 2  # restarted clock, unknown centroid
    assert h.latency_ms()['p99'] == pytest.approx(4.0)


# --- state --------------------------------------------------------------------------------------
def agent_step(n, x_real, x_virtual, mode='learned', direction=1):
    m = AgentStep(
        step=n,
        mode=mode,
        direction=direction,
        num_cells=10,
        w_real=int(x_real * 10),
        w_virtual=int(x_virtual * 10) if x_virtual == x_virtual else -1,
        w_target=7,
        x_target=0.75,
        y_target=0.5,
        reward=0.1,
        x_real=x_real,
        y_real=0.5,
        x_virtual=x_virtual,
        y_virtual=0.5,
    )
    m.header.stamp = Time(sec=n)
    return m


def test_state_aggregates_steps_alarms_and_overlays():
    clock = [0.0]
    st = ConsoleState(clock=lambda: clock[0])
    st.set_calibration(CAL, 'config/calibration.yaml')
    for n in range(80):  # the school flips side every step whatever the virtual group (a ramp) does
        clock[0] = n * 0.2
        st.on_centroid(0.5, 0.5, float(n), now=clock[0])
        st.on_step(agent_step(n, 0.2 + 0.6 * (n % 2), 0.1 + n / 100))
    snap = st.snapshot()
    json.dumps(snap, allow_nan=False)
    assert snap['step']['step'] == 79 and snap['health']['rates']['agent/step'] == pytest.approx(5.0, rel=0.1)
    assert snap['overlay']['camera']['prims']['target']['cell'] == 7
    assert any('not following' in w for w in snap['warnings'])  # x_real independent of x_virtual
    follower = ConsoleState(clock=lambda: clock[0])
    xv = 0.5 + 0.4 * np.sin(np.arange(80) / 6)
    for n in range(80):  # the school follows two steps behind
        follower.on_step(agent_step(n, float(xv[max(0, n - 2)]), float(xv[n])))
    assert follower.snapshot()['health']['following_r'] > 0.95
    assert not snap['alarms']
    assert [h['step'] for h in st.steps_since(st.seq - 3)] == [77, 78, 79]
    clock[0] += 10.0
    snap = st.snapshot()
    assert any(a.startswith('agent/step: nothing for') for a in snap['alarms'])
    st.forget('agent/step')                          # no longer read: no alarm
    assert not any(a.startswith('agent/step') for a in st.snapshot()['alarms'])
    st.set_nodes({'q_agent'})
    assert any('virtual_fish_display is gone' in a for a in st.snapshot()['alarms']) is False  # never seen
    st.set_nodes({'q_agent', 'virtual_fish_display'})
    st.set_nodes({'q_agent'})
    assert any('virtual_fish_display is gone' in a for a in st.snapshot()['alarms'])
    st.on_protocol('{"phase": "train", "step": 10, "steps": 1800}')
    assert st.snapshot()['protocol']['steps'] == 1800
    st.on_protocol('not json')
    assert 'not JSON' in st.snapshot()['protocol']['error']
    st.on_log(30, 'fish_sim', 'cannot keep up', 1.0)
    st.on_log(
        20, 'fish_tracker', '96 frames, 96 centroids, 0 without real fish, 0 skipped; 3.50 ms per frame', 2.0
    )
    snap = st.snapshot()
    assert snap['logs'][-1]['text'] == 'cannot keep up' and snap['health']['tracker']['ms_per_frame'] == 3.5
    d = step_to_dict(agent_step(3, 0.2, math.nan))
    assert d['x_virtual'] is None and d['stamp'] == 3.0


def test_q_table_view(tmp_path):
    from fish_core.learner import save_q
    q = np.zeros((10, 10, 5))
    q[3, 4] = [0.1, 0.2, 0.9, 0.3, -0.5]
    save_q(tmp_path / 'q.npz', q, {'source': 'q_agent', 'train_steps_done': 12})
    view = qtable.read_table([str(tmp_path / 'q.npz'), ''], state=(3, 4))
    assert view['state_q'] == [0.1, 0.2, 0.9, 0.3, -0.5] and view['actions'] == [-2, -1, 0, 1, 2]
    assert view['argmax'][0][3][4] == 0 and view['max'][0][3][4] == 0.9 and view['step'] == 12
    assert qtable.read_table([str(tmp_path / 'missing.npz')]) is None
    (tmp_path / 'bad.npz').write_bytes(b'not a zip')
    with pytest.raises(qtable.QTableError, match='bad.npz'):
        qtable.read_table([str(tmp_path / 'bad.npz')])
    # an object array would need a pickle: refused, never unpickled
    np.savez(tmp_path / 'obj.npz', q=np.array([{'a': 1}], dtype=object))
    with pytest.raises(qtable.QTableError):
        qtable.read_table([str(tmp_path / 'obj.npz')])


# --- classifier from clicks -------------------------------------------------------------------------
def test_classifier_from_clicks_separates_real_from_virtual_fish():
    from fish_vision.renderer import Renderer, load_sprite
    from fish_vision.sprite import default_sprite_path

    renderer = Renderer(CAL, 'fish', load_sprite(default_sprite_path()))
    view = CameraView(CAL, seed=2)
    virtual_xy = np.array([[0.7, 0.5], [0.75, 0.42], [0.66, 0.58]])
    img, truth = view.render(renderer.render(virtual_xy, 1).copy(), (0.3, 0.5))
    bg = cv2.imread(str(ROOT / 'config' / 'sim' / 'background.png'))
    mask = view.fish_mask((0.3, 0.5)) > 0  # where the real fish are drawn
    kernel = np.ones((5, 5), np.uint8)
    inner = cv2.erode(mask.astype(np.uint8), kernel) > 0  # clicks a person makes: on the fish
    outer = cv2.dilate(mask.astype(np.uint8), kernel) > 0
    real_pts = [(u, v) for v, u in np.argwhere(inner)[::40][:8]]
    fg = classify.foreground(img, bg, 40.0)
    virt_pts = [(u, v) for v, u in np.argwhere(fg & ~outer)[::40][:10]]  # the virtual fish on the display
    real_px, virt_px = classify.training_pixels(img, real_pts, virt_pts, 2, bg, 40.0)
    assert len(real_px) >= 20 and len(virt_px) >= 30
    model, lut, report = classify.train(img, real_pts, virt_pts, 2, bg, 40.0)
    assert report['accuracy'] >= 0.9 and report['pixels_real'] == len(real_px)
    # the tracker's step 2 with the new LUT: most real-fish pixels real, most virtual-fish pixels not
    ys, xs = np.nonzero(fg)
    is_real = lut.is_real_bgr(img[ys, xs])
    on_fish = mask[ys, xs]
    assert is_real[on_fish].mean() > 0.8 and is_real[~on_fish].mean() < 0.2
    prev = classify.preview(img, lut, bg)
    assert (prev[mask] == (0, 0, 255)).all(axis=1).mean() > 0.7
    with pytest.raises(ValueError, match='click at least one'):
        classify.train(img, real_pts, [], 2, bg)
    with pytest.raises(ValueError, match='at least 4 pixels'):
        classify.train(img, [(5, 5)], [(600, 500)], 1, bg)  # clicks on the background only
