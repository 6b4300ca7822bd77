"""Strict lockstep's state stays bounded however often a participant restarts (issue 23).

bench/bench_peer_restarts.py found fish_sim's Python heap growing with every restart of the recorder
(tracemalloc: fish_sim/core.py's ``on_done``, ~100 entries per restart): a restarted recorder gets
the agent's agent/step history (transient local) and answers every one of those steps again, and
the answers to boundaries already passed stayed in ``StrictLockstep.done`` for good.
"""

import pytest

from fish_core.params import SchoolParams
from fish_core.virtual import LagMotion


def _step(strict, boundary):
    strict.on_motion(LagMotion(boundary, 0.5, 0.5, 0.6, 0.5, 3.0, True))
    strict.on_done('record', boundary)
    ticks = strict.next_ticks()
    assert ticks and ticks[-1][0] == pytest.approx(boundary + 1.0)
    for _ in ticks:                     # as the node does: the school advances tick by tick
        strict.core.tick(strict.tick_motion())


def test_answers_to_passed_boundaries_are_not_kept_when_a_recorder_answers_its_history_again():
    from fish_sim.core import SimCore, StrictLockstep

    core = SimCore(SchoolParams(), 10.0, 0)
    strict = StrictLockstep(core, 1.0, participants=('record',))
    strict.on_motion(LagMotion(0.0, 0.5, 0.5, 0.5, 0.5, 3.0, True))
    strict.on_done('record', 0.0)
    assert strict.next_ticks() == [(1.0, False)]
    boundary = 1.0
    for _restart in range(50):
        for _ in range(10):
            _step(strict, boundary)
            boundary += 1.0
        # a restarted recorder answers the agent's history (up to 100 steps) again: all passed
        for old in range(max(1, int(boundary) - 100), int(boundary)):
            assert strict.on_done('record', float(old)) is None
        assert len(strict.done['record']) <= 100
    _step(strict, boundary)
    assert strict.done['record'] == set()
    assert len(strict.motions) == 0
    # the loop still waits for the recorder's answer to the boundary it holds at
    strict.on_motion(LagMotion(boundary + 1.0, 0.5, 0.5, 0.6, 0.5, 3.0, True))
    assert strict.next_ticks() == []
    assert strict.waiting_for() == [f'lockstep/done from record stamped {boundary + 1.0:g} s']
