"""Statistics of paper section 5.2 and the autocorrelation-aware extras (pure numpy/scipy, no I/O).

Conventions: direction +1 = target right (x = 1), -1 = target left (x = 0); difference = right - left.
Functions return plain floats (NaN where undefined, inf for a Bhattacharyya distance of disjoint
histograms) and ints; JSON encoding of those is the caller's business (see analyze.jsonable).
"""

from __future__ import annotations

import math
import warnings
from itertools import combinations

import numpy as np
from scipy import stats as sps


def bin_edges(bins: int = 20, lo: float = 0.0, hi: float = 1.0) -> np.ndarray:
    if int(bins) < 1:
        raise ValueError('bins must be >= 1')
    return np.linspace(lo, hi, int(bins) + 1)


def histogram(x, edges) -> np.ndarray:
    """Counts per bin; values outside the range are put in the end bins (x_real is clipped to [0, 1])."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return np.histogram(np.clip(x, edges[0], edges[-1]), bins=edges)[0]


def mean_bin(mean: float, edges) -> int | None:
    """Index of the bin holding `mean` (the orange bin of paper Figs. 9-11), None if undefined."""
    if not np.isfinite(mean):
        return None
    return int(min(max(np.searchsorted(edges, mean, side='right') - 1, 0), len(edges) - 2))


def bhattacharyya(counts_p, counts_q) -> tuple[float, float]:
    """(distance D_B = -ln BC, coefficient BC = sum_i sqrt(p_i q_i)) of two normalised histograms.

    inf distance when the histograms do not overlap (BC = 0); NaN when either is empty.
    """
    p = np.asarray(counts_p, dtype=float)
    q = np.asarray(counts_q, dtype=float)
    if p.sum() <= 0 or q.sum() <= 0:
        return math.nan, math.nan
    bc = float(np.sum(np.sqrt((p / p.sum()) * (q / q.sum()))))
    bc = min(bc, 1.0)
    return (math.inf if bc <= 0 else float(-math.log(bc))), bc


def welch(left, right) -> dict:
    """Two-sided Welch t-test of right vs left (scipy.stats.ttest_ind(equal_var=False))."""
    left = np.asarray(left, dtype=float)
    right = np.asarray(right, dtype=float)
    out = {'t': math.nan, 'p': math.nan, 'df': math.nan}
    if len(left) < 2 or len(right) < 2:
        return out
    if np.ptp(left) == 0 and np.ptp(right) == 0:    # no variance at all: t is +/-inf or undefined
        diff = float(right.mean() - left.mean())
        if diff:
            out['t'], out['p'] = math.copysign(math.inf, diff), 0.0
        return out
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)   # near-constant samples: scipy still answers
        res = sps.ttest_ind(right, left, equal_var=False)
    out['t'], out['p'] = float(res.statistic), float(res.pvalue)
    df = getattr(res, 'df', None)
    out['df'] = float(df) if df is not None else math.nan
    return out


def phases(direction) -> list[tuple[int, int, int]]:
    """Contiguous runs of one direction in step order: [(start index, stop index, direction)]."""
    d = np.asarray(direction)
    out = []
    start = 0
    for i in range(1, len(d) + 1):
        if i == len(d) or d[i] != d[start]:
            out.append((start, i, int(d[start])))
            start = i
    return out


def effective_n(n: int, rho1: float) -> float:
    """n_eff = n (1 - rho1) / (1 + rho1), rho1 clipped to [0, 0.999] (never more than n), at least 2."""
    if n < 2:
        return float(n)
    r = 0.0 if not np.isfinite(rho1) else min(max(rho1, 0.0), 0.999)
    return float(max(2.0, n * (1 - r) / (1 + r)))


def welch_effective(x, direction) -> dict:
    """Welch's test with each group's n replaced by its effective sample size (lag-1 autocorrelation).

    rho1 is estimated per direction from consecutive steps inside each target phase; variances are
    the ordinary sample variances; df by Welch-Satterthwaite with the effective sizes.
    """
    x = np.asarray(x, dtype=float)
    d = np.asarray(direction)
    out = {'rho1_left': math.nan, 'rho1_right': math.nan, 'n_eff_left': math.nan,
           'n_eff_right': math.nan, 't': math.nan, 'df': math.nan, 'p': math.nan}
    groups = {}
    for name, value in (('left', -1), ('right', 1)):
        sel = d == value
        xg = x[sel]
        if len(xg) < 2:
            return out
        # pairs within phases of this direction only
        runs = [(s, e) for s, e, v in phases(d) if v == value]
        centred = [x[s:e] - xg.mean() for s, e in runs]
        num = sum(float(np.sum(c[:-1] * c[1:])) for c in centred if len(c) > 1)
        den = float(np.sum((xg - xg.mean()) ** 2))
        pairs = sum(len(c) - 1 for c in centred)
        rho = num / den if den > 0 and pairs >= 3 else math.nan
        n_eff = effective_n(len(xg), rho)
        out[f'rho1_{name}'], out[f'n_eff_{name}'] = rho, n_eff
        groups[name] = (float(xg.mean()), float(xg.std(ddof=1)), n_eff)
    (ml, sl, nl), (mr, sr, nr) = groups['left'], groups['right']
    if sl == 0 and sr == 0:
        return out
    res = sps.ttest_ind_from_stats(mr, sr, nr, ml, sl, nl, equal_var=False)
    a, b = sr ** 2 / nr, sl ** 2 / nl
    out['t'], out['p'] = float(res.statistic), float(res.pvalue)
    out['df'] = float((a + b) ** 2 / (a ** 2 / (nr - 1) + b ** 2 / (nl - 1)))
    return out


def phase_permutation_test(x, direction, n_permutations: int = 10000, seed: int = 0,
                           max_exact: int = 20000) -> dict:
    """Permutation test over whole target phases (contiguous runs of one direction).

    The direction labels of the phases are shuffled (the number of left and right phases kept), the
    samples of a phase staying together; statistic = mean(x | right) - mean(x | left) over samples.
    Two-sided p = share of labelings with |statistic| >= |observed|. Exact enumeration when the number
    of distinct labelings <= max_exact (p includes the observed labeling), else Monte Carlo with
    (count + 1) / (n_permutations + 1). min_p is the smallest p the design can give.
    """
    x = np.asarray(x, dtype=float)
    d = np.asarray(direction)
    runs = [(s, e, v) for s, e, v in phases(d) if v in (-1, 1)]
    n_right = sum(1 for r in runs if r[2] == 1)
    n_left = sum(1 for r in runs if r[2] == -1)
    out = {'p': math.nan, 'statistic': math.nan, 'n_phases': len(runs), 'n_phases_left': n_left,
           'n_phases_right': n_right, 'n_permutations': 0, 'exact': False, 'min_p': math.nan}
    if n_left < 1 or n_right < 1:
        return out
    sums = np.array([x[s:e].sum() for s, e, _ in runs])
    counts = np.array([e - s for s, e, _ in runs], dtype=float)
    labels = np.array([1 if v == 1 else 0 for _, _, v in runs])

    def stat(mask):     # mask: (..., n_phases) 1 = right
        sr = mask @ sums
        nr = mask @ counts
        sl = sums.sum() - sr
        nl = counts.sum() - nr
        return sr / nr - sl / nl

    observed = float(stat(labels.astype(float)))
    out['statistic'] = observed
    total = math.comb(len(runs), n_right)
    tol = 1e-12 * max(1.0, abs(observed))
    if total <= max_exact:
        masks = np.zeros((total, len(runs)))
        for i, idx in enumerate(combinations(range(len(runs)), n_right)):
            masks[i, list(idx)] = 1.0
        perm = stat(masks)
        out['p'] = float(np.mean(np.abs(perm) >= abs(observed) - tol))
        out['n_permutations'], out['exact'] = int(total), True
        out['min_p'] = float(np.mean(np.abs(perm) >= np.abs(perm).max() - tol))
    else:
        rng = np.random.default_rng(seed)
        masks = np.array([rng.permutation(labels) for _ in range(int(n_permutations))], dtype=float)
        perm = stat(masks)
        out['p'] = float((np.sum(np.abs(perm) >= abs(observed) - tol) + 1) / (n_permutations + 1))
        out['n_permutations'] = int(n_permutations)
        out['min_p'] = float(1 / (n_permutations + 1))
    return out


def moving_average(values, window: int) -> np.ndarray:
    """Trailing moving average (shorter window at the start); same length as values."""
    v = np.asarray(values, dtype=float)
    if len(v) == 0:
        return v
    w = max(1, int(window))
    c = np.cumsum(np.insert(v, 0, 0.0))
    idx = np.arange(1, len(v) + 1)
    lo = np.maximum(idx - w, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def direction_stats(x, direction, edges, n_permutations=10000, seed=0) -> dict:
    """Everything Table 4/5 and Fig. 12 need for one condition, plus the autocorrelation-aware tests."""
    x = np.asarray(x, dtype=float)
    d = np.asarray(direction)
    left, right = x[d == -1], x[d == 1]
    hl, hr = histogram(left, edges), histogram(right, edges)
    ml = float(left.mean()) if len(left) else math.nan
    mr = float(right.mean()) if len(right) else math.nan
    db, bc = bhattacharyya(hl, hr)
    w = welch(left, right)
    keep = np.isin(d, (-1, 1))
    return {
        'n_left': int(len(left)), 'n_right': int(len(right)),
        'mean_left': ml, 'mean_right': mr, 'difference': mr - ml,
        'std_left': float(left.std(ddof=1)) if len(left) > 1 else math.nan,
        'std_right': float(right.std(ddof=1)) if len(right) > 1 else math.nan,
        'welch_t': w['t'], 'welch_df': w['df'], 'welch_p': w['p'],
        'bhattacharyya': db, 'bhattacharyya_coefficient': bc,
        'hist_left': [int(v) for v in hl], 'hist_right': [int(v) for v in hr],
        'mean_bin_left': mean_bin(ml, edges), 'mean_bin_right': mean_bin(mr, edges),
        'autocorrelation_aware': {
            'phase_permutation': phase_permutation_test(x[keep], d[keep], n_permutations, seed),
            'welch_effective_n': welch_effective(x[keep], d[keep]),
        },
    }
