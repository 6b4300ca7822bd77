"""Exact lags against the closed form, and the school's segment handling."""

import math

import numpy as np
import pytest

from fish_core import SchoolModel, SchoolParams, VirtualFish, VirtualParams, lag_step
from fish_core.reference import UniformStream


def test_lag_closed_form_and_composition():
    x0, T, k = 0.2, 0.9, 3.0
    for t in [0.0, 0.1, 1.0, 2.5]:
        assert lag_step(x0, T, k, t) == pytest.approx(T + (x0 - T) * math.exp(-k * t), abs=0)
    # semigroup: two pieces == one step (up to rounding)
    assert lag_step(lag_step(x0, T, k, 0.37), T, k, 0.63) == pytest.approx(lag_step(x0, T, k, 1.0), rel=1e-14)
    # and it solves dx/dt = k (T - x): compare with a fine numerical integration
    x, dt = x0, 1e-5
    for _ in range(100000):
        x += dt * k * (T - x)
    assert x == pytest.approx(lag_step(x0, T, k, 1.0), abs=1e-5)
    arr = lag_step(np.array([0.0, 1.0]), np.array([1.0, 0.0]), 1.0, 1.0)
    assert arr == pytest.approx([1 - math.exp(-1), math.exp(-1)])


def test_virtual_fish_position_at():
    v = VirtualFish(VirtualParams(3.0), (0.1, 0.5))
    v.set_target((0.9, 0.2))
    mid = v.position_at(0.25)
    assert mid[0] == pytest.approx(0.9 + (0.1 - 0.9) * math.exp(-0.75))
    assert mid[1] == pytest.approx(0.2 + (0.5 - 0.2) * math.exp(-0.75))
    v.advance(1.0)
    assert v.position[0] == pytest.approx(0.9 - 0.8 * math.exp(-3.0))


def test_segment_boundary_inside_step_uses_virtual_position_at_that_instant():
    # stream: first segment (t=0): duration u=1-0.4/3 -> 0.4 s; virtual far away (no test) -> random
    # target (u=0.5, u=0.5 -> zero displacement). Second boundary at t=0.4: duration u=0 -> 3 s;
    # the virtual group is close AT t=0.4 (not at t=0) -> reaction draw u=0.0 < 1-p -> react.
    p = SchoolParams(p_ignore=0.0, theta=0.3)
    stream = UniformStream([1.0 - 0.4 / 3.0, 0.5, 0.5, 0.0, 0.0])
    school = SchoolModel(p, stream, x0=(0.5, 0.5))
    seen = []

    def virtual(t):               # far at t=0 (distance 0.5), close from t>=0.3
        seen.append(t)
        return (0.6, 0.5) if t >= 0.3 else (1.0, 0.5)

    school.advance(1.0, virtual)
    assert seen[0] == 0.0 and seen[1] == pytest.approx(0.4)
    assert school.reacting and school.target == (0.6, 0.5)
    assert school.boundaries == 2
    # position: 0.4 s towards (0.5, 0.5) (no motion), then 0.6 s towards 0.6
    assert school.position[0] == pytest.approx(0.6 + (0.5 - 0.6) * math.exp(-0.6))
    assert school.segment_remaining == pytest.approx(3.0 - 0.6)
    assert stream.pos == 5


def test_piecewise_advance_equals_single_advance():
    p = SchoolParams()
    a = SchoolModel(p, np.random.default_rng(3))
    b = SchoolModel(p, np.random.default_rng(3))
    for _ in range(50):
        a.advance(1.0, (0.4, 0.5))
        for _ in range(4):
            b.advance(0.25, (0.4, 0.5))
    assert a.position == pytest.approx(b.position, abs=1e-12)
    assert a.boundaries == b.boundaries


def test_no_stimulus_never_reacts_and_walls_hold():
    p = SchoolParams(p_ignore=0.0, dx_max=0.2, dy_max=0.2, dt_max=3.0)
    s = SchoolModel(p, np.random.default_rng(0), x0=(0.02, 0.98))
    for _ in range(3000):
        s.advance(1.0, None)
        assert not s.reacting
        assert 0.0 <= s.position[0] <= 1.0 and 0.0 <= s.position[1] <= 1.0
        assert 0.0 <= s.target[0] <= 1.0 and 0.0 <= s.target[1] <= 1.0


def test_segment_durations_uniform_in_open_closed_interval():
    p = SchoolParams(dt_max=3.0)
    s = SchoolModel(p, np.random.default_rng(1))
    durations = []
    for _ in range(20000):
        s._new_segment(None)
        durations.append(s.segment_remaining)
    d = np.array(durations)
    assert d.min() > 0.0 and d.max() <= 3.0
    assert d.mean() == pytest.approx(1.5, abs=0.03)
    # with a boundary every 1.5 s on average, ~0.67 boundaries per 1 s step
    s2 = SchoolModel(p, np.random.default_rng(2))
    for _ in range(20000):
        s2.advance(1.0, None)
    assert s2.boundaries / 20000 == pytest.approx(2 / 3, abs=0.02)


def test_reaction_probability_matches_p():
    for pi in (0.0, 0.3, 0.9):
        s = SchoolModel(SchoolParams(p_ignore=pi), np.random.default_rng(5))
        reacts = 0
        for _ in range(5000):
            s.position = (0.5, 0.5)
            s._new_segment((0.6, 0.5))
            reacts += s.reacting
        assert reacts / 5000 == pytest.approx(1 - pi, abs=0.03)
