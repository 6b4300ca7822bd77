"""fish_sim as separate processes over real DDS: the /clock it publishes, seeded output, (no) reaction,
lockstep. Rates are benchmarks (bench/closed_loop_rates.py), not assertions here."""

import time

import pytest
from geometry_msgs.msg import Point, PointStamped
from helpers.graph import spin_until
from rosgraph_msgs.msg import Clock

SPEEDUP = 20.0


def stamp_s(stamp):
    return stamp.sec + stamp.nanosec * 1e-9


def start_sim(processes, name, seed, speedup=SPEEDUP, **params):
    """A sim publishing its own /clock, with all its topics remapped under /<name>/."""
    cmd_params = dict(publish_clock='true', speedup=speedup, seed=seed, **params)
    args = ['--ros-args', '-r', f'__node:={name}']
    for topic in ('clock', 'school/centroid', 'virtual/centroid'):
        args += ['-r', f'/{topic}:=/{name}/{topic}']
    for k, v in cmd_params.items():
        args += ['-p', f'{k}:={v}']
    return processes.start(['ros2', 'run', 'fish_sim', 'sim_node', *args], name=name)


class Listener:
    def __init__(self, node, name):
        self.clock = []        # (wall receipt, sim time)
        self.centroids = {}    # stamp -> (x, y)
        node.create_subscription(Clock, f'/{name}/clock',
                                 lambda m: self.clock.append((time.monotonic(), stamp_s(m.clock))), 100)
        node.create_subscription(PointStamped, f'/{name}/school/centroid', self._on, 100)

    def _on(self, m):
        self.centroids[round(stamp_s(m.header.stamp), 6)] = (m.point.x, m.point.y)


def test_clock_speedup_stamps_range_and_seeded_reproducibility(processes, rclpy_node):
    sims = {'sim_a': 7, 'sim_b': 7, 'sim_c': 8}
    lis = {name: Listener(rclpy_node, name) for name in sims}      # listening before the sims start
    for name, seed in sims.items():
        start_sim(processes, name, seed)
    a, b, c = (lis[n] for n in sims)
    # each sim's time starts at 0 when it starts: wait until the stamp ranges overlap enough
    assert spin_until(rclpy_node, lambda: min(len(set(a.centroids) & set(b.centroids)),
                                              len(set(a.centroids) & set(c.centroids))) > 150, 40)

    # the speed-up itself is a rate: bench/closed_loop_rates.py measures it; here only what must hold
    # whatever the machine's load: the clock advances, in order, by whole ticks
    # sim time steps by exactly 1/rate and every centroid is stamped with a /clock time
    times = [s for _, s in a.clock]
    steps = [round((t1 - t0) * 10, 6) for t0, t1 in zip(times, times[1:])]
    assert all(k >= 1 and k == int(k) for k in steps), steps      # (this listener may miss a few)
    # most gaps are one tick: a sim that skipped ticks would show none. Not 90 %: the clock's writer keeps
    # 10 samples, and a listener busy with three sims' 1200 msg/s on a loaded machine lost 15 % (CI)
    assert steps.count(1.0) > 0.5 * len(steps), steps
    assert all(abs(t * 10 - round(t * 10)) < 1e-6 for t in a.centroids)

    for lst in (a, b, c):
        assert all(0.0 <= x <= 1.0 and 0.0 <= y <= 1.0 for x, y in lst.centroids.values())
    common = sorted(set(a.centroids) & set(b.centroids))
    assert len(common) > 100
    assert all(a.centroids[t] == b.centroids[t] for t in common)            # same seed: same school
    common_c = sorted(set(a.centroids) & set(c.centroids))
    assert sum(a.centroids[t] != c.centroids[t] for t in common_c) > 0.9 * len(common_c)


