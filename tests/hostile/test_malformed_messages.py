"""Graph tests: every node fed malformed messages over real DDS, from this test's rclpy node.

Each node must survive (still running afterwards), keep doing its job (a good message after the bad
ones gives the right result), log a throttled warning naming what was wrong (one line per topic and
kind of problem, however many such messages arrive: fish_node.InputGuard), and never print a
traceback. The tracker gets images with wrong encodings, sizes that do not match the data, enormous
and zero dimensions; the agent centroids with NaN, infinite and out-of-viewport coordinates and
stamps far in the future or negative; the display out-of-range actions, AgentSteps with unknown
modes and NaN targets, NaN school centroids; fish_sim NaN/inf virtual centroids and agent steps from
the future; and a strict-lockstep loop (sim + display + agent) VirtualMotion laws with NaN/inf
fields, lockstep/done from unknown participants and answers stamped far in the future.
"""

import math
import time

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped
from helpers.agent_graph import ScriptedEnv, agent_params
from helpers.graph import LARGE_IMAGES_ENV, spin_until
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image
from std_msgs.msg import Int8

from fish_msgs.msg import AgentStep, LockstepDone, VirtualMotion

pytestmark = [pytest.mark.graph, pytest.mark.timeout(180)]

RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
HANDSHAKE = QoSProfile(
    depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
FAR_FUTURE = 2**31 - 1  # the largest builtin_interfaces/Time sec: year 2038
FAR_PAST = -(2**31)


def stamp(t):
    sec = math.floor(t)
    return Time(sec=int(sec), nanosec=int(round((t - sec) * 1e9)) % 10**9)


def point(x, y, t=None, sec=None):
    m = PointStamped()
    m.header.frame_id = 'viewport'
    m.header.stamp = Time(sec=sec, nanosec=0) if sec is not None else stamp(t)
    m.point.x, m.point.y = float(x), float(y)
    return m


def warnings(proc, topic, needle=''):
    """Warning lines of ``proc`` about malformed input on ``topic`` that contain ``needle``."""
    return [
        line
        for line in proc.output.splitlines()
        if '[WARN]' in line and f'{topic}: ' in line and needle in line
    ]


def wait_warned(proc, topic, needles, timeout=20.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        missing = [n for n in needles if not warnings(proc, topic, n)]
        if not missing:
            return
        assert proc.proc.poll() is None, f'{proc.name} died:\n{proc.output[-3000:]}'
        time.sleep(0.1)
    raise AssertionError(f'{proc.name} never warned about {missing} on {topic}:\n{proc.output[-3000:]}')


def assert_survived(proc):
    assert proc.proc.poll() is None, f'{proc.name} died:\n{proc.output[-3000:]}'
    assert 'Traceback' not in proc.output, proc.output[-3000:]


def spin(node, seconds):
    spin_until(node, lambda: False, seconds)


# --- the tracker ---------------------------------------------------------------------------------
def image(width, height, step, encoding, data, sec=5):
    m = Image()
    m.header.stamp = Time(sec=sec, nanosec=0)
    m.header.frame_id = 'camera'
    m.width, m.height, m.step, m.encoding = width, height, step, encoding
    m.data = bytes(data)
    return m


def test_tracker_survives_malformed_images_and_still_tracks(processes, rclpy_node, tmp_path):
    from fish_core.image import fill_image
    from fish_vision.background import save_background

    w, h = 64, 54
    background = np.full((h, w, 3), 200, np.uint8)
    save_background(tmp_path / 'background.png', background)
    proc = processes.ros2_run(
        'fish_tracker',
        'tracker_node',
        params={
            'background_file': str(tmp_path / 'background.png'),
            'opening_iterations': 0,
            'diagnostics_period': 3600.0,
        },
    )  # one warning per kind for the whole test
    proc.wait_for_output('tracker ready', timeout=30)
    got = []
    rclpy_node.create_subscription(PointStamped, '/school/centroid', got.append, RELIABLE)
    pub = rclpy_node.create_publisher(Image, '/camera/image_raw', qos_profile_sensor_data)
    assert spin_until(rclpy_node, lambda: pub.get_subscription_count() >= 1, 20)

    good = background.copy()
    good[20:30, 40:48] = 30  # a dark school: centroid (43.5, 24.5) px
    raw = bytes(good.tobytes())
    bad = {  # the warning's words -> malformed images
        'unsupported encoding': [image(w, h, 3 * w, enc, raw) for enc in ('mono8', 'bgra8', '', '16UC3')],
        'too short': [
            image(w, h, 3 * w, 'bgr8', raw[:100]),  # size > data
            image(2**30, 2**31, 2**32 - 1, 'bgr8', raw),  # 2^61 pixels claimed
            image(2**30, 4, 2**32 - 1, 'rgb8', raw),
        ],
        'shorter than a row': [image(2**32 - 1, 2**32 - 1, 3 * w, 'bgr8', raw), image(w, h, 10, 'bgr8', raw)],
        'empty image': [
            image(0, 0, 0, 'bgr8', b''),
            image(w, 0, 3 * w, 'bgr8', raw),
            image(w, h, 3 * w, 'bgr8', b''),
        ],
        'but the background is': [fill_image(Image(), np.zeros((10, 12, 3), np.uint8))],
    }
    sent = 0
    for _ in range(5):  # best effort: send again what has not been seen yet
        for needle, msgs in bad.items():
            if warnings(proc, 'camera/image_raw', needle):
                continue
            for _ in range(3):
                for m in msgs:
                    pub.publish(m)
                    sent += 1
                    spin(rclpy_node, 0.02)
        spin(rclpy_node, 0.5)
        if all(warnings(proc, 'camera/image_raw', n) for n in bad):
            break
    wait_warned(proc, 'camera/image_raw', list(bad))
    for needle in bad:  # throttled: one line per kind although each came 3+ times
        assert len(warnings(proc, 'camera/image_raw', needle)) == 1, proc.output
    assert len(warnings(proc, 'camera/image_raw')) < sent

    ok = fill_image(Image(), good)
    ok.header.stamp = Time(sec=7, nanosec=0)
    assert spin_until(
        rclpy_node,
        lambda: (pub.publish(ok), spin(rclpy_node, 0.1), any(m.header.stamp.sec == 7 for m in got))[-1],
        20,
    ), proc.output
    m = [m for m in got if m.header.stamp.sec == 7][0]
    assert (m.point.x, m.point.y) == pytest.approx((43.5 / w, 24.5 / h), abs=1e-9)
    assert not [m for m in got if m.header.stamp.sec == 5]  # no bad frame produced a centroid
    assert_survived(proc)


# --- the agent -------------------------------------------------------------------------------------
def test_agent_ignores_malformed_centroids_and_keeps_stepping(processes, rclpy_node):
    proc = processes.ros2_run('q_agent', 'agent_node', params=agent_params(mode='learned'))
    proc.wait_for_output('q_agent ready', timeout=30)
    env = ScriptedEnv(rclpy_node)
    env.wait_connected()
    before = env.run(4.0)
    assert before, proc.output
    t = env.t  # the clock stands here while the bad messages arrive
    bad_school = [
        point(math.nan, math.nan, t),
        point(math.inf, 0.4, t),
        point(0.5, -math.inf, t),
        point(1e300, 0.4, t),
        point(-5.0, 0.4, t),
        point(0.5, 7.0, t),
        point(0.5, 0.4, sec=FAR_FUTURE),
        point(0.5, 0.4, sec=FAR_PAST),
    ]
    bad_virtual = [
        point(math.inf, 0.5, t),
        point(0.5, math.nan, t),
        point(3.0, 0.5, t),
        point(0.5, 0.5, sec=FAR_FUTURE),
    ]
    for _ in range(3):
        for m in bad_school:
            env.pub_school.publish(m)
        for m in bad_virtual:
            env.pub_virtual.publish(m)
        spin(rclpy_node, 0.1)
    wait_warned(
        proc,
        'school/centroid',
        ['is NaN', 'is infinite', 'outside the viewport', 'ahead of the clock', 'invalid stamp'],
    )
    wait_warned(
        proc, 'virtual/centroid', ['is infinite', 'is NaN', 'outside the viewport', 'ahead of the clock']
    )
    assert len(warnings(proc, 'school/centroid', 'outside the viewport')) == 1  # throttled (3 x 3 sent)

    after = env.run(6.0)
    assert len(after) >= 5, proc.output[-3000:]
    secs = [m.header.stamp.sec for m in after]
    assert secs == list(range(secs[0], secs[0] + len(secs))), secs  # one step per boundary, none missed
    for m in after:
        ts = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
        assert m.x_real == pytest.approx(env.x_of(ts), abs=1e-9) and m.y_real == pytest.approx(0.4)
        assert m.mode == 'learned' and 0 <= m.w_real < 10 and 0.0 <= m.x_target <= 1.0
    assert_survived(proc)


# --- the display -------------------------------------------------------------------------------------
def test_display_ignores_malformed_actions_steps_and_centroids(processes, rclpy_node):
    proc = processes.ros2_run(
        'virtual_fish_display',
        'display_node',
        params=dict(
            output='headless', frame_rate=10.0, use_sim_time='true', inv_tau_virtual=2.0, num_cells=10
        ),
        # its 3 MB frames on the large shared-memory segment, as the image configurations: on the
        # default one they go out as UDP fragments and, beside two busy loops, none arrived in 10 s
        env=LARGE_IMAGES_ENV,
    )
    proc.wait_for_output('virtual_fish_display ready', timeout=30)
    node = rclpy_node
    clock = node.create_publisher(Clock, '/clock', 10)
    action = node.create_publisher(Int8, '/agent/action', 10)
    school = node.create_publisher(PointStamped, '/school/centroid', 10)
    steps = node.create_publisher(AgentStep, '/agent/step', 10)
    virtual, images = [], []
    node.create_subscription(
        PointStamped,
        '/virtual/centroid',
        lambda m: virtual.append((m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, m.point.x, m.point.y)),
        100,
    )
    node.create_subscription(
        Image, '/display/image', lambda m: images.append(m.header.stamp.sec), qos_profile_sensor_data
    )
    now = [1.0]

    def run(seconds):
        for _ in range(int(round(seconds / 0.1))):
            now[0] = round(now[0] + 0.1, 9)
            clock.publish(Clock(clock=stamp(now[0])))
            spin(node, 0.02)

    def step(mode, t, **fields):
        m = AgentStep(mode=mode, direction=1, num_cells=10, x_target=0.5, y_target=0.5)
        for k, v in fields.items():
            setattr(m, k, v)
        m.header.stamp = stamp(t)
        steps.publish(m)

    assert spin_until(node, lambda: (run(0.1), bool(virtual))[-1], 20), proc.output
    # hide the group with a valid no_stimulus step, then an unknown mode must not show it again
    step('no_stimulus', now[0])
    spin(node, 0.3)
    step('dance', now[0] + 0.1)
    step('learned', now[0] + 0.2, x_target=math.nan)
    step('train', now[0] + 0.2, y_target=math.inf)
    step('learned', now[0] + 0.2, x_target=40.0)
    for data in (127, -128, 10, -10):
        action.publish(Int8(data=data))
    school.publish(point(0.5, math.nan, now[0]))
    school.publish(point(math.inf, 0.5, now[0]))
    wait_warned(proc, 'agent/action', ['action 127 is out of range'])
    wait_warned(proc, 'agent/step', ["unknown mode 'dance'", 'target x is NaN'])
    spin(node, 0.5)
    # one line per kind: the other three actions and the other two bad targets are counted, not printed
    assert len(warnings(proc, 'agent/action')) == 1 and len(warnings(proc, 'agent/step', 'target')) == 1
    wait_warned(proc, 'school/centroid', ['y is NaN', 'x is infinite'])
    hidden_from = now[0]
    run(1.0)
    assert not [v for v in virtual if v[0] > hidden_from + 0.05], 'the unknown mode showed the group'

    # still working: a valid step shows the group, a valid action moves it (cell 5 + 2 -> x 0.75)
    step('learned', now[0])
    spin(node, 0.3)
    action.publish(Int8(data=2))
    spin(node, 0.3)
    n_images = len(images)
    run(5.0)
    # a loaded display may still be working through the clock messages just published: wait for it
    deadline = time.monotonic() + 15.0
    while time.monotonic() < deadline:
        shown = [v for v in virtual if v[0] > hidden_from + 0.05]
        if shown and abs(shown[-1][1] - 0.75) <= 0.01 and shown[-1][0] >= now[0] - 0.15:
            break
        spin(node, 0.2)
    assert shown, proc.output[-3000:]
    _, x, y = shown[-1]
    assert x == pytest.approx(0.75, abs=0.01) and y == pytest.approx(0.5, abs=0.01)
    assert all(math.isfinite(v[1]) and math.isfinite(v[2]) for v in virtual)
    assert spin_until(node, lambda: len(images) > n_images, 10)  # and it still draws frames
    assert_survived(proc)


# --- fish_sim (paced, lockstep gate) -------------------------------------------------------------------
def test_sim_ignores_malformed_virtual_centroids_and_future_steps(processes, rclpy_node):
    proc = processes.ros2_run(
        'fish_sim',
        'sim_node',
        params=dict(
            publish_clock=True, speedup=5.0, lockstep=True, lockstep_timeout=0.05, publish_truth=True, seed=3
        ),
    )
    proc.wait_for_output('fish_sim ready', timeout=30)
    node = rclpy_node
    truth = []
    node.create_subscription(PointStamped, '/sim/school_truth', truth.append, 100)
    virtual = node.create_publisher(PointStamped, '/virtual/centroid', 10)
    steps = node.create_publisher(AgentStep, '/agent/step', RELIABLE)
    assert spin_until(
        node,
        lambda: (
            len(truth) > 5 and virtual.get_subscription_count() >= 1 and steps.get_subscription_count() >= 1
        ),
        30,
    ), proc.output
    for _ in range(3):
        for x, y in ((math.nan, math.nan), (math.inf, 0.5), (0.5, -math.inf), (1e300, 0.5)):
            virtual.publish(point(x, y, 1.0))
        future = AgentStep(mode='learned', direction=1)
        future.header.stamp = Time(sec=FAR_FUTURE, nanosec=0)
        steps.publish(future)
        spin(node, 0.1)
    wait_warned(proc, 'virtual/centroid', ['is NaN', 'is infinite', 'outside the viewport'])
    wait_warned(proc, 'agent/step', ['ahead of the clock'])
    n = len(truth)
    assert spin_until(node, lambda: len(truth) > n + 20, 30), proc.output[-3000:]  # the clock runs on
    assert all(math.isfinite(m.point.x) and 0.0 <= m.point.x <= 1.0 for m in truth)
    assert_survived(proc)


# --- strict lockstep: sim + display + agent ------------------------------------------------------------
class StrictLoop:
    """This test is the strict loop's 'protocol' participant: the sim's clock moves to the next
    boundary only when it has answered, so the test injects garbage while the clock is held."""

    def __init__(self, node):
        self.node = node
        self.clock_t = 0.0
        self.steps = {}
        node.create_subscription(Clock, '/clock', self._on_clock, 100)
        node.create_subscription(AgentStep, '/agent/step', self._on_step, HANDSHAKE)
        self.done = node.create_publisher(LockstepDone, '/lockstep/done', HANDSHAKE)
        self.motion = node.create_publisher(VirtualMotion, '/virtual/motion', HANDSHAKE)
        self.step_pub = node.create_publisher(AgentStep, '/agent/step', HANDSHAKE)
        self.school = node.create_publisher(PointStamped, '/school/centroid', RELIABLE)

    def _on_clock(self, m):
        self.clock_t = max(self.clock_t, m.clock.sec + m.clock.nanosec * 1e-9)

    def _on_step(self, m):
        if m.header.frame_id == 'viewport':  # the agent's (this test's own garbage has none)
            self.steps[m.header.stamp.sec] = m

    def answer(self, t, participant='protocol'):
        m = LockstepDone(participant=participant)
        m.header.stamp = stamp(t)
        self.done.publish(m)

    def wait_step(self, sec, timeout=30.0):
        assert spin_until(self.node, lambda: sec in self.steps and self.clock_t >= sec, timeout), (
            f'no agent/step for boundary {sec} (clock at {self.clock_t}, steps {sorted(self.steps)[-5:]})'
        )


def test_strict_lockstep_loop_survives_malformed_handshakes(processes, rclpy_node):
    common = {'use_sim_time': True}
    sim = processes.ros2_run(
        'fish_sim',
        'sim_node',
        params=dict(
            publish_clock=True,
            strict_lockstep=True,
            lockstep=False,
            lockstep_step_period=1.0,
            seed=0,
            lockstep_participants='protocol',
            publish_truth=True,
        ),
    )
    display = processes.ros2_run(
        'virtual_fish_display',
        'display_node',
        params=dict(output='none', frame_rate=10.0, inv_tau_virtual=3.0, strict_lockstep=True, **common),
    )
    agent = processes.ros2_run(
        'q_agent', 'agent_node', params=agent_params(mode='learned', strict_lockstep=True)
    )
    for p, ready in (
        (sim, 'fish_sim ready'),
        (display, 'virtual_fish_display ready'),
        (agent, 'q_agent ready'),
    ):
        p.wait_for_output(ready, timeout=30)
    loop = StrictLoop(rclpy_node)
    truth = []
    rclpy_node.create_subscription(PointStamped, '/sim/school_truth', truth.append, 100)
    assert spin_until(rclpy_node, lambda: loop.done.get_subscription_count() >= 2, 30)
    loop.answer(0.0)  # ready
    for b in (1, 2):
        loop.wait_step(b)
        loop.answer(b)

    b = 3
    loop.wait_step(b)
    # the clock is held at b until this test answers: inject garbage into every handshake
    for fields in (
        dict(x0=math.nan),
        dict(inv_tau=math.inf),
        dict(x_target=math.inf),
        dict(y0=-1e300),
        dict(inv_tau=-3.0),
    ):
        m = VirtualMotion(visible=True, x0=0.5, y0=0.5, x_target=0.5, y_target=0.5, inv_tau=3.0)
        for k, v in fields.items():
            setattr(m, k, v)
        m.header.stamp = stamp(b)
        loop.motion.publish(m)
    future_motion = VirtualMotion(visible=True, x0=0.5, y0=0.5, x_target=0.5, y_target=0.5, inv_tau=3.0)
    future_motion.header.stamp = Time(sec=FAR_FUTURE, nanosec=0)
    loop.motion.publish(future_motion)
    loop.answer(b, 'intruder')
    loop.answer(1e6)  # 'protocol' answering a boundary not published
    for m in (
        AgentStep(mode='learned', direction=1, x_target=0.5, y_target=0.5),  # the future: would stall
        AgentStep(mode='dance', direction=1),
        AgentStep(mode='learned', direction=1, x_target=math.nan),
    ):
        m.header.stamp = (
            Time(sec=FAR_FUTURE, nanosec=0) if m.mode == 'learned' and m.x_target == 0.5 else stamp(b + 1)
        )
        loop.step_pub.publish(m)
    done_future = LockstepDone(participant='agent')
    done_future.header.stamp = Time(sec=FAR_FUTURE, nanosec=0)
    loop.done.publish(done_future)
    loop.school.publish(point(math.inf, 0.5, b))
    wait_warned(
        sim,
        'virtual/motion',
        [
            'start point x is NaN',
            'inv_tau is infinite',
            'outside the viewport',
            'inv_tau must be > 0',
            'not published yet',
        ],
    )
    wait_warned(sim, 'lockstep/done', ["unknown participant 'intruder'", 'not a boundary published'])
    wait_warned(display, 'agent/step', ['ahead of the clock', "unknown mode 'dance'", 'target x is NaN'])
    wait_warned(display, 'lockstep/done', ['ahead of the clock'])
    wait_warned(agent, 'virtual/motion', ['start point x is NaN', 'ahead of the clock'])
    wait_warned(agent, 'school/centroid', ['is infinite'])

    # the loop goes on: every boundary gets its step and the display's answer, the clock advances
    for k in range(b, b + 6):
        loop.answer(k)
        loop.wait_step(k + 1)
    assert sorted(loop.steps)[: b + 6] == list(range(1, b + 7))
    assert all(m.mode == 'learned' and math.isfinite(m.x_virtual) for k, m in loop.steps.items() if k > 1)
    assert truth and all(math.isfinite(m.point.x) and 0.0 <= m.point.x <= 1.0 for m in truth)
    for p in (sim, display, agent):
        assert_survived(p)
