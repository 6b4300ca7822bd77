"""Graph tests: the q_agent node as a separate `ros2 run` process over real DDS, driven by a scripted
environment (sim time under the test's control)."""

import math
import signal

import numpy as np
import pytest
from helpers.agent_graph import ScriptedEnv, agent_params

pytestmark = pytest.mark.timeout(120)


def clip(v, lo, hi):
    return min(max(v, lo), hi)


def start_agent(processes, **params):
    proc = processes.ros2_run('q_agent', 'agent_node', params=agent_params(**params))
    proc.wait_for_output('q_agent ready', timeout=30)
    return proc


def kill_and_respawn(processes, agent, env, params, frames_while_down=0.0):
    """SIGKILL the agent, start it again with the same parameters (a supervisor's respawn), and return
    it with the steps of its first seconds (the killed agent's endpoints linger in discovery for a
    while: frames are sent until the new one answers)."""
    agent.send_signal(signal.SIGKILL)
    agent.proc.wait(10)
    if frames_while_down:
        env.run(frames_while_down, centroid=True)       # frames nobody steps on
    agent2 = start_agent(processes, **params)
    assert 'resumed: run 1 of this checkpoint' in agent2.output
    for _ in range(40):
        after = env.run(1.0)
        if after:
            break
    return agent2, after + env.run(3.0)


def test_each_mode_publishes_what_it_defines_and_switches_take_effect_next_step(processes, rclpy_node,
                                                                                tmp_path):
    from fish_core.learner import save_q
    q = np.zeros((10, 10, 5))
    q[:, :, 1] = 1.0                                   # greedy action: dw = -1 everywhere
    save_q(tmp_path / 'q.npz', q, {'note': 'test'})
    start_agent(processes, mode='stay_at_edge', direction=1, q_table=str(tmp_path / 'q.npz'), train_steps=20)
    env = ScriptedEnv(rclpy_node)
    env.wait_connected()
    env.run(1.0)                                        # first step(s)

    def phase(mode, direction, seconds=6.0):
        res = env.set_mode(mode, direction)
        assert res.success, res.message
        a0 = len(env.actions)
        steps = env.run(seconds, wall_per_frame=0.03)      # 3x: a loaded machine's agent keeps up
        assert len(steps) >= seconds - 1, f'{mode}: only {len(steps)} steps'
        return steps, env.actions[a0:]

    steps, actions = phase('stay_at_edge', -1)
    assert steps[0].mode == 'stay_at_edge' and steps[0].direction == -1      # effective on the next step
    assert all(s.action == 2 and s.action_absolute == -2 for s in steps)
    assert actions == [-2] * len(steps)
    for s in steps:
        assert s.w_target == clip(s.w_virtual + 2, 0, 9)
        assert s.reward == pytest.approx(2 * (0.5 - s.x_real), abs=1e-6)
        assert s.x_target == pytest.approx(1 - (s.w_target + 0.5) / 10)      # mirrored frame, left
        assert s.y_target == pytest.approx(s.y_real)
        assert not math.isnan(s.x_virtual)

    steps, actions = phase('heuristic', 1)
    assert steps[0].mode == 'heuristic' and steps[0].direction == 1 and steps[0].episode_step == 0
    for s in steps:
        assert s.action == clip(s.w_real + 3 - s.w_virtual, -2, 2)
    assert actions == [s.action_absolute for s in steps] == [s.action for s in steps]

    steps, actions = phase('learned', -1)
    assert all(s.action == -1 and s.action_absolute == 1 and s.q_max == 1.0 for s in steps)
    assert actions == [1] * len(steps)

    steps, actions = phase('random', 1, seconds=25.0)
    assert set(actions) <= {-2, -1, 0, 1, 2} and len(set(actions)) >= 3

    steps, actions = phase('no_stimulus', -1)
    assert actions == []                                # nothing goes to the display
    for s in steps:
        assert s.mode == 'no_stimulus' and s.w_virtual == -1 and s.w_target == -1
        assert math.isnan(s.x_target) and math.isnan(s.x_virtual) and not s.learned
        assert s.reward == pytest.approx(2 * (0.5 - s.x_real), abs=1e-6)
    assert len(env.rewards) == len(env.steps)

    steps, actions = phase('train', 1, seconds=12.0)
    eps = [s.epsilon for s in steps]
    assert eps[0] == pytest.approx(1.0) and all(a > b for a, b in zip(eps, eps[1:]) if a > 0)
    assert not steps[0].learned and all(s.learned for s in steps[1:])
    assert len(actions) == len(steps)

    bad = env.set_mode('flying', 0)
    assert not bad.success and 'mode' in bad.message
    assert [s.step for s in env.steps] == list(range(len(env.steps)))


