"""Q update on a hand-worked example, epsilon schedule, uniform tie-breaking, Q files."""

import numpy as np
import pytest
from scipy import stats

from fish_core import AgentParams, ParameterError, QLearner, QTableError, load_q, policies, save_q
from fish_core.reference import UniformStream


def test_q_update_hand_worked():
    L = QLearner(AgentParams(gamma=0.9, alpha=0.1), np.random.default_rng(0))
    L.q[(2, 3, 4)] = 0.5
    L.q[(4, 5)] = [0.1, 0.7, -0.2, 0.0, 0.3]    # max 0.7
    new = L.update((2, 3), 4, 0.4, (4, 5))
    # 0.5 + 0.1 * (0.4 + 0.9*0.7 - 0.5) = 0.5 + 0.1*0.53 = 0.553
    assert new == pytest.approx(0.553) and L.q[2, 3, 4] == pytest.approx(0.553)
    # self-transition uses the updated-before value of the same row
    L2 = QLearner(AgentParams(gamma=0.5, alpha=1.0), np.random.default_rng(0))
    L2.update((0, 0), 0, 1.0, (0, 0))          # 0 + 1*(1 + 0.5*0 - 0) = 1
    assert L2.q[0, 0, 0] == 1.0


def test_epsilon_schedule_ends():
    N = 1000
    assert QLearner.epsilon(0, N) == 1.0
    assert QLearner.epsilon(N - 1, N) == 0.0
    assert QLearner.epsilon((N - 1) // 2, N) == pytest.approx(1 - 499 / 999)
    assert QLearner.epsilon(0, 1) == 0.0 and QLearner.epsilon(5, 3) == 0.0


def test_epsilon_greedy_extremes():
    L = QLearner(AgentParams(), np.random.default_rng(1))
    L.q[0, 0] = [0, 0, 0, 1.0, 0]
    assert all(L.select((0, 0), 0.0) == 3 for _ in range(100))
    counts = np.bincount([L.select((0, 0), 1.0) for _ in range(5000)], minlength=5)
    assert counts.min() > 800    # uniform over 5 actions when eps = 1


def test_tie_breaking_uniform_chi_square():
    L = QLearner(AgentParams(), np.random.default_rng(12345))
    L.q[1, 1] = [0.2, 0.5, 0.5, 0.1, 0.5]       # ties at 1, 2, 4
    picks = np.array([L.greedy((1, 1)) for _ in range(6000)])
    assert set(np.unique(picks)) == {1, 2, 4}
    counts = np.array([(picks == a).sum() for a in (1, 2, 4)])
    chi2, pval = stats.chisquare(counts)
    assert pval > 0.01, (counts, pval)
    # all-zero row: uniform over every action
    picks = np.array([L.greedy((3, 3)) for _ in range(5000)])
    assert stats.chisquare(np.bincount(picks, minlength=5)).pvalue > 0.01


def test_unique_max_draws_nothing():
    stream = UniformStream([])
    L = QLearner(AgentParams(), stream)
    L.q[0, 0] = [0, 1, 0, 0, 0]
    assert L.greedy((0, 0)) == 1 and stream.pos == 0


def test_heuristic_and_fixed_policies():
    p = AgentParams()
    assert policies.heuristic_action(0, 0, p) == 2         # wants +3, clipped to +2
    assert policies.heuristic_action(4, 6, p) == 1
    assert policies.heuristic_action(2, 9, p) == -2
    assert policies.heuristic_action(5, 8, p) == 0
    assert policies.stay_at_edge_action(p) == 2
    assert policies.choose_action_index('no_stimulus', (0, 0), p) is None
    with pytest.raises(ParameterError, match='policy'):
        policies.check_policy('greedy')


def test_save_load_roundtrip_and_errors(tmp_path):
    q = np.random.default_rng(0).normal(size=(10, 10, 5))
    path = save_q(tmp_path / 'sub' / 'q.npz', q, {'p': 0.6, 'N': 10**6, 'seed': np.int64(3)})
    q2, meta = load_q(path, expected_shape=(10, 10, 5))
    assert np.array_equal(q, q2) and meta == {'p': 0.6, 'N': 1000000, 'seed': 3}
    assert [f.name for f in path.parent.iterdir()] == ['q.npz']      # no temp file left
    with pytest.raises(QTableError, match='q_missing.npz'):
        load_q(tmp_path / 'q_missing.npz')
    with pytest.raises(QTableError, match=r'q\.npz.*shape'):
        load_q(path, expected_shape=(10, 10, 2, 5))
    bad = tmp_path / 'corrupt.npz'
    bad.write_bytes(b'not a zip file')
    with pytest.raises(QTableError, match='corrupt.npz'):
        load_q(bad)
    with pytest.raises(ParameterError, match='shape'):
        QLearner(AgentParams(), q=np.zeros((3, 3)))
