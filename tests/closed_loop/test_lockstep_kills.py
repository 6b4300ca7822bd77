"""Strict lockstep through a SIGKILL of each participant at each point of its handshake.

The `sim` graph with its recorder runs a seed; `fish_node.killpoint` makes one process kill itself at
a named point of one boundary (after it published, after it was answered, before and after it saved
its state: fish_sim's README lists them), one point every KILL_GAP boundaries. The loop must always
move on, and where the restart loses no step (every participant but the agent, whose Q table goes
back to its checkpoint) the agent's steps must be the unfaulted run's, field for field.

The first case is the one an 8-hour soak met (issue 23): fish_sim killed right after it published a
boundary, before its state file said so; the respawned sim stood one boundary back, threw away the
display's and the recorder's answers to the boundary it had published (from their topics' history:
"answers a boundary not published yet") and waited for ever.
"""

import math
import os
import time

import pytest

from fishrig_tools import graph

SEED = 4
KILL_GAP = 8          # boundaries between two kills: each restart settles before the next one
FIRST = 6             # the first kill's boundary (s)
#: (process, point): the points with no step lost first, the agent's (its Q table goes back) last
LOSSLESS = [('fish_sim', 'published'), ('fish_sim', 'saving'), ('fish_sim', 'saved'),
            ('fish_sim', 'answered'),
            ('virtual_fish_display', 'saving'), ('virtual_fish_display', 'saved'),
            ('virtual_fish_display', 'published'), ('virtual_fish_display', 'answered'),
            ('record', 'saving'), ('record', 'saved'), ('record', 'published')]
AGENT = [('q_agent', 'saving'), ('q_agent', 'saved'), ('q_agent', 'published'), ('q_agent', 'answered')]
FIELDS = ('step', 'episode_step', 'mode', 'w_real', 'w_virtual', 'action', 'action_absolute', 'w_target',
          'x_target', 'y_target', 'reward', 'epsilon', 'learned', 'x_real', 'y_real', 'x_virtual',
          'y_virtual', 'q_max')


def plan(points):
    """FISHRIG_KILL_AT's text and the boundary of each kill: one every KILL_GAP boundaries."""
    at = [(who, point, FIRST + i * KILL_GAP) for i, (who, point) in enumerate(points)]
    return ','.join(f'{who}:{point}:{b}' for who, point, b in at), at


class Steps:
    """Every agent/step the test sees, by boundary (the first copy; later copies are resends)."""

    def __init__(self, node):
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        from fish_core import topics
        from fish_msgs.msg import AgentStep
        self.by_boundary = {}
        self.last_new = time.monotonic()
        node.create_subscription(AgentStep, topics.AGENT_STEP, self._on_step, QoSProfile(
            depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))

    def _on_step(self, msg):
        k = round(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
        if k not in self.by_boundary:
            self.by_boundary[k] = tuple(getattr(msg, f) for f in FIELDS)
            self.last_new = time.monotonic()

    @property
    def newest(self):
        return max(self.by_boundary, default=0)


def run_graph(node, tmp, until, kill_at='', stall=40.0, extra=None):
    """Run the sim graph (seed SEED, training; ``extra``: more overrides) until the agent stepped on
    boundary ``until``; returns the bag's steps [(boundary, fields)] in order and the graph's log lines.
    Fails when no new step came for ``stall`` wall s (the test's own subscriber follows the progress;
    the recorder is the record: a subscriber in this process may see a restarted agent late)."""
    import rclpy

    from fishrig_tools import bagio

    (tmp / 'marks').mkdir(parents=True)
    overrides = {'fish_sim.seed': SEED, 'q_agent.seed': SEED, 'q_agent.mode': 'train',
                 'q_agent.train_steps': 100000, 'q_agent.checkpoint_every': 5, 'q_agent.log_every': 0,
                 **(extra or {})}
    env = {'FISHRIG_KILL_AT': kill_at, 'FISHRIG_KILL_MARKS': str(tmp / 'marks')}
    lines = []
    steps = Steps(node)
    with graph.start_graph('sim', overrides=overrides, record_dir=tmp / 'bag', state_dir=tmp / 'state',
                           log=lines.append, env=env, supervision_overrides={'max_restarts': 50}) as g:
        while steps.newest < until:
            rclpy.spin_once(node, timeout_sec=0.1)
            dead = g.check()
            assert not dead, f'{dead[0].name} is down for good: {dead[0].report()}'
            if time.monotonic() - steps.last_new > stall:
                fired = sorted(p.name for p in (tmp / 'marks').iterdir())
                waits = [line for line in lines if 'waiting for' in line][-3:]
                pytest.fail(f'the loop stalled at boundary {steps.newest} (no new agent/step for '
                            f'{stall:g} s); kills done: {fired}\n' + '\n'.join(waits + lines[-40:]))
    bag = bagio.read_bag(tmp / 'bag', topics={'/agent/step'})
    return [(m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, tuple(getattr(m, f) for f in FIELDS))
            for _, m in bag.deserialize('/agent/step')], lines


def first_difference(expected, got, upto):
    for k in range(1, upto + 1):
        if k not in got:
            return f'boundary {k}: no step'
        a, b = expected[k], got[k]
        same = [x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y)) for x, y in zip(a, b)]
        if not all(same):
            diff = [f'{f}: {x!r} -> {y!r}' for f, x, y, ok in zip(FIELDS, a, b, same) if not ok]
            return f'boundary {k}: ' + '; '.join(diff)
    return None


