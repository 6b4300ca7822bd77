"""fish_sim's individual-based school as separate processes over real DDS: the real tracker on the
simulated camera's view of the fish (each drawn at its own place), and its parameters refused at
start. Strict lockstep, the same seed and respawn: tests/golden (golden_steps_ibm.csv) and the ibm
case of test_lockstep_kills.py."""

import math

import pytest
from geometry_msgs.msg import PointStamped
from helpers.graph import LARGE_IMAGES_ENV, spin_until

pytestmark = [pytest.mark.graph, pytest.mark.timeout(180)]

TRACKER = {'background_file': 'config/sim/background.png', 'lut_file': 'config/sim/classifier_lut.npz',
           'calibration_file': 'config/calibration.yaml', 'threshold': 40.0, 'opening_iterations': 3,
           'kernel_size': 5}      # the sim-image graph's tracker


def stamp_ns(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def test_the_tracker_sees_the_individual_fish_where_the_school_measures_them(processes, rclpy_node):
    processes.ros2_run('virtual_fish_display', 'display_node',
                       params={'output': 'headless', 'frame_rate': 10.0}, env=LARGE_IMAGES_ENV)
    sim = processes.ros2_run('fish_sim', 'sim_node', env=LARGE_IMAGES_ENV, params={
        'output': 'image', 'school_model': 'ibm', 'n_fish': 5, 'rate': 10.0, 'publish_truth': True,
        'seed': 2})
    tracker = processes.ros2_run('fish_tracker', 'tracker_node', env=LARGE_IMAGES_ENV, params=TRACKER)
    sim.wait_for_output('fish_sim ready', timeout=60)
    assert 'school_model=ibm n_fish=5' in sim.output
    truth, tracked = {}, {}
    rclpy_node.create_subscription(PointStamped, '/sim/school_truth',
                                   lambda m: truth.update({stamp_ns(m.header): m.point}), 100)
    rclpy_node.create_subscription(PointStamped, '/school/centroid',
                                   lambda m: tracked.update({stamp_ns(m.header): m.point}), 100)
    assert spin_until(rclpy_node, lambda: len(set(truth) & set(tracked)) >= 40, timeout=90), \
        f'{len(truth)} truths, {len(tracked)} tracked centroids\n{tracker.output[-2000:]}'
    both = sorted(set(truth) & set(tracked))
    errs = sorted(math.hypot(tracked[k].x - truth[k].x, tracked[k].y - truth[k].y) for k in both)
    moved = max(truth[k].x for k in both) - min(truth[k].x for k in both)
    # the measured centroid counts the silhouettes in a 0.25 cm raster, the tracker the camera's
    # opened mask of the same ellipses (about 63 x 26 px each): a few pixels apart
    assert errs[len(errs) // 2] < 0.02 and errs[int(len(errs) * 0.9)] < 0.05, errs
    assert moved > 0.01                  # the fish swim: the comparison is not of one frame


@pytest.mark.parametrize('params, expect', [
    (dict(school_model='schooling'), 'school_model'),
    (dict(school_model='ibm', n_fish=9), 'n_fish'),
    (dict(school_model='ibm', k_neighbours=3), 'k_neighbours'),
])
def test_bad_school_parameters_are_refused_at_start(processes, params, expect):
    proc = processes.ros2_run('fish_sim', 'sim_node', params=params)
    assert proc.proc.wait(30) == 2
    assert f'bad parameter {expect}' in proc.output, proc.output
    assert 'Traceback' not in proc.output


def test_the_centroid_output_publishes_the_schools_spread_beside_each_centroid(processes, rclpy_node):
    from geometry_msgs.msg import Vector3Stamped

    sim = processes.ros2_run('fish_sim', 'sim_node', params={
        'output': 'centroid', 'school_model': 'ibm', 'n_fish': 5, 'rate': 10.0, 'seed': 2})
    sim.wait_for_output('fish_sim ready', timeout=60)
    centroids, spreads = {}, {}
    rclpy_node.create_subscription(PointStamped, '/school/centroid',
                                   lambda m: centroids.update({stamp_ns(m.header): m}), 100)
    rclpy_node.create_subscription(Vector3Stamped, '/school/spread',
                                   lambda m: spreads.update({stamp_ns(m.header): m}), 100)
    assert spin_until(rclpy_node, lambda: len(set(centroids) & set(spreads)) >= 20, timeout=60), sim.output
    for k in sorted(set(centroids) & set(spreads)):
        v = spreads[k].vector
        assert spreads[k].header.frame_id == 'viewport'
        # 5 fish of 3 cm in a 30.4 x 12.5 cm view: not a point, not the whole viewport
        assert 0 < v.x < 0.25 and 0 < v.y < 0.25 and v.z * v.z <= v.x * v.y
