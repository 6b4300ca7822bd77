"""The tracker on real footage (idtracker.ai test_A.avi: 8 juvenile zebrafish, dark on light), with a
median background and no virtual fish, against an independent numpy + scipy.ndimage computation."""

import time

import numpy as np
import pytest
from helpers import footage

from fish_core.calibration import Calibration
from fish_vision.background import median_background
from fish_vision.pipeline import Tracker

THETA = 40.0
ITER = 2


@pytest.fixture(scope='module')
def video():
    try:
        return footage.fetch()
    except RuntimeError as err:      # a missing real part fails the test, it never skips it
        pytest.fail(f'footage unavailable: {err}')


def _cross(mask, combine):
    """One erosion (combine=np.logical_and) or dilation (np.logical_or) with the 3x3 cross, outside
    the array counting as 0 (scipy.ndimage's border_value=0), written with numpy shifts only."""
    out = mask.copy()
    pad = np.pad(mask, 1, constant_values=False)
    for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):
        combine(out, pad[dy:dy + mask.shape[0], dx:dx + mask.shape[1]], out=out)
    return out


def independent_centroid(frame, bg):
    """numpy-only threshold (integer |p - p~|^2 > theta^2) + an opening with the same cross element
    written with array shifts (not OpenCV) on the bounding box of the foreground + mean of
    coordinates."""
    d = frame.astype(np.int32) - bg.astype(np.int32)
    fg = np.einsum('ijk,ijk->ij', d, d) > THETA ** 2
    ys, xs = np.nonzero(fg)
    if len(xs) == 0:
        return None, 0
    pad = ITER + 2
    y0, x0 = max(0, ys.min() - pad), max(0, xs.min() - pad)
    opened = fg[y0:ys.max() + pad + 1, x0:xs.max() + pad + 1]
    for combine in (np.logical_and,) * ITER + (np.logical_or,) * ITER:
        opened = _cross(opened, combine)
    ys, xs = np.nonzero(opened)
    if len(xs) == 0:
        return None, 0
    return (xs.mean() + x0, ys.mean() + y0), len(xs)


def test_independent_opening_equals_scipy_on_random_masks():
    # the shift-based opening above is checked once against scipy.ndimage's on random masks
    from scipy import ndimage
    rng = np.random.default_rng(0)
    for density in (0.3, 0.6, 0.8):
        mask = rng.random((60, 80)) < density
        ours = mask
        for combine in (np.logical_and,) * ITER + (np.logical_or,) * ITER:
            ours = _cross(ours, combine)
        ref = ndimage.binary_opening(mask, structure=ndimage.generate_binary_structure(2, 1), iterations=ITER)
        assert np.array_equal(ours, ref)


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
