"""Cell mapping (both directions, every boundary), target cell/point, actions, reward."""

import math

import pytest

from fish_core import (
    ParameterError,
    absolute_action,
    cell_centre_x,
    cell_of,
    mirrored_action,
    reward,
    target_cell,
    target_point,
)


@pytest.mark.parametrize('W', [2, 3, 7, 10])
def test_right_boundaries_belong_to_upper_cell(W):
    for k in range(W):
        b = k / W
        assert cell_of(b, +1, W) == k                       # [k/W, (k+1)/W)
        if k > 0:
            assert cell_of(math.nextafter(b, -1.0), +1, W) == k - 1
        assert cell_of(math.nextafter((k + 1) / W, -1.0), +1, W) == k
    assert cell_of(1.0, +1, W) == W - 1                     # right wall: target-end cell
    assert cell_of(0.0, +1, W) == 0


@pytest.mark.parametrize('W', [2, 3, 7, 10])
def test_left_boundaries_belong_to_lower_absolute_cell(W):
    # left: mirrored cell w = ((W-w-1)/W, (W-w)/W]
    for w in range(W):
        lo, hi = (W - w - 1) / W, (W - w) / W
        assert cell_of(hi, -1, W) == w                      # right end closed
        if w < W - 1:
            assert cell_of(lo, -1, W) == w + 1              # left end open -> next mirrored cell
        assert cell_of(math.nextafter(lo, 2.0), -1, W) == w
    assert cell_of(0.0, -1, W) == W - 1                     # left wall: target-end cell
    assert cell_of(1.0, -1, W) == 0


def test_decimal_boundaries_w10():
    for k, x in enumerate([0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]):
        assert cell_of(x, +1, 10) == k
    assert [cell_of(x, -1, 10) for x in (0.1, 0.2, 0.3, 0.7, 0.9, 1.0)] == [9, 8, 7, 3, 1, 0]
    assert cell_of(0.05, -1, 10) == 9 and cell_of(0.95, -1, 10) == 0


def test_outside_viewport_clipped():
    assert cell_of(-0.3, +1, 10) == 0 and cell_of(1.7, +1, 10) == 9
    assert cell_of(-0.3, -1, 10) == 9 and cell_of(1.7, -1, 10) == 0


def test_centres_and_mirror():
    W = 10
    for w in range(W):
        c = cell_centre_x(w, +1, W)
        assert c == pytest.approx((w + 0.5) / W)
        assert cell_of(c, +1, W) == w
        assert cell_centre_x(w, -1, W) == cell_centre_x(W - 1 - w, +1, W)
        assert cell_of(cell_centre_x(w, -1, W), -1, W) == w


def test_target_cell_clipping():
    assert target_cell(0, -2, 10) == 0
    assert target_cell(1, -2, 10) == 0
    assert target_cell(5, 2, 10) == 7
    assert target_cell(8, 2, 10) == 9
    assert target_cell(9, 1, 10) == 9
    x, y, w = target_point(9, 2, 0.42, +1, 10)
    assert (w, y) == (9, 0.42) and x == pytest.approx(0.95)
    x, y, w = target_point(9, 2, 0.42, -1, 10)
    assert w == 9 and x == pytest.approx(0.05)


def test_actions_mirror():
    assert absolute_action(2, +1) == 2 and absolute_action(2, -1) == -2
    for d in range(-2, 3):
        for direction in (1, -1):
            assert mirrored_action(absolute_action(d, direction), direction) == d


def test_reward_range_and_sign():
    assert reward(1.0, +1) == 1.0 and reward(0.0, +1) == -1.0 and reward(0.5, +1) == 0.0
    assert reward(0.0, -1) == 1.0 and reward(1.0, -1) == -1.0
    assert reward(0.75, +1) == pytest.approx(0.5) and reward(0.75, -1) == pytest.approx(-0.5)
    for x in [-1.0, -0.01, 0.0, 0.3, 0.99, 1.0, 2.0]:
        for d in (1, -1):
            assert -1.0 <= reward(x, d) <= 1.0
    with pytest.raises(ParameterError, match='direction'):
        reward(0.5, 0)
