"""virtual_fish_display logic without ROS: the group's lag law and action rule, the renderer."""

import math

import cv2
import numpy as np
import pytest

from fish_core.calibration import Calibration
from fish_core.params import ParameterError
from fish_vision.renderer import DEFAULT_OFFSETS, Renderer, RenderError, blend, load_sprite
from fish_vision.sprite import default_sprite_path
from virtual_fish_display.group import VirtualGroup, parse_offsets

BG = (220, 230, 240)            # RGB
BG_BGR = np.array(BG[::-1], np.uint8)


def test_lag_is_exact_and_frame_rate_independent():
    coarse = VirtualGroup(inv_tau_virtual=1.0, x0=(0.5, 0.5))
    fine = VirtualGroup(inv_tau_virtual=1.0, x0=(0.5, 0.5))
    for g in (coarse, fine):
        g.advance_to(10.0)
        assert g.apply_action(+2, 10.0, y_target=0.3) == 7
    coarse.advance_to(12.0)
    for k in range(1, 201):
        fine.advance_to(10.0 + k * 0.01)
    expect_x = 0.75 + (0.5 - 0.75) * math.exp(-2.0)
    expect_y = 0.3 + (0.5 - 0.3) * math.exp(-2.0)
    for g in (coarse, fine):
        assert g.position == pytest.approx((expect_x, expect_y), abs=1e-12)
    assert coarse.target == (0.75, 0.3)


def test_action_rule_uses_current_cell_absolute_and_clips():
    g = VirtualGroup(inv_tau_virtual=1000.0, num_cells=10, x0=(0.5, 0.5))
    g.advance_to(0.0)
    assert g.apply_action(-2, 0.0, 0.5) == 3 and g.target[0] == pytest.approx(0.35)
    g.advance_to(1.0)                       # effectively arrived (tau = 1 ms)
    assert g.heading == -1
    assert g.apply_action(-2, 1.0) == 1     # y defaults to the current target y
    g.advance_to(2.0)
    assert g.apply_action(-2, 2.0) == 0     # clipped at the left wall
    g.advance_to(3.0)
    assert g.apply_action(+2, 3.0) == 2 and g.heading == 1


def test_action_mid_motion_starts_from_the_position_at_that_instant():
    g = VirtualGroup(inv_tau_virtual=1.0, x0=(0.05, 0.5))
    g.advance_to(0.0)
    g.apply_action(+2, 0.0, 0.5)            # cell 0 -> 2 (x 0.25)
    x1 = g.advance_to(1.0)[0]               # 0.25 - 0.2 e^-1 = 0.176: cell 1
    assert 0.1 <= x1 < 0.2
    assert g.apply_action(+2, 1.0) == 3


def test_clock_jumping_back_restarts_without_moving():
    g = VirtualGroup(inv_tau_virtual=1.0)
    g.advance_to(5.0)
    g.apply_action(+2, 5.0, 0.5)
    g.advance_to(6.0)
    before = g.position
    assert g.advance_to(1.0) == before      # sim restarted: no motion backwards in time
    assert g.advance_to(1.5) != before


def test_offsets_zero_mean_mirrored_with_heading_and_validated():
    off = parse_offsets(DEFAULT_OFFSETS)
    assert off.shape == (4, 2) and np.allclose(off.mean(axis=0), 0.0)
    g = VirtualGroup(x0=(0.4, 0.6))
    right = g.fish_positions()
    assert np.allclose(right.mean(axis=0), (0.4, 0.6))
    g.heading = -1
    left = g.fish_positions()
    assert np.allclose(left[:, 0] - 0.4, -(right[:, 0] - 0.4)) and np.allclose(left[:, 1], right[:, 1])
    for bad in ([0.1], [], [0.1, float('nan')], [0.9, 0.0, -0.9, 0.0]):
        with pytest.raises(ParameterError, match='offsets'):
            parse_offsets(bad)
    with pytest.raises(ParameterError, match='inv_tau_virtual'):
        VirtualGroup(inv_tau_virtual=0.0)


def test_blend_is_alpha_weighted_and_clipped_at_frame_edges():
    frame = np.full((10, 10, 3), 100, np.uint8)
    colour = np.full((4, 4, 3), 200.0, np.float32)
    alpha = np.full((4, 4, 1), 0.25, np.float32)
    box = blend(frame, colour * alpha, alpha, 5, 5)
    assert box == (3, 3, 7, 7)
    assert (frame[3:7, 3:7] == 125).all() and (frame[:3] == 100).all()
    box = blend(frame, colour * alpha, alpha, 0, 0)      # only the lower-right quarter is inside
    assert box == (0, 0, 2, 2) and (frame[0:2, 0:2] == 125).all()
    assert blend(frame, colour * alpha, alpha, -50, 5) is None


