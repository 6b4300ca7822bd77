"""The faster tracker pipeline (byte pre-test + compiled exact test, region of interest) against the
one it replaced (an L1 pre-test by cv2.transform, kept as the reference in helpers/reference_tracker):
the same foreground, the same real pixels and the same centroid on the same frames."""

import numpy as np
import pytest
from helpers.reference_tracker import ReferenceTracker

from fish_vision.pipeline import Tracker, tank_roi


def same_result(a, b):
    return (a.centroid, a.centroid_camera, a.n_foreground, a.n_real, a.n_final) == \
        (b.centroid, b.centroid_camera, b.n_foreground, b.n_real, b.n_final)


@pytest.mark.parametrize('theta', [0.5, 3.0, 40.0, 40.5, 120.5, 254.0, 255.0, 300.0, 441.0])
def test_step1_equals_the_reference_on_random_images(theta):
    rng = np.random.default_rng(int(theta * 2))
    bg = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
    changed = (rng.random(bg.shape[:2]) < 0.5)[..., None]
    frame = np.clip(bg.astype(int) + rng.integers(-60, 61, bg.shape) * changed, 0, 255).astype(np.uint8)
    new, old = Tracker(bg, threshold=theta), ReferenceTracker(bg, threshold=theta)
    for f in (frame, rng.integers(0, 256, bg.shape, dtype=np.uint8)):
        (p1, c1), (p0, c0) = new.foreground_points(f), old.foreground_points(f)
        assert np.array_equal(p1, p0) and np.array_equal(c1, c0)


def test_step1_takes_read_only_and_strided_frames():
    """The console's frozen frames and a message's buffer are read-only; a crop is a strided view: the
    compiled test has a signature for each (a missing one raised TypeError in the console's training)."""
    rng = np.random.default_rng(1)
    bg = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    frame = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    want = ReferenceTracker(bg, threshold=40.0).foreground_points(frame)
    tracker = Tracker(bg, threshold=40.0)
    read_only = frame.copy()
    read_only.setflags(write=False)
    big = np.zeros((40, 100, 3), np.uint8)
    big[:, ::2] = frame
    for f in (read_only, big[:, ::2]):
        got = tracker.foreground_points(f)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])


def rendered_frames(rig, n):
    rng = np.random.default_rng(5)
    return [rig.view.render(rig.display(tuple(rng.uniform(0.2, 0.8, 2)), seed=k),
                            tuple(rng.uniform(0.2, 0.8, 2)))[0] for k in range(n)]


def test_pipeline_centroids_equal_the_reference_on_rendered_rig_frames(sim_rig, trained):
    lut = trained[1]
    frames = rendered_frames(sim_rig, 8)
    old = ReferenceTracker(sim_rig.background, lut, calibration=sim_rig.cal)
    for roi in (None, 'tank'):
        new = Tracker(sim_rig.background, lut, calibration=sim_rig.cal, roi=roi)
        for f in frames:
            a, b = new.process(f, want_mask=True), old.process(f, want_mask=True)
            assert a.centroid is not None and same_result(a, b), roi
            assert np.array_equal(a.mask, b.mask) and np.array_equal(a.real_points, b.real_points)


def test_tank_roi_is_the_calibrated_viewport_and_ignores_what_lies_outside(sim_rig):
    # the rig's camera sees the viewport over pixels 20..620 x 15..525 of its 640x540 frames
    assert tank_roi(sim_rig.cal, (640, 540)) == (20, 15, 621, 526)
    assert tank_roi(sim_rig.cal, (1280, 1080)) == (40, 30, 1241, 1051)     # rescaled onto the frame
    frame = sim_rig.background.copy()
    frame[2:8, 2:8] = 0                                                   # outside the tank
    frame[200:210, 300:310] = 0                                           # inside
    inside = Tracker(sim_rig.background, calibration=sim_rig.cal, opening_iterations=0, roi='tank')
    whole = Tracker(sim_rig.background, calibration=sim_rig.cal, opening_iterations=0)
    assert inside.process(frame).n_foreground == 100 and whole.process(frame).n_foreground == 136
    assert inside.process(frame).centroid_camera == (304.5, 204.5)
    with pytest.raises(ValueError, match='roi'):
        Tracker(sim_rig.background, roi=(0, 0, 700, 10))


def test_the_spread_is_the_final_masks_second_moments_in_the_viewport(sim_rig, trained):
    """TrackResult.spread (published on school/spread): the population (var_x, var_y, cov_xy) of the
    final mask's pixels mapped through the calibration, computed here from the mask itself."""
    tracker = Tracker(sim_rig.background, trained[1], calibration=sim_rig.cal)
    for frame in rendered_frames(sim_rig, 3):
        result = tracker.process(frame, want_mask=True)
        v, u = np.nonzero(result.mask)
        x, y = sim_rig.cal.camera_to_viewport(u * tracker.sx, v * tracker.sy)
        want = (np.var(x), np.var(y), np.mean((x - x.mean()) * (y - y.mean())))
        assert np.allclose(result.spread, want, rtol=1e-9, atol=1e-15)
        assert np.allclose(result.centroid, (x.mean(), y.mean()), rtol=1e-9)
