"""tools/rl_study --quick end to end on a local dask cluster: every output, the policy files load and
act, a task gives the same numbers in a worker as in this process, bad options exit 2 naming them."""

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
                 'ppo_policy.npz', 'q_table.npz'):
        assert (out / name).stat().st_size > 0, name
    doc = json.loads((out / 'results.json').read_text())
    assert [r['policy'] for r in doc['rows']] == list(rl_study.POLICIES)
    assert len(doc['runs']) == 2 * len(rl_study.POLICIES)
    for row in doc['rows']:
        assert row['seeds'] == 2 and len(row['differences']) == 2
        assert {'vs_stay_at_edge', 'vs_no_stimulus', 'welch_p_median', 'bhattacharyya_mean'} <= set(row)
    stay = next(r for r in doc['rows'] if r['policy'] == 'stay_at_edge')
    assert stay['vs_stay_at_edge']['difference'] == 0.0
    curves = {r['policy']: r['curve'] for r in doc['runs'] if r['seed'] == 0}
    assert curves['ppo'][-1]['env_steps'] == doc['params']['ppo_steps']
    assert curves['q_table'][-1]['env_steps'] == doc['params']['q_steps']
    net = load_policy(out / 'ppo_policy.npz')
    probs = net.probabilities(VecSchoolEnv(3).reset())
    assert probs.shape == (3, 5) and np.allclose(probs.sum(axis=1), 1.0)
    load_q(out / 'q_table.npz', expected_shape=AgentParams().q_shape)
    assert 'Protocol evaluation' in (out / 'report.md').read_text()
    assert 'ppo' in capsys.readouterr().out
    # the seed-1 PPO task again, in this process: the same numbers as in the worker
    task = next(t for t in rl_study.make_tasks(rl_study.resolve_config(
        rl_study.build_parser().parse_args(['--quick']))) if t['policy'] == 'ppo' and t['seed'] == 1)
    here = rl_tasks.run(task)
    there = next(r for r in doc['runs'] if r['policy'] == 'ppo' and r['seed'] == 1)
    assert here['eval'] == pytest.approx(there['eval'], nan_ok=True)
    assert [c['reward'] for c in here['curve']] == [c['reward'] for c in there['curve']]


@pytest.mark.parametrize('args, message', [
    (['--cluster', 'yarn:2'], '--cluster'),
    (['--seeds', '0'], '--seeds'),
    (['--p', '1.5'], 'p_ignore'),
    (['--reward', 'speed'], 'reward'),
    (['--school', 'ibm', '--n-fish', '0'], '--n-fish'),
])
def test_bad_input_one_line_exit_2(args, message, tmp_path):
    proc = subprocess.run([str(ROOT / 'tools' / 'rl_study'), '--quick', '--out', str(tmp_path / 'x'),
                           '--no-progress'] + args, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and message in err[0] and 'Traceback' not in proc.stderr
    assert not (tmp_path / 'x').exists()
