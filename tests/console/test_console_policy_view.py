"""The console's view of a PPO policy (no ROS): the agent/policy message into the page's state, and
the policy file's view (checked on load: a hostile file is one error naming it)."""

import numpy as np
import pytest
from helpers.ppo_policy import random_net
from std_msgs.msg import Float32MultiArray, MultiArrayDimension

from fish_console.qtable import PolicyError, policy_view
from fish_console.state import ConsoleState
from fish_core.policy_net import save_policy


def test_agent_policy_goes_into_the_state_with_its_step():
    st = ConsoleState()
    msg = Float32MultiArray(data=[0.1, 0.2, 0.3, 0.25, 0.15])
    msg.layout.dim = [MultiArrayDimension(label='step 41', size=5, stride=5)]
    st.on_policy(msg)
    snap = st.snapshot()
    assert snap['policy'] == {'step': 41, 'probabilities': pytest.approx([0.1, 0.2, 0.3, 0.25, 0.15])}
    st.reset_tank('/tank2')
    assert st.snapshot()['policy'] is None


def test_policy_view_and_a_hostile_file(tmp_path):
    path = save_policy(tmp_path / 'p.npz', random_net(1).layers, {'source': 'test', 'seed': 1})
    view = policy_view(str(path))
    assert view['kind'] == 'ppo' and view['actions'] == [-2, -1, 0, 1, 2] and view['layers'] == [21, 8, 5]
    np.savez(tmp_path / 'bad.npz', w0=np.array([object()], dtype=object), meta=np.array('{}'))
    with pytest.raises(PolicyError, match='bad.npz'):
        policy_view(str(tmp_path / 'bad.npz'))
