"""Reference runner semantics, the study's seeding, warm-start tables."""

import numpy as np
import pytest

from fish_core import AgentParams, ParameterError, QLearner, SchoolParams, load_q
from fish_core import reference as ref
from fish_core.study import ensure_warm_start_q, make_task, q_table_name, run_trial


def test_step_moves_virtual_towards_target_cell_at_y_real():
    sim = ref.ReferenceSim(rng=np.random.default_rng(0))
    assert sim.state() == (5, 5)
    y_real = sim.school.position[1]
    sim.step(4)                      # dw = +2 -> target cell 7, centre 0.75, y = y_real before the step
    assert sim.virtual.target == (pytest.approx(0.75), y_real)
    assert sim.virtual.position[0] == pytest.approx(0.75 + (0.5 - 0.75) * np.exp(-3.0))
    assert sim.n == 1


def test_no_stimulus_leaves_virtual_in_place():
    sim = ref.ReferenceSim(rng=np.random.default_rng(0))
    for _ in range(20):
        sim.step(None)
    assert sim.virtual.position == (0.5, 0.5)


def test_heuristic_beats_no_stimulus_and_learning_helps():
    school = SchoolParams(p_ignore=0.0)
    R_hat = ref.evaluate('heuristic', 1500, school=school, rng=np.random.default_rng(1))
    R_none = ref.evaluate('no_stimulus', 1500, school=school, rng=np.random.default_rng(1))
    assert R_hat > 0.7 and abs(R_none) < 0.5
    R, q = ref.train_and_evaluate(3000, 1000, school=school, rng=np.random.default_rng(2))
    assert R > 0.5


def test_run_policy_refuses_missing_learner():
    with pytest.raises(ParameterError, match='learner'):
        ref.run_policy(ref.ReferenceSim(), 'learned', 5)
    with pytest.raises(ParameterError, match='policy'):
        ref.run_policy(ref.ReferenceSim(), 'greedy', 5)


def test_trial_results_depend_only_on_their_key():
    a = run_trial(make_task('learned', 0.3, 1000, 1, seed=5, M=500))
    b = run_trial(make_task('learned', 0.3, 1000, 1, seed=5, M=500))
    c = run_trial(make_task('learned', 0.3, 1000, 2, seed=5, M=500))
    assert a['R'] == b['R'] and np.array_equal(a['q'], b['q'])
    assert a['R'] != c['R']


def test_ensure_warm_start(tmp_path):
    path = tmp_path / q_table_name(0.6, 2000)
    assert path.name == 'q_p0.6_N2000.npz'
    q, meta = ensure_warm_start_q(path, N=2000, seed=1, M=300)
    assert path.exists() and meta['N'] == 2000 and meta['p'] == 0.6 and meta['seed'] == 1
    q2, meta2 = load_q(path, expected_shape=AgentParams().q_shape)
    assert np.array_equal(q, q2) and meta2 == meta
    mtime = path.stat().st_mtime_ns
    ensure_warm_start_q(path, N=2000, seed=1, M=300)      # present -> not retrained
    assert path.stat().st_mtime_ns == mtime
    QLearner(AgentParams(), q=q2)                          # the agent can use it
    # identical to the study's trial 0 of that cell
    res = run_trial(make_task('learned', 0.6, 2000, 0, seed=1, M=300))
    assert np.array_equal(res['q'], q)
    # the protocol's variant: trained with the target switched every K steps, a different table
    # (the cached one-way table does not match it and is retrained), recorded in the metadata
    qk, metak = ensure_warm_start_q(path, N=2000, seed=1, M=300, switch_every=60)
    assert metak['switch_every'] == 60 and meta['switch_every'] == 0 and not np.array_equal(qk, q)
    res = run_trial(make_task('learned', 0.6, 2000, 0, seed=1, M=300, switch_every=60))
    assert np.array_equal(res['q'], qk)