@pytest.mark.timeout(60)
def test_a_kill_point_fires_once_at_its_boundary_and_nowhere_else(tmp_path):
    import signal
    import subprocess
    import sys
    code = ('from fish_node.killpoint import kill_point\n'
            "kill_point('fish_sim', 'saved', 11.0); kill_point('q_agent', 'saved', 12.0)\n"
            "kill_point('fish_sim', 'saved', 12.0); print('alive')")
    env = {**os.environ, 'FISHRIG_KILL_AT': 'fish_sim:saved:12', 'FISHRIG_KILL_MARKS': str(tmp_path)}
    first = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True)
    assert first.returncode == -signal.SIGKILL and 'alive' not in first.stdout
    assert [p.name for p in tmp_path.iterdir()] == ['fish_sim.saved.12']
    again = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True)
    assert again.returncode == 0 and 'alive' in again.stdout          # the respawned one goes on
    without = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                             env={k: v for k, v in os.environ.items() if not k.startswith('FISHRIG_KILL')})
    assert without.returncode == 0


@pytest.fixture(scope='module')
def reference(tmp_path_factory):
    import rclpy
    rclpy.init()
    node = rclpy.create_node('lockstep_kills_reference')
    try:
        end = FIRST + (len(LOSSLESS) + len(AGENT)) * KILL_GAP + KILL_GAP
        steps, _ = run_graph(node, tmp_path_factory.mktemp('reference'), end)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return {round(t): fields for t, fields in steps}


@pytest.mark.graph
@pytest.mark.timeout(900)
def test_every_participant_killed_at_every_point_of_the_handshake(reference, rclpy_node, tmp_path):
    kill_at, at = plan(LOSSLESS + AGENT)
    end = at[-1][2] + KILL_GAP
    recorded, lines = run_graph(rclpy_node, tmp_path, end, kill_at)
    fired = {p.name for p in (tmp_path / 'marks').iterdir()}
    assert fired == {f'{who}.{point}.{b}' for who, point, b in at}, 'a kill point was never reached'
    stamps = [t for t, _ in recorded]
    assert all(t == round(t) for t in stamps), 'a step off its boundary'
    twice = sorted({t for t in stamps if stamps.count(t) > 1})
    assert not twice, f'steps in the bag twice: {twice}'
    lost = sorted(set(range(1, end + 1)) - {round(t) for t in stamps})
    assert not lost, f'boundaries without a step in the bag: {lost}'
    # no step lost and none changed before the agent's first kill (from there on its Q table is its
    # last checkpoint's: other steps, but still one for every boundary)
    diff = first_difference(reference, {round(t): f for t, f in recorded}, at[len(LOSSLESS)][2] - 1)
    assert diff is None, diff


@pytest.mark.graph
@pytest.mark.timeout(600)
def test_the_individual_based_school_killed_at_every_point_comes_back_to_the_same_steps(rclpy_node, tmp_path):
    # fish_sim with school_model ibm: its state file holds every fish and the uniform source, so a sim
    # killed at any point of its handshake goes on with the unfaulted run's steps, field for field
    ibm = {'fish_sim.school_model': 'ibm', 'fish_sim.n_fish': 5}
    points = [(who, point) for who, point in LOSSLESS if who == 'fish_sim']
    kill_at, at = plan(points)
    end = at[-1][2] + KILL_GAP
    reference, _ = run_graph(rclpy_node, tmp_path / 'reference', end, extra=ibm)
    recorded, lines = run_graph(rclpy_node, tmp_path / 'killed', end, kill_at, extra=ibm)
    fired = {p.name for p in (tmp_path / 'killed' / 'marks').iterdir()}
    assert fired == {f'{who}.{point}.{b}' for who, point, b in at}, 'a kill point was never reached'
    stamps = [t for t, _ in recorded]
    assert sorted(set(stamps)) == stamps and {round(t) for t in stamps} >= set(range(1, end + 1))
    diff = first_difference({round(t): f for t, f in reference}, {round(t): f for t, f in recorded}, end)
    assert diff is None, diff
    assert any('resumed at sim time' in line for line in lines)
