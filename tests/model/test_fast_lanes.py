"""The lanes kernel (fish_core.fast_lanes: many trials in one vectorised kernel, its own random stream)
against the fast trainer on today's stream (fast.py, bit-identical to the reference): the same
statistics over 100 seeds (two-sample Kolmogorov-Smirnov tests of the learned policy's guidance R
and of the Q tables' distribution), tests that the same comparison rejects a real difference (a wrong
p, a wrong ε schedule, a wrong step size), and what makes a lane's numbers its own (grouping,
chunking)."""

import math

import numpy as np
import pytest
from scipy.stats import ks_2samp

from fish_core import AgentParams, ParameterError, SchoolParams, VirtualParams
from fish_core import fast_lanes as fl
from fish_core.fast import FastRNG, evaluate_fast, train_and_evaluate_fast

SEEDS = 100
N_TRAIN = 3000
M_EVAL = 1000
P = 0.6
ALPHA = 0.001     # per statistic; the identity tests use 4 statistics (family-wise < 0.5 %)


def _stats(results):
    """Per trial: R, and the Q table's mean, spread and largest value."""
    R = np.array([r for r, _ in results])
    q = [t for _, t in results]
    return {'R': R, 'q_mean': np.array([t.mean() for t in q]), 'q_std': np.array([t.std() for t in q]),
            'q_max': np.array([t.max() for t in q])}


def _fast_trials(agent, school=SchoolParams(p_ignore=P)):
    return _stats([train_and_evaluate_fast(N_TRAIN, M_EVAL, agent, school, rng=FastRNG.from_seed([k, 0]))
                   for k in range(SEEDS)])


def _lanes_trials(agent, school=SchoolParams(p_ignore=P), n_total=N_TRAIN):
    results = []
    for g in range(0, SEEDS, fl.LANES):
        ks = range(g, min(g + fl.LANES, SEEDS))
        sim = fl.LaneSim(agent, [school] * len(ks), VirtualParams(), [[k, 1] for k in ks])
        sim.run('train', N_TRAIN, n_total=n_total)
        sim.reset()
        R = sim.run('learned', M_EVAL)
        results.extend((float(R[j]), sim.q_table(j)) for j in range(len(ks)))
    return _stats(results)


def _p_values(a, b):
    return {k: ks_2samp(a[k], b[k]).pvalue for k in a}


@pytest.fixture(scope='module')
def fast_paper():
    return _fast_trials(AgentParams())


@pytest.mark.parametrize('variant', ['paper', 'heading'])
def test_same_statistics_as_todays_stream_over_100_seeds(variant, fast_paper):
    agent = AgentParams(state_variant=variant)
    today = fast_paper if variant == 'paper' else _fast_trials(agent)
    p = _p_values(today, _lanes_trials(agent))
    assert min(p.values()) > ALPHA, p
    assert today['R'].mean() > 0.3          # the learned policy guides (not a degenerate comparison)


@pytest.mark.parametrize('wrong', ['p', 'epsilon', 'alpha'])
def test_the_comparison_rejects_a_real_difference(wrong, fast_paper):
    """The same test, the lanes kernel given a wrong p (0.4 for 0.6), a wrong ε schedule (decaying
    over 2N) or a wrong step size (0.2 for 0.1): the test must see it."""
    if wrong == 'p':
        lanes = _lanes_trials(AgentParams(), school=SchoolParams(p_ignore=0.4))
    elif wrong == 'epsilon':
        lanes = _lanes_trials(AgentParams(), n_total=2 * N_TRAIN)
    else:
        lanes = _lanes_trials(AgentParams(alpha=0.2))
    p = _p_values(fast_paper, lanes)
    assert min(p.values()) < ALPHA, p


def test_heuristic_same_statistics():
    school = SchoolParams(p_ignore=P)
    today = [evaluate_fast('heuristic', M_EVAL, AgentParams(), school, rng=FastRNG.from_seed([k, 0]))
             for k in range(SEEDS)]
    lanes = fl.evaluate_lanes('heuristic', M_EVAL, AgentParams(), [school] * SEEDS, VirtualParams(),
                              [[k, 1] for k in range(SEEDS)])
    assert ks_2samp(today, lanes).pvalue > ALPHA


def test_a_trial_does_not_depend_on_its_lane_mates_nor_on_chunks():
    agent, virtual = AgentParams(), VirtualParams()
    schools = [SchoolParams(p_ignore=p) for p in (0.0, 0.3, 0.6, 0.9)]
    seeds = [[7, k] for k in range(4)]
    together = fl.train_and_evaluate_lanes(500, 300, agent, schools, virtual, seeds)
    alone = [fl.train_and_evaluate_lanes(500, 300, agent, [s], virtual, [k])[0]
             for s, k in zip(schools, seeds)]
    for (r1, q1), (r2, q2) in zip(together, alone):
        assert r1 == r2 and np.array_equal(q1, q2)
    sim = fl.LaneSim(agent, schools, virtual, seeds)
    sim.run('train', 200, n_total=500)
    sim.run('train', 300, n_total=500)
    for k in range(4):
        assert np.array_equal(sim.q_table(k), together[k][1])


def test_exp_within_two_ulp_of_libm():
    for x in np.concatenate([-np.linspace(0.0, 40.0, 20001), -np.random.default_rng(0).random(2000) * 5]):
        e = math.exp(x)
        assert abs(fl._exp_neg(x) - e) <= 2 * math.ulp(e), x


def test_refuses_schools_that_differ_in_more_than_p():
    with pytest.raises(ParameterError, match='only in p_ignore'):
        fl.LaneSim(AgentParams(), [SchoolParams(), SchoolParams(theta=0.2)], VirtualParams(), [0, 1])
    with pytest.raises(ParameterError, match='schools and seeds'):
        fl.LaneSim(AgentParams(), [SchoolParams()] * (fl.LANES + 1), VirtualParams(), [0] * (fl.LANES + 1))