def test_school_reacts_to_a_fresh_virtual_group_and_not_to_a_stale_one(processes, rclpy_node):
    start_sim(processes, 'sim_r', 3, speedup=5.0, p_ignore=0.0, theta=2.0,
              virtual_timeout=1.0).wait_for_output('fish_sim ready')
    lis = Listener(rclpy_node, 'sim_r')
    pub = rclpy_node.create_publisher(PointStamped, '/sim_r/virtual/centroid', 10)
    target = (0.85, 0.15)

    def feed(seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            pub.publish(PointStamped(point=Point(x=target[0], y=target[1])))
            spin_until(rclpy_node, lambda: False, 0.04)

    assert spin_until(rclpy_node, lambda: len(lis.centroids) > 5, 20)
    feed(2.5)                                      # ~12 sim s of a virtual group that is always heeded
    last = lis.centroids[max(lis.centroids)]
    assert abs(last[0] - target[0]) < 0.03 and abs(last[1] - target[1]) < 0.03, last
    t_stop = max(lis.centroids)
    spin_until(rclpy_node, lambda: max(lis.centroids) > t_stop + 25.0, 15)  # no virtual any more
    later = [p for t, p in lis.centroids.items() if t > t_stop + 1.5]
    assert len(later) > 100
    dist = max(max(abs(x - target[0]), abs(y - target[1])) for x, y in later)
    assert dist > 0.05, 'the school kept tracking a virtual group that no longer exists'


def test_lockstep_holds_the_clock_for_a_slow_agent_and_runs_free_without_one(processes, rclpy_node):
    # A stand-in agent that needs 60 ms wall per step; fish_sim at 100x with lockstep. Causality, not
    # rates: sim time may run at most lockstep_slack (0.2 s) and one tick past a boundary whose step
    # has not been published yet, so every /clock this process receives is at most
    # (last answered boundary + 1) + 0.2 + 0.1; and no boundary is skipped.
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    import fish_msgs.msg
    name = 'sim_lock'
    lis = Listener(rclpy_node, name)
    pub = rclpy_node.create_publisher(fish_msgs.msg.AgentStep, f'/{name}/agent/step',
                                      QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    answered = []
    ahead = []          # (sim time of a /clock receipt, last boundary answered before it)

    def on_centroid(m):
        t = stamp_s(m.header.stamp)
        k = int(t + 1e-9)
        if not answered or k > answered[-1][0]:
            time.sleep(0.06)                            # the slow agent
            step = fish_msgs.msg.AgentStep()
            step.header.stamp = m.header.stamp
            pub.publish(step)
            answered.append((k, t))
    rclpy_node.create_subscription(PointStamped, f'/{name}/school/centroid', on_centroid, 100)
    rclpy_node.create_subscription(Clock, f'/{name}/clock', lambda m: ahead.append(
        (stamp_s(m.clock), answered[-1][0] if answered else None)), 100)

    args = ['--ros-args', '-r', f'__node:={name}']
    for topic in ('clock', 'school/centroid', 'virtual/centroid', 'agent/step'):
        args += ['-r', f'/{topic}:=/{name}/{topic}']
    for k, v in dict(publish_clock='true', speedup=100.0, seed=1, lockstep='true',
                     lockstep_timeout=2.0).items():
        args += ['-p', f'{k}:={v}']
    sim = processes.start(['ros2', 'run', 'fish_sim', 'sim_node', *args], name=name)
    sim.wait_for_output('lockstep', timeout=30)
    assert spin_until(rclpy_node, lambda: len(answered) >= 8, 60), sim.output
    held = [(t, k) for t, k in ahead if k is not None]
    assert held and all(t <= k + 1 + 0.2 + 0.1 + 1e-6 for t, k in held), \
        [(t, k) for t, k in held if t > k + 1.3 + 1e-6][:5]
    ks = [k for k, _ in answered]
    assert ks == list(range(ks[0], ks[0] + len(ks))), ks          # every boundary got its step
    assert all(t == pytest.approx(k, abs=1e-6) for k, t in answered[1:])   # on the boundary frame itself
    assert 'Traceback' not in sim.output

    # the agent goes away: after 3 timeouts (2 s each) the clock runs free, past boundaries nobody answers
    rclpy_node.destroy_publisher(pub)
    answered.append((10 ** 9, 0.0))                     # stop answering
    sim.wait_for_output('the clock runs free', timeout=30)
    t0 = lis.clock[-1][1]
    assert spin_until(rclpy_node, lambda: lis.clock[-1][1] > t0 + 10.0, 30), sim.output


def test_lockstep_needs_publish_clock(processes):
    proc = processes.ros2_run('fish_sim', 'sim_node', params={'lockstep': True})
    assert proc.proc.wait(30) == 2
    assert 'bad parameter lockstep' in proc.output and 'Traceback' not in proc.output


@pytest.mark.parametrize('params, expect', [
    (dict(p_ignore=1.5), 'p_ignore'),
    (dict(dt_max=0.0), 'dt_max'),
    (dict(theta=-0.1), 'theta'),
    (dict(inv_tau_real='x'), 'inv_tau_real'),
    (dict(rate=0.0), 'rate'),
    (dict(output='hologram'), 'output'),
])
def test_bad_parameters_are_refused_at_start(processes, params, expect):
    proc = processes.ros2_run('fish_sim', 'sim_node', params=params)
    rc = proc.proc.wait(30)
    assert rc == 2
    assert f'bad parameter {expect}' in proc.output, proc.output
    assert 'Traceback' not in proc.output
