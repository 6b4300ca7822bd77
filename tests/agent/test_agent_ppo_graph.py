"""Graph tests of q_agent with policy:=ppo: the node as a `ros2 run` process over real DDS, driven by
the scripted environment. A bad policy file is one line naming policy_file and exit 2; the learned
mode acts greedily from the policy and publishes its probabilities on agent/policy; mode train is
refused (the rig trains only the table)."""

import signal
from pathlib import Path

import numpy as np
import pytest
from helpers.agent_graph import ScriptedEnv, agent_params
from helpers.ppo_policy import random_net

from fish_core.policy_net import save_policy

ROOT = Path(__file__).resolve().parents[2]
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


def _spread_probe(path):
    """A one-layer policy whose logits are the observation's spread entries (std x, std y / 0.25)
    and 0: its probabilities on agent/policy say what spread the step saw (p0 / p2 = e^(obs[8]))."""
    from fish_core.rl_obs import obs_size
    w = np.zeros((5, obs_size(5)))
    w[0, 8] = w[1, 9] = 1.0
    return save_policy(path, [(w, np.zeros(5))], {'source': 'test: spread probe'})


def _seconds(stamp):
    return round(stamp.sec + 1e-9 * stamp.nanosec, 9)


def _step_of(probabilities):
    return int(probabilities.layout.dim[0].label.split()[1])


def _ibm_ppo_run(processes, node, name, policy, n_steps=30):
    """tools/graph sim (strict lockstep) on the individual-based school, the agent on ``policy``:
    ({step: AgentStep fields and stamp}, agent/policy messages, {stamp: school/spread vector}) heard
    by ``node`` until it has ``n_steps`` steps, their probabilities and the spreads of their stamps."""
    from geometry_msgs.msg import Vector3Stamped
    from helpers.graph import spin_until
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float32MultiArray

    from fish_core.agent_step import from_message
    from fish_msgs.msg import AgentStep
    steps, probs, spreads = {}, [], {}
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    late = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)   # the agent keeps its steps so
    subs = [node.create_subscription(AgentStep, '/agent/step', lambda m: steps.update(
                {m.step: dict(from_message(m), stamp=_seconds(m.header.stamp))}), late),
            node.create_subscription(Float32MultiArray, '/agent/policy', probs.append, qos),
            node.create_subscription(Vector3Stamped, '/school/spread',
                                     lambda m: spreads.update({_seconds(m.header.stamp): m.vector}), qos)]
    proc = processes.start([str(ROOT / 'tools' / 'graph'), 'sim', '--set', 'fish_sim.school_model=ibm',
                            '--set', 'fish_sim.n_fish=5', '--set', 'q_agent.policy=ppo',
                            '--set', f'q_agent.policy_file={policy}'], name=f'tools/graph {name}')
    try:
        def enough():
            heard = [m for m in probs if steps.get(_step_of(m), {}).get('stamp') in spreads]
            return len(steps) >= n_steps and len(heard) >= n_steps - 5
        assert spin_until(node, enough, timeout=150), proc.output[-3000:]
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.proc.wait(40) == 0, proc.output[-3000:]
        for sub in subs:
            node.destroy_subscription(sub)
    return steps, probs, spreads


@pytest.mark.graph
@pytest.mark.timeout(400)
def test_strict_lockstep_takes_the_ibm_schools_spread_of_each_boundary_the_same_in_every_run(processes,
                                                                                              rclpy_node,
                                                                                              tmp_path):
    """The agent (policy:=ppo) in the strict-lockstep sim graph on the individual-based school: each
    step's observation holds the spread fish_sim published with the step's stamp (sqrt of its
    variances), and two runs of the same seed take the same steps."""
    policy = _spread_probe(tmp_path / 'probe.npz')
    steps, probs, spreads = _ibm_ppo_run(processes, rclpy_node, 'a', policy)
    checked = 0
    for m in probs:
        if _step_of(m) not in steps:
            continue                      # its step published before this node heard agent/step
        s = steps[_step_of(m)]
        if s['stamp'] not in spreads:
            continue                      # published before this node heard the topic
        v = spreads[s['stamp']]
        p = np.array(m.data, dtype=np.float64)
        seen = 0.25 * np.log(p[:2] / p[2])
        np.testing.assert_allclose(seen, np.sqrt([v.x, v.y]), atol=2e-6)
        assert seen.min() > 0.005                            # five fish: not a point
        checked += 1
    assert checked >= 25, (checked, len(probs), len(spreads))
    again, _, _ = _ibm_ppo_run(processes, rclpy_node, 'b', policy)
    common = sorted(set(steps) & set(again))
    nan_free = [{k: None if v != v else v for k, v in steps[i].items()} for i in common]
    assert len(common) >= 30 and nan_free == [{k: None if v != v else v for k, v in again[i].items()}
                                              for i in common]
