"""The individual-based school: the compiled school (ibm_fast) gives the reference's trajectories
for the same draws; the agent's loop on it matches reference.run_policy on IBMReferenceSim; the
arena holds its fish; the core's copy of the display's virtual group is the display's."""

import numpy as np
import pytest

from fish_core import AgentParams, ParameterError
from fish_core.fast import FastRNG
from fish_core.ibm import VIRTUAL_OFFSETS, IBMParams
from fish_core.ibm_fast import FastIBM
from fish_core.ibm_reference import IBMReferenceSim, ReferenceIBM
from fish_core.learner import QLearner
from fish_core.reference import UniformStream, run_policy


def _stream(n, seed=3):
    return np.random.default_rng(seed).random(n)


@pytest.mark.parametrize('geometry,n_fish,k', [('circle', 2, 1), ('tank', 3, 2), ('tank', 1, 1)])
def test_school_trajectory_identical(geometry, n_fish, k):
    params = IBMParams(n_fish=n_fish, k_neighbours=k, geometry=geometry)
    u = _stream(200_000)
    ref = ReferenceIBM(params, UniformStream(u))
    fast = FastIBM(params, rng=FastRNG.from_stream(u))
    times = np.arange(1, 41) * 0.25
    got = fast.sample(times)
    for t, row in zip(times, got):
        ref.advance_to(float(t))
        assert np.array_equal(ref.positions(t), row[:, :2])
        assert np.array_equal(ref.swim, row[:, 2])
    assert ref.rng.pos == fast.rng.consumed
    assert ref.kicks == fast.kicks > 10 * n_fish


@pytest.mark.parametrize('policy,switch', [('train', 0), ('stay_at_edge', 0), ('no_stimulus', 0),
                                           ('random', 0), ('train', 7), ('stay_at_edge', 9)])
def test_agent_loop_identical(policy, switch):
    agent = AgentParams()
    params = IBMParams(n_fish=3, k_neighbours=2)
    u = _stream(400_000, seed=5)
    ref = IBMReferenceSim(agent, params, rng=UniformStream(u))
    learner = QLearner(agent, ref.rng)
    from fish_core.reference import Trajectory
    rec = Trajectory()
    R_ref = run_policy(ref, policy, 60, learner if policy == 'train' else None, record=rec,
                       switch_every=switch)
    fast = FastIBM(params, agent, rng=FastRNG.from_stream(u))
    q = fast.new_q()
    R_fast, (s, a, r, m) = fast.run(policy, 60, q, record=True, switch_every=switch)
    states, actions, rewards = rec.as_arrays()
    assert np.array_equal(states, s) and np.array_equal(rewards, r)
    if policy != 'no_stimulus':
        assert np.array_equal(actions, a)
    assert R_ref == R_fast
    assert np.array_equal(learner.q, q)
    if not switch:
        assert tuple(m[-1]) == ref.measured
    assert fast.measured == ref.measured


def test_fish_stay_in_the_tank_and_the_centroid_is_measured():
    params = IBMParams(n_fish=8)
    sim = FastIBM(params, rng=FastRNG.from_seed(1))
    _, (_, _, _, m) = sim.run('stay_at_edge', 2000, record=True)
    xy = sim.sample(np.arange(1, 2001) * 0.04 + 2000.0)
    assert (xy[..., 0] > 0).all() and (xy[..., 0] < params.width).all()
    assert (xy[..., 1] > 0).all() and (xy[..., 1] < params.height).all()
    assert np.isfinite(m).all() and (m[:, 0] > 0).all() and (m[:, 0] < 1).all()
    assert (m[:, 2] >= 0).all() and (m[:, 3] >= 0).all()
    assert sim.fallbacks < 0.05 * sim.kicks


def test_virtual_offsets_are_the_displays():
    renderer = pytest.importorskip('fish_vision.renderer')
    assert tuple(renderer.DEFAULT_OFFSETS) == VIRTUAL_OFFSETS


