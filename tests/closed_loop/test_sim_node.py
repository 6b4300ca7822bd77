"""fish_sim as separate processes over real DDS: /clock speed-up, seeded output, (no) reaction."""

import time

import pytest
from geometry_msgs.msg import Point, PointStamped
from graph_helpers import spin_until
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

    # /clock: never faster than asked; not far slower either (the machine is shared, so loosely)
    (w0, s0), (w1, s1) = a.clock[5], a.clock[-1]
    ratio = (s1 - s0) / (w1 - w0)
    assert 0.3 * SPEEDUP < ratio < 1.15 * SPEEDUP, ratio
    # sim time steps by exactly 1/rate and every centroid is stamped with a /clock time
    times = [s for _, s in a.clock]
    steps = [round((t1 - t0) * 10, 6) for t0, t1 in zip(times, times[1:])]
    assert all(k >= 1 and k == int(k) for k in steps), steps      # (this listener may miss a few)
    assert steps.count(1.0) > 0.9 * len(steps)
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
    assert rc != 0
    assert f'bad parameter {expect}' in proc.output, proc.output
    assert 'Traceback' not in proc.output
