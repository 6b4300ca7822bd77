"""fish_sim logic without ROS: seeded stepping, virtual timeout, wall-clock pacing."""

import pytest
from fish_sim.core import SimCore, TickPacer, VirtualInput
from q_agent.model.params import ParameterError, SchoolParams


def run(seed, n=300, virtual=None, params=SchoolParams()):
    core = SimCore(params, rate=10.0, seed=seed)
    out = []
    for _ in range(n):
        t = core.tick(virtual)
        out.append((t, core.position))
    return out


def test_seeded_reproducible_in_viewport_and_on_the_tick_grid():
    a, b, c = run(3), run(3), run(4)
    assert a == b and a != c
    assert [t for t, _ in a[:3]] == [1 / 10, 2 / 10, 3 / 10]          # tick k at exactly k / rate
    assert all(0.0 <= x <= 1.0 and 0.0 <= y <= 1.0 for _, (x, y) in a)
    assert len({p for _, p in a}) > 250                   # it moves


def test_reacting_school_follows_the_virtual_group():
    params = SchoolParams(p_ignore=0.0, theta=2.0)
    end = run(1, 200, virtual=(0.9, 0.1), params=params)[-1][1]
    assert end == pytest.approx((0.9, 0.1), abs=0.01)


def test_virtual_input_times_out():
    v = VirtualInput(0.5)
    assert v.get(0.0) is None
    v.update(0.2, 0.3, 10.0)
    assert v.get(10.5) == (0.2, 0.3) and v.get(10.51) is None
    v.update(float('nan'), 0.3, 11.0)                     # bad input ignored, not crash
    assert v.get(11.0) is None
    with pytest.raises(ParameterError, match='virtual_timeout'):
        VirtualInput(-1.0)


def test_pacer_runs_at_speedup_catches_up_small_delays_and_drops_big_ones():
    p = TickPacer(rate=10.0, speedup=50.0, start=0.0, max_burst=3)     # 500 ticks per wall second
    assert p.due(0.001) == 0
    assert p.due(0.0021) == 1
    assert p.due(0.0061) == 2                             # 3 due in total by t = 6 ms
    assert p.due(0.0121) == 3 and p.behind == 0           # 6 due: a burst of 3 catches up
    assert p.due(10.0) == 3 and p.behind > 4900           # a stall: the debt is dropped, not flooded
    assert p.due(10.002) == 1 and p.due(10.0021) == 0


def test_bad_core_parameters_name_the_parameter():
    with pytest.raises(ParameterError, match='rate'):
        SimCore(SchoolParams(), rate=0.0)
    with pytest.raises(ParameterError, match='seed'):
        SimCore(SchoolParams(), seed=-3)
    with pytest.raises(ParameterError, match='p_ignore'):
        SchoolParams(p_ignore=2.0)