def test_direction_parameter_and_auto_switch(processes, rclpy_node):
    start_agent(processes, mode='stay_at_edge', direction=1, switch_every=4)
    env = ScriptedEnv(rclpy_node)
    env.wait_connected()
    # 3x sim time, and more of it until 8 steps came: a loaded machine's agent misses boundaries
    steps = env.run(9.0, wall_per_frame=0.03)
    for _ in range(10):
        if len(steps) >= 8:
            break
        steps += env.run(1.0, wall_per_frame=0.03)
    dirs = [s.direction for s in steps]
    assert dirs[:8] == [1, 1, 1, 1, -1, -1, -1, -1]
    results = env.set_params(direction=0)
    assert not results[0].successful and 'direction' in results[0].reason
    results = env.set_params(direction=-1, mode='learned')
    assert all(r.successful for r in results)
    s = env.run(1.0)[0]
    assert (s.mode, s.direction, s.episode_step) == ('learned', -1, 0)
    results = env.set_params(mode='teleport')
    assert not results[0].successful


def test_checkpoint_survives_kill_9_and_is_reloaded(processes, rclpy_node, tmp_path):
    from fish_core.learner import load_q
    ck = tmp_path / 'ck.npz'
    agent = start_agent(processes, mode='train', train_steps=500, checkpoint=str(ck), checkpoint_every=5)
    env = ScriptedEnv(rclpy_node)
    env.wait_connected()
    steps = env.run(23.0)
    for _ in range(20):                                 # a loaded machine's agent misses a boundary or two
        if len(steps) >= 20:
            break
        steps += env.run(1.0)
    assert len(steps) >= 20
    q1, meta1 = load_q(ck, (10, 10, 5))                 # written every 5 steps
    assert meta1['train_steps_done'] >= 15 and np.any(q1 != 0)
    agent.send_signal(signal.SIGKILL)
    agent.proc.wait(10)
    assert agent.proc.returncode == -signal.SIGKILL
    q2, meta2 = load_q(ck, (10, 10, 5))                 # a complete, valid table is still there
    assert np.array_equal(q1, q2)
    # the checkpoint and the run state of the last step, no temp file left behind
    assert sorted(p.name for p in tmp_path.iterdir()) == ['ck.npz', 'ck.npz.state.json']
    agent2 = start_agent(processes, mode='learned', train_steps=500, q_table=str(ck), checkpoint=str(ck),
                         resume=False)
    assert f'Q from {ck}' in agent2.output and f'(done {meta2["train_steps_done"]})' in agent2.output
    env.wait_connected()
    # the killed agent's endpoints linger in discovery for a while: run until the new one answers
    for _ in range(40):
        if env.run(1.0):
            break
    s = env.run(3.0)
    assert s and all(x.mode == 'learned' for x in s)
    # greedy on the reloaded table (ties in untouched states are random, so check a visited state)
    for x in s:
        row = q2[x.w_real, x.w_virtual]
        assert row[x.action + 2] == row.max()
    assert agent2.stop() == 0
    q3, _ = load_q(ck, (10, 10, 5))
    assert np.array_equal(q3, q2)                        # learned mode does not change Q


