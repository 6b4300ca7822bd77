"""The tracker on real footage (idtracker.ai test_A.avi: 8 juvenile zebrafish, dark on light), with a
median background and no virtual fish, against an independent numpy + scipy.ndimage computation."""

import time

import numpy as np
import pytest
from scipy import ndimage

import footage
from fish_core.calibration import Calibration
from fish_tracker.pipeline import Tracker, median_background

THETA = 40.0
ITER = 2


@pytest.fixture(scope='module')
def video():
    try:
        return footage.fetch()
    except RuntimeError as err:
        pytest.skip(f'footage unavailable: {err}')


def independent_centroid(frame, bg):
    """numpy-only threshold (integer |p - p~|^2 > theta^2) + scipy.ndimage opening (same cross
    element) on the bounding box of the foreground + mean of coordinates."""
    d = frame.astype(np.int32) - bg.astype(np.int32)
    fg = np.einsum('ijk,ijk->ij', d, d) > THETA ** 2
    ys, xs = np.nonzero(fg)
    if len(xs) == 0:
        return None, 0
    pad = ITER + 2
    y0, x0 = max(0, ys.min() - pad), max(0, xs.min() - pad)
    crop = fg[y0:ys.max() + pad + 1, x0:xs.max() + pad + 1]
    opened = ndimage.binary_opening(crop, structure=ndimage.generate_binary_structure(2, 1), iterations=ITER)
    ys, xs = np.nonzero(opened)
    if len(xs) == 0:
        return None, 0
    return (xs.mean() + x0, ys.mean() + y0), len(xs)


def test_tracker_on_real_footage(video, record_property):
    bg = median_background(list(footage.frames(video, every=10)))
    assert bg.shape == (footage.SIZE[1], footage.SIZE[0], 3)
    cal = Calibration.for_sizes(footage.SIZE)
    tracker = Tracker(bg, None, threshold=THETA, opening_iterations=ITER, kernel_size=3, calibration=cal)
    n = visible = 0
    worst = 0.0
    spent = 0.0
    for frame in footage.frames(video):
        t0 = time.perf_counter()
        r = tracker.process(frame)
        spent += time.perf_counter() - t0
        ref, count = independent_centroid(frame, bg)
        n += 1
        if ref is None:
            assert r.centroid is None
            continue
        visible += 1
        assert r.centroid is not None, f'frame {n - 1}: fish visible ({count} px) but no centroid'
        assert r.n_final == count
        ref_vp = cal.camera_to_viewport(*ref)
        worst = max(worst, abs(r.centroid[0] - ref_vp[0]), abs(r.centroid[1] - ref_vp[1]))
    assert n == footage.FRAMES
    assert visible == n            # the eight fish are in view throughout
    assert worst < 1e-9
    per_frame = 1e3 * spent / n
    record_property('tracker_ms_per_frame_1160x938', round(per_frame, 3))
    print(f'\nidtracker.ai test_A.avi: {n} frames, fish visible in {visible}, max centroid difference '
          f'{worst:.2e} viewport units, tracker {per_frame:.2f} ms/frame')
