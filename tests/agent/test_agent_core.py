"""Logic tests of q_agent.agent_core (no ROS)."""

import math
import os

import numpy as np
import pytest

from fish_core import cells
from fish_core.learner import QTableError, load_q
from fish_core.params import ParameterError
from q_agent.agent_core import AgentConfig, AgentCore, resume_count, write_checkpoint


def make(**kw):
    seed = kw.pop('seed', 0)
    q = kw.pop('q', None)
    return AgentCore(AgentConfig(**kw), np.random.default_rng(seed), q)


def feed(core, t, x=0.3, y=0.4, xv=None, frame=0.1):
    """Camera frames every `frame` s up to t (exclusive); virtual centroid alongside. Returns steps."""
    steps = []
    n0 = getattr(core, '_test_t', 0.0)
    n = int(round(n0 / frame))
    while n * frame < t - 1e-9:
        tt = n * frame
        if xv is not None:
            core.on_virtual(xv, y, tt)
        rec, _ = core.on_centroid(x, y, tt, tt)
        if rec is not None:
            steps.append(rec)
        n += 1
    core._test_t = n * frame
    return steps


# -- step boundary rule ---------------------------------------------------------------------------
def test_one_step_per_period_on_first_frame_at_or_after_boundary():
    core = make(mode='stay_at_edge')
    steps = feed(core, 5.0, xv=0.5)
    assert [s.boundary for s in steps] == [0, 1, 2, 3, 4]
    assert [round(s.stamp, 6) for s in steps] == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert [s.step for s in steps] == [0, 1, 2, 3, 4]


def test_frames_off_grid_take_first_after_boundary():
    core = make(mode='stay_at_edge')
    taken, missed = [], []
    for t in [0.95, 1.03, 1.13, 1.99, 2.04, 2.2, 3.6, 4.0]:
        rec, m = core.on_centroid(0.5, 0.5, t, t)
        missed += [x.boundary for x in m]
        if rec:
            taken.append(t)
    # 0.95 is 0.95 s after boundary 0 (> stale_timeout): not a step, and not a 'missed' one either
    # (the agent had not started); 3.6 is too late for boundary 3
    assert taken == [1.03, 2.04, 4.0] and missed == [3]


def test_late_first_frame_misses_boundary_and_next_step_does_not_learn():
    core = make(mode='train', stale_timeout=0.5)
    feed(core, 3.0, xv=0.5)                      # steps at 0, 1, 2
    rec, missed = core.on_centroid(0.5, 0.5, 3.7, 3.7)   # 0.7 s after boundary 3 > stale
    assert rec is None and [m.boundary for m in missed] == [3]
    core.on_virtual(0.5, 0.5, 4.0)
    rec, missed = core.on_centroid(0.5, 0.5, 4.0, 4.0)
    assert rec is not None and rec.boundary == 4 and rec.after_gap and not rec.learned
    core.on_virtual(0.5, 0.5, 5.0)
    rec, _ = core.on_centroid(0.5, 0.5, 5.0, 5.0)
    assert rec.learned


def test_delayed_message_is_ignored():
    core = make(mode='stay_at_edge', stale_timeout=0.5)
    rec, _ = core.on_centroid(0.5, 0.5, 1.0, 1.9)   # stamp 1.0 arrives at 1.9
    assert rec is None
    rec, _ = core.on_centroid(0.5, 0.5, 2.0, 2.0)
    assert rec is not None


def test_tick_reports_missed_boundaries_and_recovery():
    core = make(mode='train')
    feed(core, 2.0, xv=0.5)                      # steps 0, 1
    assert core.tick(2.4) == []                  # boundary 2 window still open
    m = core.tick(4.6)
    assert [x.boundary for x in m] == [2, 3, 4]
    assert core.tick(4.7) == []                  # reported once
    core._test_t = 7.0
    steps = feed(core, 9.0, xv=0.5)
    assert [s.boundary for s in steps] == [7, 8]
    assert steps[0].after_gap and not steps[0].learned and steps[1].learned


def test_clock_jumping_back_restarts_step_timing():
    core = make(mode='train')
    feed(core, 50.0, xv=0.5)
    core._test_t = 0.0                      # a restarted sim: time starts again at 0
    steps = feed(core, 3.0, xv=0.5)
    assert [s.boundary for s in steps] == [0, 1, 2]
    assert steps[0].after_gap and not steps[0].learned and steps[1].learned
    assert core.clock_resets == 1


def test_nan_centroid_is_ignored():
    core = make(mode='stay_at_edge')
    rec, missed = core.on_centroid(float('nan'), 0.5, 0.0, 0.0)
    assert rec is None and missed == []


# -- modes ----------------------------------------------------------------------------------------
@pytest.mark.parametrize('direction', [1, -1])
def test_stay_at_edge_always_plus_dw_max(direction):
    core = make(mode='stay_at_edge', direction=direction)
    steps = feed(core, 4.0, xv=0.45)
    assert all(s.action == 2 and s.action_absolute == 2 * direction for s in steps)
    s = steps[0]
    w_v = cells.cell_of(0.45, direction, 10)
    assert s.w_virtual == w_v and s.w_target == min(w_v + 2, 9)
    assert s.x_target == pytest.approx(cells.cell_centre_x(s.w_target, direction, 10))
    assert s.y_target == pytest.approx(0.4)