def test_a_killed_agent_comes_back_where_it_was(processes, rclpy_node, tmp_path):
    # the same command line again (a supervisor's respawn): Q, epsilon schedule, mode, direction,
    # phase and counters from the checkpoint and its run state; no Q update spans the gap; the
    # boundaries lost while it was down are counted
    from fish_core.learner import load_q
    ck = tmp_path / 'ck.npz'
    params = dict(mode='train', train_steps=500, checkpoint=str(ck), checkpoint_every=5, switch_every=7)
    agent = start_agent(processes, **params)
    env = ScriptedEnv(rclpy_node)
    env.wait_connected()
    env.set_mode('random', -1)                          # a phase of the run: random, guiding left
    before = env.run(14.0)
    assert before and before[-1].mode == 'random'
    last = before[-1]
    agent2, after = kill_and_respawn(processes, agent, env, params, frames_while_down=3.0)
    first = after[0]
    assert first.mode == 'random' and first.step == last.step + 1            # the run goes on
    assert first.episode_step == last.episode_step + 1
    assert not first.learned                                                 # nothing learned across the gap
    assert 'lost to the gap' in agent2.output
    assert agent2.stop() == 0
    _, meta = load_q(ck, (10, 10, 5))                  # written on shutdown: the second incarnation's
    assert meta['run_state']['restarts'] == 1 and meta['run_state']['mode'] == 'random'


def test_an_agent_killed_after_a_mode_request_and_before_its_first_step_comes_back_with_it(
        processes, rclpy_node, tmp_path):
    # a protocol's first phase: the mode request is taken, the agent dies before it has stepped (no
    # periodic checkpoint yet); the respawned agent must still start the phase, or the protocol waits
    ck = tmp_path / 'ck.npz'
    params = dict(mode='no_stimulus', train_steps=500, checkpoint=str(ck), checkpoint_every=100)
    agent = start_agent(processes, **params)
    env = ScriptedEnv(rclpy_node)
    env.wait_connected()
    assert env.set_mode('train', -1).success
    agent2, after = kill_and_respawn(processes, agent, env, params)
    assert after and after[0].mode == 'train' and after[0].direction == -1 and after[0].episode_step == 0
    assert {s.mode for s in after} == {'train'}
    assert agent2.stop() == 0


def test_silent_centroid_source_pauses_and_resumes(processes, rclpy_node):
    agent = start_agent(processes, mode='train', train_steps=1000)
    env = ScriptedEnv(rclpy_node)
    env.wait_connected()
    before = env.run(5.0)
    a0 = len(env.actions)
    gap = env.run(4.0, centroid=False)                  # clock runs, no centroid: boundaries missed
    assert gap == [] and len(env.actions) == a0
    agent.wait_for_output('no fresh /school/centroid', timeout=10)
    env.spin(2.6)                                       # sim completely silent (no clock either)
    agent.wait_for_output('wall time', timeout=5)
    after = env.run(4.0)
    assert len(after) >= 3 and agent.proc.poll() is None
    assert not after[0].learned and all(s.learned for s in after[1:])
    assert after[0].step == before[-1].step + 1          # step counts only steps taken
    agent.wait_for_output('resuming', timeout=5)


@pytest.mark.parametrize('params,needle', [
    ({'direction': 0}, 'direction'),
    ({'gamma': 1.5}, 'gamma'),
    ({'mode': 'fly'}, 'mode'),
    ({'train_steps': 'many'}, 'train_steps'),
    ({'virtual_state_source': 'psychic'}, 'virtual_state_source'),
    ({'stale_timeout': 2.0}, 'stale_timeout'),
    ({'q_table': '/nonexistent/q.npz'}, 'q_table'),
])
def test_bad_parameters_refused_at_start(processes, params, needle):
    proc = processes.ros2_run('q_agent', 'agent_node', params=params)
    code = proc.proc.wait(30)
    proc.stop()
    assert code != 0
    assert needle in proc.output and 'Traceback' not in proc.output, proc.output


def test_corrupt_q_table_refused_and_left_untouched(processes, tmp_path):
    bad = tmp_path / 'q.npz'
    bad.write_bytes(b'PK\x03\x04garbage')
    proc = processes.ros2_run('q_agent', 'agent_node', params={'q_table': str(bad), 'checkpoint': str(bad)})
    assert proc.proc.wait(30) != 0
    proc.stop()
    assert 'corrupt' in proc.output and bad.read_bytes() == b'PK\x03\x04garbage'
