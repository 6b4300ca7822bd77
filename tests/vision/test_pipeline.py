"""Each tracker step against hand-made images, plus bad frames."""

import cv2
import numpy as np
import pytest

from fish_core.calibration import Calibration
from fish_core.image import fill_image, image_to_bgr
from fish_vision.background import median_background
from fish_vision.classifier import N_COLOURS, ColourLut
from fish_vision.pipeline import FrameError, Tracker

H, W = 60, 80


def flat(colour=(100, 100, 100)):
    return np.full((H, W, 3), colour, np.uint8)


def brute_force_foreground(frame, bg, theta):
    d = frame.astype(np.float64) - bg.astype(np.float64)
    return np.sqrt((d ** 2).sum(axis=2)) > theta


# --- step 1 -----------------------------------------------------------------------------------
def test_step1_threshold_is_euclidean_and_strict():
    bg = flat()
    frame = bg.copy()
    cases = {(5, 5): (23, 23, 23),   # |d| = 39.8  -> background
             (5, 10): (24, 23, 23),  # |d| = 40.4  -> foreground
             (5, 15): (40, 0, 0),    # |d| = 40 exactly -> not > theta
             (5, 20): (41, 0, 0),    # 41 -> foreground
             (5, 25): (20, 20, 20),  # L1 = 60 > theta but L2 = 34.6 -> background
             (5, 30): (-30, 0, -27)}  # negative differences count too: 40.4
    for (y, x), d in cases.items():
        frame[y, x] = np.clip(np.array(bg[y, x], int) + d, 0, 255)
    t = Tracker(bg, threshold=40.0, opening_iterations=0)
    pts, colours = t.foreground_points(frame)
    found = {(int(y), int(x)) for x, y in pts}
    assert found == {(5, 10), (5, 20), (5, 30)}
    assert np.array_equal(colours, frame[pts[:, 1], pts[:, 0]])


@pytest.mark.parametrize('theta', [3.0, 40.0, 120.5, 254.0, 300.0, 420.0])
def test_step1_matches_brute_force_on_random_images(theta):
    rng = np.random.default_rng(int(theta))
    bg = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    frame = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    t = Tracker(bg, threshold=theta, opening_iterations=0)
    pts, _ = t.foreground_points(frame)
    mask = np.zeros((H, W), bool)
    mask[pts[:, 1], pts[:, 0]] = True
    assert np.array_equal(mask, brute_force_foreground(frame, bg, theta))


# --- step 2 -----------------------------------------------------------------------------------
def dark_is_real_lut(limit=80):
    table = np.zeros(N_COLOURS, bool)
    r, g, b = np.meshgrid(np.arange(limit), np.arange(limit), np.arange(limit), indexing='ij')
    table[(r << 16 | g << 8 | b).ravel()] = True
    return ColourLut(table)


def test_step2_keeps_only_pixels_the_classifier_calls_real():
    bg = flat((220, 220, 220))
    frame = bg.copy()
    frame[10:20, 10:20] = (30, 30, 30)      # real fish (dark)
    frame[30:40, 40:60] = (60, 60, 200)     # virtual fish (red sprite), bigger
    t = Tracker(bg, lut=dark_is_real_lut(), opening_iterations=0)
    r = t.process(frame, want_mask=True)
    assert r.n_foreground == 100 + 200 and r.n_real == 100
    assert r.centroid_camera == pytest.approx((14.5, 14.5))
    assert set(map(tuple, r.real_points)) == {(x, y) for x in range(10, 20) for y in range(10, 20)}


def test_step2_uses_colour_order_rgb_of_bgr_frames():
    table = np.zeros(N_COLOURS, bool)
    table[200 << 16 | 10 << 8 | 20] = True        # r=200 g=10 b=20
    lut = ColourLut(table)
    assert list(lut.is_real_bgr(np.array([[20, 10, 200], [200, 10, 20]], np.uint8))) == [True, False]


def test_virtual_fish_alone_give_no_centroid():
    bg = flat((220, 220, 220))
    frame = bg.copy()
    frame[30:40, 40:60] = (60, 60, 200)
    r = Tracker(bg, lut=dark_is_real_lut()).process(frame)
    assert r.n_foreground == 200 and r.n_real == 0 and r.centroid is None and r.centroid_camera is None


# --- step 3 -----------------------------------------------------------------------------------
def test_step3_opening_removes_specks_and_thin_lines_keeps_bodies():
    bg = flat((220, 220, 220))
    frame = bg.copy()
    frame[20:30, 20:36] = 30          # a fish body 16x10
    frame[5, 70] = 30                 # isolated speck
    frame[50, 5:60] = 30              # 1-px line (e.g. a virtual fish's dark stripe)
    frame[40:42, 60:75] = 30          # 2-px line
    t = Tracker(bg, opening_iterations=2, kernel_size=3)
    r = t.process(frame, want_mask=True)
    assert r.n_real == 160 + 1 + 55 + 30
    ys, xs = np.nonzero(r.mask)
    assert xs.min() >= 20 and xs.max() <= 35 and ys.min() >= 20 and ys.max() <= 29
    assert r.n_final > 100
    assert r.centroid_camera == pytest.approx((27.5, 24.5), abs=0.3)