def test_heuristic_action():
    core = make(mode='heuristic')
    # x_real=0.3 -> w_real 3; virtual 0.75 -> w 7: w_real+3-w_v = -1
    s = feed(core, 1.0, x=0.3, xv=0.75)[0]
    assert (s.w_real, s.w_virtual, s.action) == (3, 7, -1)
    core2 = make(mode='heuristic')
    s = feed(core2, 1.0, x=0.3, xv=0.05)[0]
    assert s.action == 2


def test_no_stimulus_publishes_no_action_but_reward():
    core = make(mode='no_stimulus', direction=-1)
    steps = feed(core, 3.0, x=0.2, xv=0.5)
    for s in steps:
        assert not s.publish_action and s.w_virtual == -1 and s.w_target == -1
        assert math.isnan(s.x_target) and math.isnan(s.y_target) and math.isnan(s.x_virtual)
        assert s.reward == pytest.approx(2 * (0.5 - 0.2)) and s.epsilon == 0 and not s.learned


def test_learned_is_greedy_on_q():
    q = np.zeros((10, 10, 5))
    q[:, :, 0] = 1.0                                  # always -2 best
    core = make(mode='learned', q=q, direction=-1)
    steps = feed(core, 5.0, xv=0.5)
    assert all(s.action == -2 and s.action_absolute == 2 and s.epsilon == 0 for s in steps)
    assert all(s.q_max == 1.0 for s in steps)
    assert not any(s.learned for s in steps)
    assert np.array_equal(core.learner.q, q)


def test_random_covers_all_actions():
    core = make(mode='random')
    steps = feed(core, 200.0, xv=0.5)
    assert set(s.action for s in steps) == {-2, -1, 0, 1, 2}


def test_train_epsilon_schedule_and_updates():
    core = make(mode='train', train_steps=11)
    steps = feed(core, 13.0, x=0.8, xv=0.5)
    assert [round(s.epsilon, 6) for s in steps[:11]] == [round(1 - n / 10, 6) for n in range(11)]
    assert steps[11].epsilon == 0.0
    assert not steps[0].learned and all(s.learned for s in steps[1:])
    assert core.updates == 12 and core.learner.q.any()


def test_q_update_matches_paper_rule():
    core = make(mode='train', train_steps=100, seed=3)
    s0 = feed(core, 1.0, x=0.25, xv=0.55)[0]
    s1 = feed(core, 2.0, x=0.35, xv=0.55)[0]
    a0 = s0.action + 2
    expected = 0.1 * (s1.reward + 0.9 * 0.0 - 0.0)
    assert core.learner.q[s0.w_real, s0.w_virtual, a0] == pytest.approx(expected)
    assert s1.learned


# -- runtime switching ----------------------------------------------------------------------------
def test_mode_and_direction_requests_take_effect_next_step():
    core = make(mode='stay_at_edge', direction=1)
    feed(core, 2.0, xv=0.5)
    core.request_mode('no_stimulus')
    core.request_direction(-1)
    s = feed(core, 3.0, xv=0.5)[0]
    assert s.mode == 'no_stimulus' and s.direction == -1 and s.episode_step == 0 and s.direction_switched
    s = feed(core, 4.0, xv=0.5)[0]
    assert s.episode_step == 1
    with pytest.raises(ParameterError, match='mode'):
        core.request_mode('bogus')
    with pytest.raises(ParameterError, match='direction'):
        core.request_direction(0)


def test_switch_every_k_and_no_learning_across_switch():
    core = make(mode='train', switch_every=3, direction=1)
    steps = feed(core, 10.0, xv=0.5)
    assert [s.direction for s in steps] == [1, 1, 1, -1, -1, -1, 1, 1, 1, -1]
    assert [s.learned for s in steps] == [False, True, True, False, True, True, False, True, True, False]
    assert [s.direction_switched for s in steps][3] and [s.direction_switched for s in steps][6]


def test_mode_change_restarts_switch_block():
    core = make(mode='stay_at_edge', switch_every=4, direction=1)
    feed(core, 3.0, xv=0.5)
    core.request_mode('learned')
    steps = feed(core, 8.0, xv=0.5)
    assert [s.direction for s in steps] == [1, 1, 1, 1, -1]


def test_same_mode_request_starts_new_phase():
    core = make(mode='no_stimulus', switch_every=3)
    feed(core, 2.0)
    core.request_mode('no_stimulus')
    steps = feed(core, 6.0)
    assert [s.episode_step for s in steps] == [0, 1, 2, 3]
    assert [s.direction for s in steps] == [1, 1, 1, -1]