@pytest.mark.parametrize('kwargs', [dict(n_fish=0), dict(k_neighbours=0), dict(geometry='sphere'),
                                    dict(p_ignore=1.5), dict(width=0.05), dict(virtual_offsets=(0.1,))])
def test_bad_parameters_named(kwargs):
    with pytest.raises(ParameterError, match=next(iter(kwargs)).split('_')[0]):
        IBMParams(**kwargs)


def test_sim_study_on_the_ibm_school_is_reproducible(tmp_path):
    import json

    from fishrig_tools import sim_study
    args = ['--school', 'ibm', '--n-fish', '3', '--N-max', '1000', '--trials', '2', '--heuristic-trials',
            '1', '--M', '200', '--p', '0.6', '--no-progress', '--no-q-tables']
    runs = []
    for jobs in ('1', '2'):
        out = tmp_path / jobs
        assert sim_study.main(args + ['--jobs', jobs, '--out', str(out)]) == 0
        runs.append(json.loads((out / 'results.json').read_text()))
    assert runs[0]['rows'] == runs[1]['rows']
    assert runs[0]['params']['school_model'] == 'ibm' and runs[0]['params']['ibm']['n_fish'] == 3
    assert sim_study.main(args + ['--variants', 'heading', '--out', str(tmp_path / 'h')]) == 2
    assert sim_study.main(args + ['--n-fish', '0', '--out', str(tmp_path / 'z')]) == 2


def test_advance_under_a_display_law_and_respawn_from_state():
    from fish_core.ibm_reference import VirtualView
    from fish_core.virtual import LagMotion
    params = IBMParams(n_fish=4)
    u = _stream(200_000, seed=9)
    ref = ReferenceIBM(params, UniformStream(u))
    fast = FastIBM(params, rng=FastRNG.from_stream(u))
    motion = LagMotion(0.0, 0.5, 0.5, 0.9, 0.4, 1.0)
    for k in range(1, 21):
        t = 0.1 * k
        ref.advance_to(t, VirtualView.of_motion(params, motion, 1.0))
        ref.t = t
        assert fast.advance(t, motion) == ref.measure()
    seeded = FastIBM(params, rng=FastRNG.from_seed(4))
    seeded.advance(3.0, motion)
    copy = FastIBM(params, rng=FastRNG.from_seed(99))
    copy.set_state(seeded.get_state())
    assert seeded.advance(9.5, motion) == copy.advance(9.5, motion)
    assert np.array_equal(seeded.positions(), copy.positions())
    with pytest.raises(ParameterError, match='t_end'):
        seeded.advance(1.0)


def test_silhouette_rows_and_spans_are_the_pixels_inside_the_ellipse():
    import math

    from fish_core.ibm import config_vector, silhouette_rows, silhouette_span
    params = IBMParams()
    cfg = config_vector(params)
    nx, ny = params.raster
    pw, ph = params.frame[0] / nx, params.frame[1] / ny
    a, b = params.body_length / 2, params.body_height / 2
    jj, ii = np.mgrid[0:ny, 0:nx]
    rng = np.random.default_rng(0)
    for _ in range(300):
        x, y = rng.uniform(-0.01, 0.314), rng.uniform(-0.01, 0.135)
        ang = rng.uniform(-math.pi, math.pi)
        c, s = math.cos(ang), math.sin(ang)
        dx, dy = (ii + 0.5) * pw - x, (jj + 0.5) * ph - y
        inside = ((dx * c + dy * s) / a) ** 2 + ((dy * c - dx * s) / b) ** 2 <= 1.0
        got = np.zeros_like(inside)
        j0, j1 = silhouette_rows(y, c, s, cfg, ph, ny)
        for j in range(j0, j1):
            i0, i1 = silhouette_span((j + 0.5) * ph, x, y, c, s, cfg, pw, nx)
            got[j, i0:i1] = True
        assert np.array_equal(got, inside)