@pytest.mark.parametrize('iterations,ksize', [(1, 3), (2, 3), (3, 5), (1, 7)])
def test_step3_roi_opening_equals_full_image_opening(iterations, ksize):
    rng = np.random.default_rng(iterations * 10 + ksize)
    bg = flat((220, 220, 220))
    frame = bg.copy()
    for _ in range(12):              # random blobs, some touching the image border
        c = (int(rng.integers(0, W)), int(rng.integers(0, H)))
        cv2.ellipse(frame, c, (int(rng.integers(1, 12)), int(rng.integers(1, 6))), float(rng.uniform(0, 180)),
                    0, 360, (30, 30, 30), -1)
    frame[rng.random((H, W)) < 0.02] = 30
    t = Tracker(bg, opening_iterations=iterations, kernel_size=ksize)
    r = t.process(frame, want_mask=True)
    p2 = np.zeros((H, W), np.uint8)
    p2[brute_force_foreground(frame, bg, 40.0)] = 255
    full = cv2.morphologyEx(p2, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (ksize, ksize)),
                            iterations=iterations)
    assert np.array_equal(r.mask, full)
    m = cv2.moments(full, binaryImage=True)
    if m['m00']:
        assert r.centroid_camera == pytest.approx((m['m10'] / m['m00'], m['m01'] / m['m00']))
    else:
        assert r.centroid is None


# --- step 4 + mapping -------------------------------------------------------------------------
def test_step4_centroid_and_camera_to_viewport_mapping():
    bg = flat((220, 220, 220))
    frame = bg.copy()
    frame[10:20, 10:30] = 30      # centre (19.5, 14.5), 200 px
    frame[40:50, 50:60] = 30      # centre (54.5, 44.5), 100 px
    cal = Calibration(**Calibration.camera_from_boundaries(4, 76, 6, 54), camera_size=(W, H))
    r = Tracker(bg, opening_iterations=0, calibration=cal).process(frame)
    u = (19.5 * 200 + 54.5 * 100) / 300
    v = (14.5 * 200 + 44.5 * 100) / 300
    assert r.centroid_camera == pytest.approx((u, v))
    assert r.centroid == pytest.approx(((u - 4) / 72, (v - 6) / 48))


def test_mapping_rescales_when_calibration_was_measured_at_another_size():
    bg = flat((220, 220, 220))
    frame = bg.copy()
    frame[10:20, 10:30] = 30
    cal = Calibration(**Calibration.camera_from_boundaries(0, 2 * W, 0, 2 * H), camera_size=(2 * W, 2 * H))
    r = Tracker(bg, calibration=cal).process(frame)
    assert r.centroid == pytest.approx((19.5 / W, 14.5 / H))


def test_empty_scene_gives_no_centroid_never_nan():
    bg = flat()
    r = Tracker(bg).process(bg.copy())
    assert r.centroid is None and r.n_foreground == 0


# --- bad frames -------------------------------------------------------------------------------
@pytest.mark.parametrize('frame,why', [
    (np.zeros((H, W), np.uint8), 'HxWx3'),
    (np.zeros((H, W, 3), np.float32), 'uint8'),
    (np.zeros((0, W, 3), np.uint8), 'empty'),
    (np.zeros((H + 1, W, 3), np.uint8), 'background'),
    (None, 'not an image'),
])
def test_bad_frames_raise_frame_error(frame, why):
    t = Tracker(flat())
    with pytest.raises(FrameError, match=why):
        t.process(frame)
    assert t.process(flat()).centroid is None        # and the tracker still works afterwards


def test_bad_parameters_refused():
    with pytest.raises(ValueError, match='threshold'):
        Tracker(flat(), threshold=0)
    with pytest.raises(ValueError, match='opening_iterations'):
        Tracker(flat(), opening_iterations=-1)


def test_median_background_removes_moving_fish():
    bg = flat((200, 200, 200))
    frames = []
    for k in range(5):
        f = bg.copy()
        f[10:20, 10 + 12 * k:20 + 12 * k] = 30
        frames.append(f)
    assert np.array_equal(median_background(frames), bg)
    with pytest.raises(FrameError):
        median_background([bg, np.zeros((5, 5, 3), np.uint8)])


# --- Image messages ---------------------------------------------------------------------------
def test_image_message_round_trip_and_padding():
    from sensor_msgs.msg import Image

    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    msg = fill_image(Image(), frame)
    assert (msg.encoding, msg.width, msg.height, msg.step) == ('bgr8', W, H, 3 * W)
    assert np.array_equal(image_to_bgr(msg), frame)
    padded = np.zeros((H, 3 * W + 4), np.uint8)      # rows padded to a longer step
    padded[:, :3 * W] = frame.reshape(H, -1)
    msg.step = 3 * W + 4
    msg.data = padded.tobytes()
    assert np.array_equal(image_to_bgr(msg), frame)
    msg2 = fill_image(Image(), frame[:, :, ::-1], encoding='rgb8')
    assert np.array_equal(image_to_bgr(msg2), frame)


@pytest.mark.parametrize('change,why', [
    (dict(encoding='mono8'), 'encoding'),
    (dict(encoding='16UC3'), 'encoding'),
    (dict(width=0, height=0, data=b''), 'empty'),
    (dict(data=b'\x00' * 100), 'too short'),
])
def test_bad_image_messages(change, why):
    from sensor_msgs.msg import Image

    msg = fill_image(Image(), flat())
    for k, v in change.items():
        setattr(msg, k, v)
    with pytest.raises(FrameError, match=why):
        image_to_bgr(msg)
