"""Graph tests of q_agent with policy:=ppo: the node as a `ros2 run` process over real DDS, driven by
the scripted environment. A bad policy file is one line naming policy_file and exit 2; the learned
mode acts greedily from the policy and publishes its probabilities on agent/policy; mode train is
refused (the rig trains only the table)."""

import numpy as np
import pytest
from helpers.agent_graph import ScriptedEnv, agent_params
from helpers.ppo_policy import random_net

from fish_core.policy_net import save_policy

pytestmark = pytest.mark.timeout(120)


def small_policy(path, seed=0):
    return save_policy(path, random_net(seed).layers, {'source': 'test'})


def _truncated(tmp_path):
    good = small_policy(tmp_path / 'good.npz').read_bytes()
    (tmp_path / 'p.npz').write_bytes(good[:len(good) // 2])


def _pickled(tmp_path):
    np.savez(tmp_path / 'p.npz', w0=np.array([{'os': 'system'}], dtype=object), meta=np.array('{}'))


def _other_observation(tmp_path):
    import json
    np.savez(tmp_path / 'p.npz', w0=np.zeros((5, 3)), b0=np.zeros(5),
             meta=np.array(json.dumps({'num_actions': 5, 'observation': ['x', 'y', 'z']})))


@pytest.mark.parametrize('make,needle', [
    (None, 'does not exist'),
    (_truncated, 'unreadable'),
    (_pickled, 'policy file'),
    (_other_observation, 'another observation'),
])
def test_a_bad_policy_file_is_one_line_and_exit_2(processes, tmp_path, make, needle):
    if make is not None:
        make(tmp_path)
    proc = processes.ros2_run('q_agent', 'agent_node', params=agent_params(
        mode='learned', policy='ppo', policy_file=str(tmp_path / 'p.npz')))
    code = proc.proc.wait(30)
    proc.stop()
    errors = [line for line in proc.output.splitlines() if 'ERROR' in line]
    assert code == 2 and 'Traceback' not in proc.output, proc.output
    assert len(errors) == 1 and 'bad parameter policy_file' in errors[0] and needle in errors[0], proc.output


def test_mode_train_with_a_ppo_policy_is_refused_at_start(processes, tmp_path):
    proc = processes.ros2_run('q_agent', 'agent_node', params=agent_params(
        policy='ppo', policy_file=str(small_policy(tmp_path / 'p.npz'))))
    assert proc.proc.wait(30) == 2
    proc.stop()
    assert 'mode train needs policy table' in proc.output and 'Traceback' not in proc.output


def test_the_learned_mode_acts_from_the_policy_and_publishes_its_probabilities(processes, rclpy_node,
                                                                               tmp_path):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float32MultiArray
    agent = processes.ros2_run('q_agent', 'agent_node', params=agent_params(
        mode='stay_at_edge', policy='ppo', policy_file=str(small_policy(tmp_path / 'p.npz'))))
    agent.wait_for_output('q_agent ready', timeout=30)
    assert 'policy ppo from' in agent.output
    probs = []
    rclpy_node.create_subscription(Float32MultiArray, '/agent/policy', probs.append,
                                   QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE))
    env = ScriptedEnv(rclpy_node)
    env.wait_connected()
    env.run(3.0, wall_per_frame=0.03)
    assert probs == []                                   # stay_at_edge: the policy does not act
    refused = env.set_mode('train')
    assert not refused.success and 'mode train needs policy table' in refused.message
    assert env.set_mode('learned').success
    steps = env.run(8.0, wall_per_frame=0.03)
    learned = [s for s in steps if s.mode == 'learned']
    assert len(learned) >= 5 and len(probs) == len(learned)
    by_step = {int(m.layout.dim[0].label.split()[1]): np.array(m.data) for m in probs}
    actions = set()
    for s in learned:
        p = by_step[s.step]
        assert p.shape == (5,) and p.sum() == pytest.approx(1.0, abs=1e-5)
        assert int(np.argmax(p)) == s.action + 2 and s.q_max == 0.0
        actions.add(s.action)
    assert len(actions) >= 1
