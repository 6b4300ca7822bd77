"""virtual_fish_display as a separate process over real DDS, driven by a /clock this test owns."""

import math
import time

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, PointStamped
from helpers.graph import LARGE_IMAGES_ENV, spin_until
from rclpy.qos import qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image
from std_msgs.msg import Int8

from fish_msgs.msg import AgentStep

INV_TAU = 2.0


def stamp_s(stamp):
    return stamp.sec + stamp.nanosec * 1e-9


def t_msg(t):
    return Time(sec=int(t), nanosec=int(round((t - int(t)) * 1e9)))


class Rig:
    """The test's side of the display: clock, school, agent publishers and recorders."""

    def __init__(self, node):
        self.node = node
        self.clock_pub = node.create_publisher(Clock, '/clock', 10)
        self.action_pub = node.create_publisher(Int8, '/agent/action', 10)
        self.school_pub = node.create_publisher(PointStamped, '/school/centroid', 10)
        self.step_pub = node.create_publisher(AgentStep, '/agent/step', 10)
        self.virtual = []
        self.images = []
        node.create_subscription(PointStamped, '/virtual/centroid',
                                 lambda m: self.virtual.append((stamp_s(m.header.stamp), m.point.x,
                                                                m.point.y)),
                                 100)
        node.create_subscription(Image, '/display/image', self._on_image, qos_profile_sensor_data)
        self.t = 1.0

    def _on_image(self, m):
        self.images.append((stamp_s(m.header.stamp),
                            np.frombuffer(bytes(m.data), np.uint8).reshape(m.height, m.width, 3)))

    def tick(self, dt=0.1):
        self.t = round(self.t + dt, 9)
        self.clock_pub.publish(Clock(clock=t_msg(self.t)))

    def wait_virtual_at(self, t, timeout=10.0):
        assert spin_until(self.node, lambda: any(abs(s - t) < 1e-6 for s, _, _ in self.virtual), timeout), \
            f'no /virtual/centroid stamped {t}; got {self.virtual[-3:]}'

    def image_after(self, t, timeout=40.0):
        """(stamp, frame) of a /display/image stamped after t. Images are best effort (sensor-data
        QoS), so a lost frame is normal: tick the clock on until one arrives."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            got = [(s, img) for s, img in self.images if s > t + 1e-6]
            if got:
                return got[-1]
            if not spin_until(self.node, lambda: any(s > t + 1e-6 for s, _ in self.images), 0.5):
                self.tick()
        raise AssertionError(f'no /display/image stamped after {t}')

    def virtual_at(self, t):
        self.wait_virtual_at(t)
        return [(x, y) for s, x, y in self.virtual if abs(s - t) < 1e-6][-1]

    def run(self, seconds, dt=0.1):
        for _ in range(int(round(seconds / dt))):
            self.tick(dt)
            spin_until(self.node, lambda: False, 0.02)
        self.wait_virtual_at(self.t)

    def step(self, mode):
        m = AgentStep(mode=mode)
        m.header.stamp = t_msg(self.t)
        self.step_pub.publish(m)


@pytest.fixture
def display(processes, rclpy_node):
    proc = processes.ros2_run('virtual_fish_display', 'display_node', params=dict(
        output='headless', frame_rate=10.0, use_sim_time='true', inv_tau_virtual=INV_TAU,
        initial_x=0.5, initial_y=0.5), env=LARGE_IMAGES_ENV)
    proc.wait_for_output('virtual_fish_display ready')
    rig = Rig(rclpy_node)
    # keep ticking until the display is connected and publishing on our clock
    deadline = time.monotonic() + 20
    while not rig.virtual and time.monotonic() < deadline:
        rig.tick()
        spin_until(rclpy_node, lambda: bool(rig.virtual), 0.1)
    assert rig.virtual, proc.output
    return rig


def test_action_moves_the_group_by_the_lag_law_and_no_stimulus_hides_it(display):
    rig = display
    rig.school_pub.publish(PointStamped(point=Point(x=0.2, y=0.3)))
    rig.tick()
    rig.wait_virtual_at(rig.t)
    t_a = rig.t
    x0, y0 = [(x, y) for s, x, y in rig.virtual if abs(s - t_a) < 1e-6][-1]
    assert (x0, y0) == pytest.approx((0.5, 0.5))
    rig.action_pub.publish(Int8(data=2))             # cell 5 + 2 -> cell 7: x 0.75, y of the school 0.3
    spin_until(rig.node, lambda: False, 0.5)         # delivered while the clock stands at t_a
    rig.run(2.0)
    after = [(s, x, y) for s, x, y in rig.virtual if s > t_a + 1e-6]
    assert len(after) >= 15
    for s, x, y in after:
        f = math.exp(-INV_TAU * (s - t_a))
        assert x == pytest.approx(0.75 + (x0 - 0.75) * f, abs=1e-9), (s, x)
        assert y == pytest.approx(0.3 + (y0 - 0.3) * f, abs=1e-9), (s, y)

    # headless frame: the fish are drawn around the group's display position (default calibration:
    # e = 1366, g = 768, f = h = 0), and nowhere far from it
    t_img, img = rig.image_after(rig.t - 0.5)
    x, y = rig.virtual_at(t_img)
    bg = img[0, 0]
    ys, xs = np.nonzero(np.any(img != bg, axis=2))
    assert len(xs) > 2000
    assert abs(xs.mean() - x * 1366) < 40 and abs(ys.mean() - y * 768) < 40
    assert xs.min() > x * 1366 - 0.25 * 1366 and xs.max() < x * 1366 + 0.25 * 1366

    # no_stimulus: background only, and no /virtual/centroid at all (no virtual fish exist)
    rig.step('no_stimulus')
    spin_until(rig.node, lambda: False, 0.5)
    # an action that arrives after the no_stimulus step (queued during a stall) does not show the
    # group: the newest step by stamp decides
    rig.action_pub.publish(Int8(data=1))
    spin_until(rig.node, lambda: False, 0.3)
    t_hide = rig.t
    for _ in range(10):
        rig.tick()
        spin_until(rig.node, lambda: False, 0.03)
    _, img = rig.image_after(t_hide + 0.2)
    assert (img == img[0, 0]).all() and tuple(img[0, 0]) == tuple(bg)
    spin_until(rig.node, lambda: False, 0.5)
    assert not [s for s, _, _ in rig.virtual if s > t_hide + 1e-6]

    # a stimulus mode again: the group is back where it was and moves on
    rig.tick()
    rig.step('learned')
    spin_until(rig.node, lambda: False, 0.3)
    rig.run(0.5)
    assert [s for s, _, _ in rig.virtual if s > t_hide + 1e-6]


@pytest.mark.parametrize('params, expect', [
    (dict(inv_tau_virtual=0.0), 'inv_tau_virtual'),
    (dict(output='projector'), 'output'),
    (dict(stimulus='ghosts'), 'stimulus'),
    (dict(output='headless', calibration='/nonexistent/cal.yaml'), 'calibration'),
    (dict(num_cells=1), 'num_cells'),
    (dict(frame_rate='fast'), 'frame_rate'),
    (dict(output='window', monitor=7), 'monitor'),          # SDL's dummy driver has one display
    (dict(output='headless', stimulus='fish', sprite='/nonexistent.png'), 'sprite'),
])
def test_bad_parameters_are_refused_at_start(processes, params, expect):
    proc = processes.ros2_run('virtual_fish_display', 'display_node', params={'output': 'none', **params})
    rc = proc.proc.wait(30)
    assert rc == 2
    assert f'bad parameter {expect}' in proc.output, proc.output
    assert 'Traceback' not in proc.output


def test_window_output_runs_on_sdl_dummy_and_stops_cleanly(processes, rclpy_node):
    proc = processes.ros2_run('virtual_fish_display', 'display_node', params=dict(
        output='window', frame_rate=20.0, stimulus='dots'), env={'SDL_VIDEODRIVER': 'dummy'})
    proc.wait_for_output('virtual_fish_display ready')
    got = []
    rclpy_node.create_subscription(PointStamped, '/virtual/centroid', got.append, 10)
    assert spin_until(rclpy_node, lambda: len(got) >= 5, 20), proc.output
    assert (got[-1].point.x, got[-1].point.y) == (0.5, 0.5)
    assert proc.stop() == 0, proc.output                 # SIGINT: a normal stop, no traceback
    assert 'Traceback' not in proc.output
