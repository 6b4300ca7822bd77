"""The fast (numba) trainer implements exactly the reference: driven from one stream of uniforms,
both give identical trajectories (states, actions, rewards) and Q tables, for every policy and both
state variants."""

import zlib

import numpy as np
import pytest

from fish_core import AgentParams, QLearner, SchoolParams, VirtualParams
from fish_core import reference as ref
from fish_core.fast import FastRNG, FastSim, train_and_evaluate_fast

N_STEPS = 3000


def _stream(seed, n):
    return np.random.default_rng(seed).random(n)


def _reference(policy, agent, school, virtual, values, n_steps, q0, switch_every=0):
    stream = ref.UniformStream(values)
    learner = QLearner(agent, stream, q=q0.copy())
    sim = ref.ReferenceSim(agent, school, virtual, stream)
    traj = ref.Trajectory()
    mean = ref.run_policy(sim, policy, n_steps, learner, n_total=n_steps, record=traj,
                          switch_every=switch_every)
    return mean, traj.as_arrays(), learner.q, stream.pos, sim


def _fast(policy, agent, school, virtual, values, n_steps, q0, switch_every=0):
    rng = FastRNG.from_stream(values)
    sim = FastSim(agent, school, virtual, rng)
    q = q0.copy()
    mean, traj = sim.run(policy, n_steps, q, n_total=n_steps, record=True, switch_every=switch_every)
    return mean, traj, q, rng.consumed, sim


@pytest.mark.parametrize('variant', ['paper', 'heading'])
@pytest.mark.parametrize('policy', ['train', 'learned', 'heuristic', 'stay_at_edge', 'no_stimulus', 'random'])
def test_identical_trajectories(policy, variant):
    agent = AgentParams(state_variant=variant)
    school = SchoolParams(p_ignore=0.3)
    virtual = VirtualParams()
    values = _stream(zlib.crc32(f"{policy}-{variant}".encode()), 20 * N_STEPS)
    # 'learned' on a coarse Q with many exact ties exercises the tie-breaking draws
    q0 = np.zeros(agent.q_shape)
    if policy == 'learned':
        q0 = np.round(np.random.default_rng(7).random(agent.q_shape) * 2) / 2
    m1, (s1, a1, r1), q1, used1, sim1 = _reference(policy, agent, school, virtual, values, N_STEPS, q0)
    m2, (s2, a2, r2), q2, used2, sim2 = _fast(policy, agent, school, virtual, values, N_STEPS, q0)
    assert used1 == used2 and used1 > N_STEPS // 2
    assert np.array_equal(s1, s2)
    assert np.array_equal(a1, a2)
    assert np.array_equal(r1, r2)              # bit for bit
    assert np.array_equal(q1, q2)
    assert m1 == m2
    (xr, yr), (xv, yv) = sim2.positions
    assert (xr, yr) == sim1.school.position and (xv, yv) == sim1.virtual.position
    if policy == 'train':
        assert np.count_nonzero(q1) > 50           # it really learned something
    if policy == 'no_stimulus':
        assert (a1 == -1).all()
    if variant == 'heading':
        assert set(np.unique(s1[:, 2])) == {0, 1}


@pytest.mark.parametrize('variant', ['paper', 'heading'])
@pytest.mark.parametrize('policy', ['train', 'learned', 'heuristic', 'no_stimulus'])
def test_identical_with_target_switching(policy, variant):
    # the rig protocol's task: the target direction switches every K steps (a mirror of the world)
    agent = AgentParams(state_variant=variant)
    school, virtual = SchoolParams(p_ignore=0.3), VirtualParams()
    values = _stream(zlib.crc32(f"switch-{policy}-{variant}".encode()), 20 * N_STEPS)
    q0 = np.zeros(agent.q_shape) if policy != 'learned' else \
        np.round(np.random.default_rng(8).random(agent.q_shape) * 2) / 2
    m1, (s1, a1, r1), q1, used1, sim1 = _reference(policy, agent, school, virtual, values, N_STEPS, q0, 60)
    m2, (s2, a2, r2), q2, used2, sim2 = _fast(policy, agent, school, virtual, values, N_STEPS, q0, 60)
    assert used1 == used2
    assert np.array_equal(s1, s2) and np.array_equal(a1, a2) and np.array_equal(r1, r2)
    assert np.array_equal(q1, q2) and m1 == m2
    assert sim2.positions[0] == sim1.school.position
    m0, (s0, _, _), _, _, _ = _reference(policy, agent, school, virtual, values, N_STEPS, q0, 0)
    assert not np.array_equal(s0, s1)                  # switching really changed the run
    if policy == 'heuristic':
        assert m1 < m0                                  # each switch leaves the school at the wrong end


