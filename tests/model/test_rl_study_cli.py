"""tools/rl_study --quick end to end on a local dask cluster: every output, every policy evaluated on
every school in tools/transfer's layout, the policy files load and act, a task gives the same numbers
in a worker as in this process, bad options exit 2 naming them."""

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from fish_core import AgentParams, load_q
from fish_core.policy_net import load_policy
from fish_core.rl_env import VecSchoolEnv
from fishrig_tools import rl_study, rl_tasks

ROOT = Path(__file__).resolve().parents[2]


# JAX compiles PPO's update once per worker (then loads it from runs/cache/jax): ~30 CPU s in all,
# several minutes of wall time on a host at load 25
@pytest.mark.timeout(600)
def test_quick_writes_every_output_and_a_worker_repeats_this_process(tmp_path, capsys):
    out = tmp_path / 'rl'
    assert rl_study.main(['--quick', '--cluster', 'local:1', '--out', str(out), '--no-progress']) == 0
    for name in ('results.json', 'report.md', 'fig_learning_steps.png', 'fig_learning_wall.png',
                 'ppo_policy.npz', 'ppo_policy_ibm.npz', 'q_table.npz'):
        assert (out / name).stat().st_size > 0, name
    doc = json.loads((out / 'results.json').read_text())
    schools = [('centroid', None), ('ibm', 1), ('ibm', 5), ('ibm', 8)]
    assert [(r['policy'], r['school_model'], r['n_fish']) for r in doc['summary']] == [
        (p, s, n) for p in rl_study.POLICIES for s, n in schools]
    cells = sorted((r['policy'], r['school_model'], r['n_fish'] or 0, r['seed']) for r in doc['rows'])
    assert cells == sorted((p, s, n or 0, seed) for p in rl_study.POLICIES for s, n in schools
                           for seed in (0, 1))
    assert len(doc['runs']) == 2 * len(rl_study.POLICIES)
    for row in doc['summary']:
        assert row['seeds'] == 2 and len(row['differences']) == 2
        assert {'vs_stay_at_edge', 'vs_no_stimulus', 'welch_p_median', 'bhattacharyya_mean'} <= set(row)
    for stay in (r for r in doc['summary'] if r['policy'] == 'stay_at_edge'):
        assert stay['vs_stay_at_edge']['difference'] == 0.0
    curves = {r['policy']: r['curve'] for r in doc['runs'] if r['seed'] == 0}
    for school in rl_study.TRAIN_SCHOOLS:
        assert curves[f'ppo_{school}_trained'][-1]['env_steps'] == doc['params']['ppo_steps']
        assert curves[f'q_table_{school}_trained'][-1]['env_steps'] == doc['params']['q_steps']
    for name in ('ppo_policy.npz', 'ppo_policy_ibm.npz'):
        probs = load_policy(out / name).probabilities(VecSchoolEnv(3).reset())
        assert probs.shape == (3, 5) and np.allclose(probs.sum(axis=1), 1.0)
    load_q(out / 'q_table.npz', expected_shape=AgentParams().q_shape)
    report = (out / 'report.md').read_text()
    assert '| policy | centroid model | IBM 1 fish | IBM 5 fish | IBM 8 fish |' in report
    assert 'Against the baselines' in report and 'No task was re-run.' in report
    assert 'ppo_ibm_trained' in capsys.readouterr().out
    # the seed-1 IBM-trained PPO task again, in this process: the same numbers as in the worker
    task = next(t for t in rl_study.make_tasks(rl_study.resolve_config(
        rl_study.build_parser().parse_args(['--quick'])))
        if t['policy'] == 'ppo' and t['school'] == 'ibm' and t['seed'] == 1)
    here = rl_tasks.run(task)
    there = [r for r in doc['rows'] if r['policy'] == 'ppo_ibm_trained' and r['seed'] == 1]
    assert len(here['evals']) == len(there) == len(schools)
    for mine in here['evals']:
        theirs = next(r for r in there if (r['school_model'], r['n_fish']) == (mine['school_model'],
                                                                                 mine['n_fish']))
        assert {k: mine[k] for k in theirs} == pytest.approx(theirs, nan_ok=True)
    run = next(r for r in doc['runs'] if r['policy'] == 'ppo_ibm_trained' and r['seed'] == 1)
    assert [c['reward'] for c in here['curve']] == [c['reward'] for c in run['curve']]


@pytest.mark.parametrize('args, message', [
    (['--cluster', 'yarn:2'], '--cluster'),
    (['--seeds', '0'], '--seeds'),
    (['--p', '1.5'], 'p_ignore'),
    (['--reward', 'speed'], 'reward'),
    (['--n-fish', '0'], '--n-fish'),
    (['--train-fish', '0'], '--train-fish'),
    (['--cluster', 'local:2', '--scheduler', 'tcp://127.0.0.1:8786'], '--cluster and --scheduler'),
])
def test_bad_input_one_line_exit_2(args, message, tmp_path):
    proc = subprocess.run([str(ROOT / 'tools' / 'rl_study'), '--quick', '--out', str(tmp_path / 'x'),
                           '--no-progress'] + args, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and message in err[0] and 'Traceback' not in proc.stderr
    assert not (tmp_path / 'x').exists()