def test_no_learning_from_non_train_step():
    core = make(mode='stay_at_edge')
    feed(core, 3.0, xv=0.5)
    core.request_mode('train')
    steps = feed(core, 5.0, xv=0.5)
    assert [s.learned for s in steps] == [False, True]


# -- state source ---------------------------------------------------------------------------------
def test_measured_vs_commanded_state():
    # virtual measured at 0.05 (cell 0) but commanded target from the previous step is different
    for source, expect_second in (('measured', 0), ('commanded', 2)):
        core = make(mode='stay_at_edge', virtual_state_source=source)
        s0 = feed(core, 1.0, xv=0.05)[0]
        assert s0.w_virtual == 0 and s0.w_target == 2
        s1 = feed(core, 2.0, xv=0.05)[0]
        assert s1.w_virtual == expect_second
        assert s1.state_valid


def test_commanded_state_is_recomputed_in_new_frame_after_switch():
    core = make(mode='stay_at_edge', virtual_state_source='commanded', switch_every=1)
    s0 = feed(core, 1.0, xv=0.05)[0]           # right: target cell 2 -> x 0.25
    s1 = feed(core, 2.0, xv=0.05)[0]           # left: x 0.25 -> mirrored cell 7
    assert s0.x_target == pytest.approx(0.25) and s1.direction == -1 and s1.w_virtual == 7


def test_measured_state_missing_falls_back_and_is_invalid():
    core = make(mode='train', virtual_timeout=1.0)
    s0 = feed(core, 1.0)[0]                    # no virtual centroid at all
    assert s0.w_virtual == cells.cell_of(0.5, 1, 10) and not s0.state_valid and math.isnan(s0.x_virtual)
    s1 = feed(core, 2.0)[0]                    # falls back to the commanded target, still invalid
    assert s1.w_virtual == s0.w_target and not s1.learned
    feed(core, 3.0, xv=0.5)
    s3 = feed(core, 4.0, xv=0.5)[0]
    assert s3.learned


def test_stale_virtual_measurement_not_used():
    core = make(mode='stay_at_edge', virtual_timeout=0.5)
    core.on_virtual(0.95, 0.5, 0.0)
    rec, _ = core.on_centroid(0.3, 0.5, 2.0, 2.0)
    assert not rec.state_valid and math.isnan(rec.x_virtual)


# -- config ---------------------------------------------------------------------------------------
@pytest.mark.parametrize('kw,name', [
    ({'mode': 'x'}, 'mode'), ({'direction': 0}, 'direction'), ({'train_steps': 0}, 'train_steps'),
    ({'switch_every': -1}, 'switch_every'), ({'stale_timeout': 1.0}, 'stale_timeout'),
    ({'virtual_state_source': 'guess'}, 'virtual_state_source'), ({'gamma': 2.0}, 'gamma'),
    ({'num_cells': 1}, 'num_cells'), ({'step_period': 0.0}, 'step_period')])
def test_bad_config_names_parameter(kw, name):
    with pytest.raises(ParameterError, match=name):
        AgentConfig(**kw)


# -- checkpoints ----------------------------------------------------------------------------------
def test_checkpoint_roundtrip_and_resume(tmp_path):
    core = make(mode='train', train_steps=50)
    feed(core, 20.0, xv=0.5)
    path = tmp_path / 'ck.npz'
    write_checkpoint(path, core.learner.q, core.metadata())
    q, meta = load_q(path, (10, 10, 5))
    assert np.array_equal(q, core.learner.q)
    assert resume_count(meta, 50) == 20 and resume_count(meta, 1800) == 0
    assert resume_count({'N': 1000000}, 50) == 0       # offline trainer table: fresh schedule
    assert [p.name for p in tmp_path.iterdir()] == ['ck.npz']   # no temp files left


def test_corrupt_table_never_replaces_good_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / 'ck.npz'
    good = np.full((10, 10, 5), 0.5)
    write_checkpoint(path, good, {'source': 'q_agent'})
    before = path.read_bytes()
    bad = good.copy()
    bad[1, 2, 3] = np.nan
    with pytest.raises(QTableError, match='non-finite'):
        write_checkpoint(path, bad, {})
    assert path.read_bytes() == before
    # a writer that produces garbage: read-back validation refuses it, old file kept
    def broken_savez(f, **arrays):
        f.write(b'PK\x03\x04 not a zip')
    monkeypatch.setattr(np, 'savez', broken_savez)
    with pytest.raises(QTableError, match='read-back'):
        write_checkpoint(path, good * 2, {})
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ['ck.npz']


def test_interrupted_write_leaves_old_file(tmp_path, monkeypatch):
    path = tmp_path / 'ck.npz'
    write_checkpoint(path, np.ones((10, 10, 5)), {})
    before = path.read_bytes()
    def dying_savez(f, **arrays):          # Ctrl-C in the middle of writing the new table
        f.write(b'PK')
        raise KeyboardInterrupt
    monkeypatch.setattr(np, 'savez', dying_savez)
    with pytest.raises(KeyboardInterrupt):
        write_checkpoint(path, np.zeros((10, 10, 5)), {})
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ['ck.npz']
