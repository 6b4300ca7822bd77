"""fish_sim logic without ROS: seeded stepping, virtual timeout, wall-clock pacing."""

import pytest

from fish_core.params import ParameterError, SchoolParams
from fish_sim.core import SimCore, StepGate, TickPacer, VirtualInput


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


def test_pacer_hold_resumes_without_counting_the_wait_as_lag():
    pacer = TickPacer(10.0, 10.0, start=0.0)           # 100 ticks per wall second
    assert [pacer.due(w) for w in (0.01, 0.02, 0.03)] == [1, 1, 1]
    pacer.hold(2.0)                                     # sim time held for ~2 s wall (lockstep)
    assert pacer.due(2.0) == 0 and pacer.due(2.0101) == 1 and pacer.due(2.0201) == 1
    assert pacer.behind == 0
    fresh = TickPacer(10.0, 10.0, start=0.0)            # without hold the wait is lag, and dropped
    fresh.due(0.03)
    assert fresh.due(2.0) == 2 and fresh.behind > 150


def test_step_gate_holds_each_boundary_until_its_step():
    gate = StepGate(step_period=1.0, timeout=0.5)
    gate.frame_published(0.9)                           # boundary 0's frame came at startup
    gate.step_seen(0.9)
    assert not gate.blocked(0.0, 0.9)
    gate.frame_published(1.0)                           # first frame at/after boundary 1
    assert gate.blocked(10.0, 1.0) and gate.blocked(10.2, 1.0)   # no step for it yet: hold the clock
    gate.step_seen(0.9)                                 # an older step does not release it
    assert gate.blocked(10.3, 1.0)
    gate.step_seen(1.0)
    assert not gate.blocked(10.35, 1.0) and gate.waited == pytest.approx(0.35)
    gate.frame_published(1.1)                           # same boundary: nothing to wait for
    assert not gate.blocked(10.4, 1.1)
    gate.frame_published(2.05)                          # a step stamped on a later frame counts too
    assert gate.blocked(11.0, 2.05)
    gate.step_seen(2.1)
    assert not gate.blocked(11.01, 2.05) and gate.timeouts == 0


def test_step_gate_slack_lets_the_clock_run_a_little_past_the_boundary():
    gate = StepGate(step_period=1.0, timeout=0.5, slack=0.2)
    gate.frame_published(3.0)
    assert not gate.blocked(0.0, 3.0) and not gate.blocked(0.0, 3.1)    # the step may be on its way
    gate.frame_published(3.2)
    assert gate.blocked(0.01, 3.2)                      # 0.2 s past without the step: hold
    gate.step_seen(3.0)
    assert not gate.blocked(0.02, 3.2) and gate.waited == pytest.approx(0.01)
    with pytest.raises(ParameterError, match='lockstep_slack'):
        StepGate(step_period=1.0, slack=1.5)


def test_step_gate_times_out_then_stops_waiting_for_an_absent_agent():
    gate = StepGate(step_period=1.0, timeout=0.5, give_up=3)
    for k in range(1, 4):
        gate.frame_published(float(k))
        assert gate.blocked(10.0 * k, k) and gate.blocked(10.0 * k + 0.4, k)
        assert not gate.blocked(10.0 * k + 0.6, k)     # timed out: the clock goes on
    assert gate.timeouts == 3 and not gate.active
    gate.frame_published(4.0)
    assert not gate.blocked(50.0, 4.0)                  # no agent: no waiting at all
    gate.step_seen(4.0)                                 # the agent is back
    assert gate.active
    gate.frame_published(5.0)
    assert gate.blocked(60.0, 5.0)


def test_bad_core_parameters_name_the_parameter():
    with pytest.raises(ParameterError, match='rate'):
        SimCore(SchoolParams(), rate=0.0)
    with pytest.raises(ParameterError, match='seed'):
        SimCore(SchoolParams(), seed=-3)
    with pytest.raises(ParameterError, match='p_ignore'):
        SchoolParams(p_ignore=2.0)
