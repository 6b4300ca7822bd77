"""tools/transfer in its quick form: the table's shape and schema, guidance where it must be (and not
where it cannot be), reproducibility across --jobs, the protocol's step schedule, bad options."""

import json

import numpy as np
import pytest

from fishrig_tools import transfer
from fishrig_tools.protocol_plan import PlannedPhase

QUICK = ['--quick', '--seeds', '1', '--no-progress']
ROW_KEYS = {'policy', 'school_model', 'n_fish', 'seed', 'warm_start', 'phase', 'n_left', 'n_right',
            'mean_left', 'mean_right', 'difference', 'welch_t', 'welch_p', 'bhattacharyya',
            'phase_permutation_p', 'welch_effective_n_p', 'mean_reward', 'gap'}


@pytest.fixture(scope='module')
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp('transfer')
    args = ['--n-fish', '1,5', '--out', str(out), '--cache-dir', str(out / 'cache')]
    assert transfer.main(QUICK + args) == 0
    return out, json.loads((out / 'transfer.json').read_text())


def test_quick_writes_the_table(quick_run):
    out, doc = quick_run
    for name in ('report.md', 'fig_difference_vs_fish.png', 'fig_gap_vs_fish.png',
                 'q_tables/q_ibm_n5_seed0.npz'):
        assert (out / name).stat().st_size > 0, name
    rows = doc['rows']
    cells = [(r['policy'], r['school_model'], r['n_fish'], r['seed']) for r in rows]
    assert sorted(cells, key=str) == sorted(
        [(p, s, n, 0) for p in transfer.POLICIES for s, n in (('centroid', None), ('ibm', 1), ('ibm', 5))],
        key=str)
    for r in rows:
        assert ROW_KEYS <= set(r), set(ROW_KEYS) - set(r)
        assert r['n_left'] + r['n_right'] == 90          # the quick form's 900 x 0.1 steps
        assert r['difference'] == pytest.approx(r['mean_right'] - r['mean_left'])
        if r['school_model'] == 'centroid':
            assert r['gap'] is None
        else:
            assert set(r['gap']) == {'w1_x_real', 'w1_reward', 'w1_displacement'}
            assert all(v >= 0 for v in r['gap'].values())
    report = (out / 'report.md').read_text()
    assert 'Sim-to-sim gap' in report and "lab's finding" in report and 'Quick form' in report


def test_guidance_where_the_policy_learned_it_and_none_without_stimulus(quick_run):
    _, doc = quick_run
    cell = {(r['policy'], r['school_model'], r['n_fish']): r for r in doc['rows']}
    # the centroid-trained table guides its own model (0.47 here); no stimulus guides nothing
    assert cell[('centroid_trained', 'centroid', None)]['difference'] > 0.2
    for school, n in (('centroid', None), ('ibm', 1), ('ibm', 5)):
        assert abs(cell[('no_stimulus', school, n)]['difference']) < 0.1


def test_the_same_numbers_with_two_jobs(tmp_path, quick_run):
    first, doc = quick_run
    assert transfer.main(QUICK + ['--n-fish', '1,5', '--jobs', '2', '--out', str(tmp_path),
                                  '--cache-dir', str(first / 'cache')]) == 0
    again = json.loads((tmp_path / 'transfer.json').read_text())
    assert again['rows'] == doc['rows']


def test_step_schedule_starts_each_phase_guiding_right_and_flips_every_k():
    plan = [PlannedPhase('train', 'train', 7, True, 3), PlannedPhase('rest', 'no_stimulus', 2, False, 3),
            PlannedPhase('learned', 'learned', 4, True, 0, -1)]
    modes, d = transfer.step_schedule(plan)
    assert modes == ['train'] * 7 + ['no_stimulus'] * 2 + ['learned'] * 4
    assert list(d) == [1, 1, 1, -1, -1, -1, 1, 1, 1, -1, -1, -1, -1]


@pytest.mark.parametrize('value', ['0', '3,x', '5,5', ''])
def test_bad_n_fish_is_refused_naming_the_option(tmp_path, capsys, value):
    assert transfer.main(['--n-fish', value, '--out', str(tmp_path), '--quick', '--no-progress']) == 2
    err = capsys.readouterr().err
    assert err.startswith('transfer: error: --n-fish') and not (tmp_path / 'transfer.json').exists()


def test_fast_path_samples_stay_in_the_viewport():
    args = transfer.build_parser().parse_args(['--quick'])
    cfg = transfer.resolve_config(args)
    sim = transfer.make_school(cfg, 'ibm', 3, [0, 1, 1, 3])
    phases = transfer.run_protocol(cfg, sim, np.zeros((10, 10, 5)))
    assert set(phases) == {'train', 'learned', 'stay_at_edge', 'no_stimulus'}
    for ph in phases.values():
        assert np.all((ph['x_real'] >= 0) & (ph['x_real'] <= 1)) and np.all(ph['displacement'] >= 0)
        assert np.allclose(ph['reward'], ph['direction'] * (2 * ph['x_real'] - 1))


def test_graph_check_compares_the_statistics_of_the_two_paths(tmp_path):
    from fishrig_tools import transfer_graph as tg
    rng = np.random.default_rng(0)
    d = np.repeat([1, -1] * 5, 60)

    def phase(shift):         # x_real = 1/2 + shift towards the target + noise
        x = np.clip(0.5 + shift * d + rng.normal(0, 0.1, d.size), 0, 1)
        return {'x_real': x, 'direction': d, 'reward': d * (2 * x - 1)}

    runs = [{'warm': 'centroid', 'school': 'ibm', 'n_fish': 5, 'seed': s,
             'phases': {'learned': phase(0.05), 'stay_at_edge': phase(0.05), 'no_stimulus': phase(0.0)}}
            for s in (0, 1)]
    rows = [{'policy': policy, 'school_model': 'ibm', 'n_fish': 5, 'seed': run['seed'],
             **transfer.cell_stats(run['phases'][name], run['seed'])}
            for policy, name in tg.CONDITIONS.items() for run in runs]
    samples = tmp_path / 'samples.csv'          # as tools/analyze writes it; stay_at_edge guides far more
    lines = ['condition,step,t,direction,x_real,y_real,x_virtual,reward,mode,stamp_ns',
             'learned,0,0.0,0,,,,,learned,0']        # a step of unknown direction: left out
    for name, shift in (('learned', 0.05), ('stay_at_edge', 0.2), ('no_stimulus', 0.0)):
        ph = phase(shift)
        lines += [f'{name},{i},{i}.0,{ph["direction"][i]},{float(x)!r},0.5,,{float(r)!r},{name},0'
                  for i, (x, r) in enumerate(zip(ph['x_real'], ph['reward']))]
    samples.write_text('\n'.join(lines) + '\n')
    graph = tg.read_samples(samples)
    assert len(graph['learned']['x_real']) == d.size
    out = {c['phase']: c for c in tg.compare(rows, runs, graph, 0, 5, transfer.cell_stats)}
    assert {k: c['agrees'] for k, c in out.items()} == {'learned': True, 'stay_at_edge': False,
                                                         'no_stimulus': True}
    assert out['stay_at_edge']['graph']['difference'] > 0.3 and out['learned']['tolerance'] >= tg.TOLERANCE
