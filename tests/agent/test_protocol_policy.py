"""tools/protocol --policy FILE through the real graph (fish_sim, display, q_agent policy:=ppo) in
strict lockstep: no train phase and no warm start, the learned phase acts from the policy, and the
same seed gives the same steps (two runs, one after the other: the suite's ROS domain), on the
centroid school and on the individual-based one (whose spread each step waits for)."""

import json
import subprocess
from pathlib import Path

import pytest
from helpers.ppo_policy import random_net

from fish_core.policy_net import save_policy

ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.graph, pytest.mark.timeout(400)]
PHASES = ['rest_before_learned', 'learned', 'rest_before_stay_at_edge', 'stay_at_edge',
          'rest_before_no_stimulus', 'no_stimulus']


def protocol_cmd(out, policy, *flags):
    return [str(ROOT / 'tools' / 'protocol'), '--out', str(out), '--policy', str(policy), '--no-progress',
            '--speedup', 'max', '--steps-scale', '0.03', '--switch-every', '9', '--seed', '3', *flags]


def steps_of(bag_dir):
    from fish_core.agent_step import from_message
    from fishrig_tools import bagio
    steps = [from_message(m) for _, m in bagio.read_bag(bag_dir).deserialize('/agent/step')]
    return [{k: None if v != v else v for k, v in s.items()} for s in steps]     # NaN: nothing shown


def test_a_ppo_policy_runs_the_evaluation_phases_the_same_for_the_same_seed(tmp_path):
    policy = save_policy(tmp_path / 'ppo_policy.npz', random_net(2).layers, {'source': 'test'})
    runs = [subprocess.run(protocol_cmd(tmp_path / name, policy, *flags), capture_output=True, text=True,
                           timeout=180) for name, flags in (('a', ()), ('b', ('--no-analysis',)))]
    assert [p.returncode for p in runs] == [0, 0], '\n'.join(p.stdout + p.stderr for p in runs)
    assert 'Welch' in runs[0].stdout and 'learned' in runs[0].stdout         # the criterion, as ever
    meta = json.loads((tmp_path / 'a' / 'protocol.json').read_text())
    assert [p['phase'] for p in meta['phases']] == PHASES and meta['warm_start']['path'] is None
    assert meta['policy'] == {'kind': 'ppo', 'file': str(policy.resolve())}
    assert meta['overrides']['q_agent']['policy'] == 'ppo'
    for phase in ('learned', 'stay_at_edge', 'no_stimulus'):
        a, b = steps_of(tmp_path / 'a' / phase), steps_of(tmp_path / 'b' / phase)
        assert len(a) == 27 and a == b, phase
    learned = steps_of(tmp_path / 'a' / 'learned')
    assert {s['mode'] for s in learned} == {'learned'} and {s['q_max'] for s in learned} == {0.0}
    assert len({s['action'] for s in learned}) > 1       # the policy acts on what it sees, not a constant


def test_on_the_individual_based_school_the_same_seed_gives_the_same_steps(tmp_path):
    """fish_sim's IBM school publishes school/spread: each boundary's step waits for its spread (the
    policy sees it), and two runs of one seed still take the same steps in every phase."""
    policy = save_policy(tmp_path / 'ppo_policy.npz', random_net(2).layers, {'source': 'test'})
    runs = [subprocess.run(protocol_cmd(tmp_path / name, policy, '--no-analysis', '--set',
                                        'fish_sim.school_model=ibm'), capture_output=True, text=True,
                           timeout=180) for name in ('a', 'b')]
    assert [p.returncode for p in runs] == [0, 0], '\n'.join(p.stdout + p.stderr for p in runs)
    for phase in ('learned', 'stay_at_edge', 'no_stimulus'):
        a, b = steps_of(tmp_path / 'a' / phase), steps_of(tmp_path / 'b' / phase)
        assert len(a) == 27 and a == b, phase


def test_a_bad_policy_file_or_a_warm_start_option_is_refused_before_anything_starts(tmp_path):
    bad = tmp_path / 'p.npz'
    bad.write_bytes(b'PK\x03\x04 truncated')
    good = save_policy(tmp_path / 'good.npz', random_net().layers, {})
    for policy, flags, needle in ((bad, (), 'is unreadable'),
                                  (good, ('--warm-start-steps', '100'), 'exclude each other')):
        proc = subprocess.run(protocol_cmd(tmp_path / 'run', policy, *flags), capture_output=True,
                              text=True, timeout=60)
        assert proc.returncode == 2 and 'Traceback' not in proc.stderr, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1 and needle in proc.stderr, proc.stderr
    assert not (tmp_path / 'run').exists()