def test_switching_needs_a_whole_number(tmp_path):
    from fish_core.params import ParameterError
    sim = ref.ReferenceSim()
    with pytest.raises(ParameterError, match='switch_every'):
        ref.run_policy(sim, 'heuristic', 10, switch_every=-1)
    with pytest.raises(ParameterError, match='switch_every'):
        FastSim(AgentParams(), SchoolParams(), VirtualParams(), FastRNG.from_seed(0)).run('heuristic', 10,
                                                                                          switch_every=1.5)


def test_train_then_evaluate_identical():
    agent, school, virtual = AgentParams(), SchoolParams(p_ignore=0.6), VirtualParams()
    values = _stream(99, 20 * 3000)
    R1, q1 = ref.train_and_evaluate(2000, 1000, agent, school, virtual, ref.UniformStream(values))
    R2, q2 = train_and_evaluate_fast(2000, 1000, agent, school, virtual, FastRNG.from_stream(values))
    assert R1 == R2 and np.array_equal(q1, q2)
    R1, q1 = ref.train_and_evaluate(2000, 1000, agent, school, virtual, ref.UniformStream(values),
                                    switch_every=60)
    R2, q2 = train_and_evaluate_fast(2000, 1000, agent, school, virtual, FastRNG.from_stream(values),
                                     switch_every=60)
    assert R1 == R2 and np.array_equal(q1, q2)


def test_other_parameters_identical():
    # non-default parameters (another W, dw_max, lags, step period) follow the same code path
    agent = AgentParams(gamma=0.5, alpha=0.3, num_cells=7, dw_max=3)
    school = SchoolParams(dt_max=0.7, theta=0.5, p_ignore=0.1, dx_max=0.3, dy_max=0.1, inv_tau_real=2.0)
    virtual = VirtualParams(inv_tau_virtual=1.0)
    values = _stream(5, 40 * 2000)
    s = ref.UniformStream(values)
    learner = QLearner(agent, s)
    sim = ref.ReferenceSim(agent, school, virtual, s, step_period=0.5)
    m1 = ref.run_policy(sim, 'train', 2000, learner)
    f = FastSim(agent, school, virtual, FastRNG.from_stream(values), step_period=0.5)
    q = f.new_q()
    m2 = f.run('train', 2000, q)
    assert m1 == m2 and np.array_equal(learner.q, q)


def test_stream_exhaustion_is_an_error():
    f = FastSim(rng=FastRNG.from_stream(np.full(5, 0.5)))
    with pytest.raises(IndexError):
        f.run('random', 100)


def test_seeded_fast_runs_are_reproducible():
    a = train_and_evaluate_fast(5000, 500, rng=FastRNG.from_seed([1, 2, 3]))
    b = train_and_evaluate_fast(5000, 500, rng=FastRNG.from_seed([1, 2, 3]))
    c = train_and_evaluate_fast(5000, 500, rng=FastRNG.from_seed([1, 2, 4]))
    assert a[0] == b[0] and np.array_equal(a[1], b[1])
    assert a[0] != c[0]


def test_xoshiro_uniforms_look_uniform():
    r = FastRNG.from_seed(0)
    u = np.array([r.random() for _ in range(20000)])
    assert u.min() >= 0.0 and u.max() < 1.0
    assert abs(u.mean() - 0.5) < 0.01
    counts = np.histogram(u, bins=10, range=(0, 1))[0]
    from scipy import stats
    assert stats.chisquare(counts).pvalue > 0.001
