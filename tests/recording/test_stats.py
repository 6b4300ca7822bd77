"""fishrig_tools.stats: the paper's statistics and the autocorrelation-aware extras, against closed forms."""

import math
from itertools import combinations

import numpy as np
import pytest
from scipy import stats as sps

from fishrig_tools import stats


def test_welch_equals_scipy_two_sided_unequal_variance():
    rng = np.random.default_rng(3)
    left, right = rng.normal(0.36, 0.1, 137), rng.normal(0.52, 0.2, 211)
    res = stats.welch(left, right)
    ref = sps.ttest_ind(right, left, equal_var=False)
    assert res['p'] == pytest.approx(ref.pvalue, rel=1e-12)
    assert res['t'] == pytest.approx(ref.statistic, rel=1e-12)


def test_welch_undefined_with_fewer_than_two_samples():
    assert math.isnan(stats.welch([0.5], [0.1, 0.2, 0.3])['p'])


def test_bhattacharyya_closed_forms():
    # p = (1/2, 1/2, 0, 0), q = (0, 1/2, 1/2, 0): BC = sqrt(1/4) = 1/2 -> D_B = ln 2
    d, bc = stats.bhattacharyya([5, 5, 0, 0], [0, 3, 3, 0])
    assert bc == pytest.approx(0.5) and d == pytest.approx(math.log(2))
    # identical shape (any scale): D_B = 0
    assert stats.bhattacharyya([1, 2, 3], [10, 20, 30])[0] == pytest.approx(0.0, abs=1e-12)
    # general: p = (0.2, 0.8), q = (0.6, 0.4)
    d, _ = stats.bhattacharyya([2, 8], [6, 4])
    assert d == pytest.approx(-math.log(math.sqrt(0.2 * 0.6) + math.sqrt(0.8 * 0.4)))
    # disjoint -> inf, empty -> NaN
    assert math.isinf(stats.bhattacharyya([1, 0], [0, 1])[0])
    assert math.isnan(stats.bhattacharyya([0, 0], [0, 1])[0])


def test_histogram_bins_and_mean_bin():
    edges = stats.bin_edges(20)
    assert len(edges) == 21 and edges[0] == 0 and edges[-1] == 1
    h = stats.histogram([0.0, 0.01, 0.5, 0.99, 1.0, 1.2, float('nan')], edges)
    assert h.sum() == 6 and h[0] == 2 and h[10] == 1 and h[-1] == 3   # 1.0 and 1.2 in the last bin
    assert stats.mean_bin(0.358, edges) == 7
    assert stats.mean_bin(1.0, edges) == 19
    assert stats.mean_bin(float('nan'), edges) is None


def test_phases_are_contiguous_runs():
    assert stats.phases([1, 1, -1, -1, -1, 1]) == [(0, 2, 1), (2, 5, -1), (5, 6, 1)]


def test_phase_permutation_exact_matches_brute_force():
    rng = np.random.default_rng(0)
    d = np.repeat([1, -1, 1, -1, 1, -1, 1], [5, 4, 6, 5, 3, 7, 4])
    x = rng.uniform(0, 1, len(d)) + 0.1 * d
    res = stats.phase_permutation_test(x, d)
    runs = stats.phases(d)
    obs = x[d == 1].mean() - x[d == -1].mean()
    stat_all = []
    for right in combinations(range(len(runs)), 4):
        lab = np.concatenate([np.full(e - s, 1 if i in right else -1) for i, (s, e, _) in enumerate(runs)])
        stat_all.append(x[lab == 1].mean() - x[lab == -1].mean())
    expect = np.mean(np.abs(stat_all) >= abs(obs) - 1e-12)
    assert res['exact'] and res['n_permutations'] == math.comb(7, 4)
    assert res['n_phases'] == 7 and res['n_phases_left'] == 3 and res['n_phases_right'] == 4
    assert res['statistic'] == pytest.approx(obs)
    assert res['p'] == pytest.approx(expect)


def test_phase_permutation_is_far_less_significant_than_welch_on_autocorrelated_data():
    # a slowly wandering school with no real effect: steps are strongly autocorrelated
    rng = np.random.default_rng(5)
    n = 900
    x = np.empty(n)
    x[0] = 0.5
    for i in range(1, n):
        x[i] = np.clip(x[i - 1] + rng.normal(0, 0.03), 0, 1)   # random walk
    d = np.repeat([1, -1] * 5, 90)
    welch_p = stats.welch(x[d == -1], x[d == 1])['p']
    perm = stats.phase_permutation_test(x, d)
    eff = stats.welch_effective(x, d)
    assert eff['rho1_left'] > 0.5 and eff['n_eff_left'] < 0.3 * 450
    assert perm['p'] > welch_p and eff['p'] > welch_p


def test_effective_n_formula():
    assert stats.effective_n(100, 0.5) == pytest.approx(100 * 0.5 / 1.5)
    assert stats.effective_n(100, -0.3) == 100        # never more than n
    assert stats.effective_n(100, float('nan')) == 100
    assert stats.effective_n(10, 0.999) == 2.0         # at least 2


def test_welch_effective_uses_scipy_from_stats_with_n_eff():
    rng = np.random.default_rng(2)
    d = np.repeat([1, -1, 1, -1], 50)
    x = np.cumsum(rng.normal(0, 0.02, 200)) + 0.5 + 0.05 * d
    res = stats.welch_effective(x, d)
    left, right = x[d == -1], x[d == 1]
    ref = sps.ttest_ind_from_stats(right.mean(), right.std(ddof=1), res['n_eff_right'],
                                   left.mean(), left.std(ddof=1), res['n_eff_left'], equal_var=False)
    assert res['p'] == pytest.approx(ref.pvalue)


def test_moving_average_trailing():
    np.testing.assert_allclose(stats.moving_average([1, 2, 3, 4], 2), [1, 1.5, 2.5, 3.5])


def test_direction_stats_one_direction_only_is_nan_not_error():
    res = stats.direction_stats([0.2, 0.3, 0.4], [1, 1, 1], stats.bin_edges(10))
    assert res['n_left'] == 0 and res['n_right'] == 3
    assert math.isnan(res['difference']) and math.isnan(res['welch_p']) and math.isnan(res['bhattacharyya'])
    assert math.isnan(res['autocorrelation_aware']['phase_permutation']['p'])
