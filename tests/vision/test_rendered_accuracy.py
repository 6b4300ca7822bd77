"""Tracker accuracy on frames rendered by fish_vision.camera_view, whose ground truth is known."""

import numpy as np
import pytest
from sim_rig import SimRig, trained_on

from fish_vision.pipeline import Tracker


@pytest.fixture
def sim_rig_and_lut():
    """A rig of each test's own, its classifier trained on it first, then the test's frames: the
    session's shared rig has rendered (noise, fish moving) whatever the tests before in that worker
    rendered, so these frames, and whether the worst of them passed, depended on the order the tests
    ran in. This is the sequence the module saw when it ran first in a session."""
    rig = SimRig()
    return rig, trained_on(rig)[1]


@pytest.fixture
def sim_rig(sim_rig_and_lut):
    return sim_rig_and_lut[0]


@pytest.fixture
def tracker(sim_rig_and_lut):
    rig, lut = sim_rig_and_lut
    return Tracker(rig.background, lut, threshold=40.0, opening_iterations=2, kernel_size=5,
                   calibration=rig.cal)


def test_centroid_error_below_001_including_overlaps(sim_rig, tracker):
    rng = np.random.default_rng(11)
    errors, overlaps = [], 0
    for k in range(120):
        school = tuple(rng.uniform(0.06, 0.94, 2))
        if k % 2:   # virtual fish on top of / right next to the real ones
            virtual = (school[0] + rng.uniform(-0.03, 0.03), school[1] + rng.uniform(-0.03, 0.03))
        else:
            virtual = tuple(rng.uniform(0.05, 0.95, 2))
        sim_rig.view.step_fish()
        img, truth = sim_rig.view.render(sim_rig.display(virtual, seed=k), school)
        assert truth is not None
        result = tracker.process(img)
        assert result.centroid is not None, f'frame {k}: real fish visible but no centroid'
        errors.append(np.hypot(result.centroid[0] - truth[0], result.centroid[1] - truth[1]))
        if k % 2:
            # count frames where virtual sprites really overlap the real fish in the image
            bg_only, _ = sim_rig.view.render(sim_rig.display(virtual, seed=k), None)
            fish = sim_rig.view.fish_mask(school) > 0
            d = bg_only.astype(int) - sim_rig.background.astype(int)
            sprite = np.einsum('ijk,ijk->ij', d, d) > 40 ** 2
            overlaps += bool((fish & sprite).any())
    assert overlaps >= 20
    assert max(errors) < 0.01, f'max error {max(errors):.4f}'


def test_virtual_fish_alone_never_produce_a_centroid(sim_rig, tracker):
    rng = np.random.default_rng(12)
    for k in range(40):
        img, truth = sim_rig.view.render(sim_rig.display(tuple(rng.uniform(0.05, 0.95, 2)), seed=100 + k),
                                         None)
        assert truth is None
        result = tracker.process(img)
        assert result.n_foreground > 0            # the sprites are seen ...
        assert result.centroid is None            # ... but not taken for fish


def test_fish_leaving_the_view_give_no_centroid(sim_rig, tracker):
    img, truth = sim_rig.view.render(sim_rig.display(None), (-0.5, -0.5))
    assert truth is None and tracker.process(img).centroid is None