def _cal(**kw):
    base = dict(e=400.0, f=20.0, g=200.0, h=10.0, display_size=(440, 220))
    base.update(kw)
    return Calibration(**base)


def _fg_box(frame):
    ys, xs = np.nonzero(np.any(frame != BG_BGR, axis=2))
    return xs.min(), xs.max(), ys.min(), ys.max()


def test_fish_sprite_is_drawn_at_the_calibrated_display_position():
    sprite = load_sprite(default_sprite_path())
    assert sprite.shape[2] == 4 and sprite[..., 3].min() == 0 and sprite[..., 3].max() == 255
    r = Renderer(_cal(), 'fish', sprite, BG, fish_length=0.1)
    frame = r.render(np.array([[0.5, 0.5]]), heading=1).copy()
    x0, x1, y0, y1 = _fg_box(frame)
    # viewport (0.5, 0.5) -> display (0.5*400+20, 0.5*200+10) = (220, 110); fish 40 px long
    assert abs((x0 + x1) / 2 - 220) <= 2 and abs((y0 + y1) / 2 - 110) <= 3
    assert 36 <= x1 - x0 + 1 <= 41
    # red head on the right when heading right, on the left when heading left
    def red_x(img):
        red = (img[..., 2] > 150) & (img[..., 1] < 100)
        return np.nonzero(red)[1].mean()
    assert red_x(frame) > 220
    assert red_x(r.render(np.array([[0.5, 0.5]]), heading=-1)) < 220
    # outside the fish's box the frame is exactly the uniform background
    mask = np.ones(frame.shape[:2], bool)
    mask[y0:y1 + 1, x0:x1 + 1] = False
    assert (frame[mask] == BG_BGR).all()


def test_background_only_and_other_stimuli():
    sprite = load_sprite(default_sprite_path())
    for stim in ('fish', 'silhouette', 'dots', 'stripes'):
        r = Renderer(_cal(), stim, sprite, BG, stimulus_color=(0, 0, 0))
        assert (r.render(None) == BG_BGR).all()
        frame = r.render(np.array([[0.3, 0.4], [0.4, 0.5]]), 1)
        x0, x1, y0, y1 = _fg_box(frame)
        assert x0 < 0.3 * 400 + 20 < x1 and y0 < 0.45 * 200 + 10 < y1, stim
        if stim != 'fish':       # abstract stimuli use only the stimulus colour (plus anti-aliasing)
            changed = frame[np.any(frame != BG_BGR, axis=2)]
            assert (changed.astype(int).sum(axis=1) < BG_BGR.astype(int).sum()).all()
    # stripes move with the group: shifted group -> shifted pattern
    r = Renderer(_cal(), 'stripes', None, BG)
    a = r.render(np.array([[0.5, 0.5]]), 1)[110].copy()
    b = r.render(np.array([[0.55, 0.5]]), 1)[110].copy()
    assert (np.roll(a, 20, axis=0) == b)[240:260].all()


def test_mirrored_calibration_and_bad_inputs(tmp_path):
    sprite = load_sprite(default_sprite_path())
    r = Renderer(_cal(e=-400.0, f=420.0), 'fish', sprite, BG, fish_length=0.1)
    frame = r.render(np.array([[0.25, 0.5]]), heading=1)     # -> display x = 320, fish faces display-left
    x0, x1, _, _ = _fg_box(frame)
    assert abs((x0 + x1) / 2 - 320) <= 2
    red = (frame[..., 2] > 150) & (frame[..., 1] < 100)
    assert np.nonzero(red)[1].mean() < 320
    with pytest.raises(RenderError, match='stimulus'):
        Renderer(_cal(), 'ghosts', sprite)
    with pytest.raises(RenderError, match='background_color'):
        Renderer(_cal(), 'dots', None, (300, 0, 0))
    png = tmp_path / 'opaque.png'
    cv2.imwrite(str(png), np.zeros((5, 5, 3), np.uint8))
    with pytest.raises(RenderError, match='alpha'):
        load_sprite(png)
    with pytest.raises(RenderError, match='cannot read'):
        load_sprite(tmp_path / 'missing.png')
