"""Replay into the live graph: recorded camera frames re-tracked with other tracker parameters, and a
protocol phase bag played with --clock and recorded again with --use-sim-time analysing the same."""

import json
import math
import signal
import subprocess
import time
from pathlib import Path

import pytest
from helpers.graph import LARGE_IMAGES_ENV, quick_protocol_cmd, wait_recorded

from fishrig_tools import bagio

ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.graph, pytest.mark.timeout(420)]
LARGE_IMAGES = LARGE_IMAGES_ENV
PHASE_TOPICS = ['/agent/step', '/agent/action', '/agent/reward', '/school/centroid', '/virtual/centroid']


def record(processes, out, *extra, env=None):
    rec = processes.start([str(ROOT / 'tools' / 'record'), '--out', str(out), '--status-period', '0',
                           '--discovery-period', '0.3', '--no-params', *extra],
                          name=f'record {out.name}', env=env)
    rec.wait_for_output('record: recording to', timeout=30)
    return rec




def play(bag, *extra, env=None, timeout=180):
    import os
    proc = subprocess.run([str(ROOT / 'tools' / 'play'), str(bag), '--no-progress',
                           '--wait-for-subscribers', '60', *extra],
                          capture_output=True, text=True, timeout=timeout, env={**os.environ, **(env or {})})
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'Traceback' not in proc.stderr
    return proc.stdout


def stamp(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def test_recorded_camera_frames_retracked_with_other_parameters(processes, tmp_path):
    # 1. a camera-image bag, recorded from the simulated camera (fish_sim image output + headless display)
    processes.ros2_run('virtual_fish_display', 'display_node',
                       params={'output': 'headless', 'frame_rate': 10.0}, env=LARGE_IMAGES)
    sim = processes.ros2_run('fish_sim', 'sim_node', params={'output': 'image', 'rate': 10.0, 'speedup': 1.0,
                                                             'publish_truth': True, 'seed': 4},
                             env=LARGE_IMAGES)
    sim.wait_for_output('fish_sim ready', timeout=60)
    rec = record(processes, tmp_path / 'frames', '--images', '--topics', '/camera/image_raw',
                 '/sim/school_truth', env=LARGE_IMAGES)
    rec.wait_for_output('subscribed /camera/image_raw', timeout=60)
    time.sleep(4.0)
    assert rec.stop(signal.SIGINT) == 0, rec.output
    for proc in list(processes.items):
        proc.stop()
    frames_bag = bagio.read_bag(tmp_path / 'frames')
    frames = frames_bag.deserialize('/camera/image_raw')
    truth = {stamp(m.header): m.point for _, m in frames_bag.deserialize('/sim/school_truth')}
    assert len(frames) >= 15 and frames[0][1].width == 640

    # 2. the real tracker with other parameters than the sim-image graph's (threshold 60, not 40),
    #    fed by tools/play; its new centroid stream recorded by tools/record
    tracker = processes.ros2_run('fish_tracker', 'tracker_node', env=LARGE_IMAGES, params={
        'background_file': 'config/sim/background.png', 'lut_file': 'config/sim/classifier_lut.npz',
        'calibration_file': 'config/calibration.yaml', 'threshold': 60.0, 'opening_iterations': 2,
        'kernel_size': 5})
    rec2 = record(processes, tmp_path / 'retracked', '--topics', '/school/centroid', '--status-period', '0.2',
                  env=LARGE_IMAGES)
    rec2.wait_for_output('subscribed /school/centroid', timeout=60)
    out = play(tmp_path / 'frames', '--topics', '/camera/image_raw', env=LARGE_IMAGES)
    assert f'play: done: {len(frames)} messages' in out
    wait_recorded(rec2, len(frames) // 2 + 1)          # the centroids asked for below + the run info
    assert rec2.stop(signal.SIGINT) == 0, rec2.output
    assert tracker.proc.poll() is None, tracker.output

    cents = bagio.read_bag(tmp_path / 'retracked').deserialize('/school/centroid')
    frame_stamps = {stamp(m.header) for _, m in frames}
    assert len(cents) >= len(frames) // 2, f'{len(cents)} centroids for {len(frames)} replayed frames'
    assert all(stamp(m.header) in frame_stamps for _, m in cents)     # one per replayed frame, its stamp
    errs = [math.hypot(m.point.x - truth[stamp(m.header)].x, m.point.y - truth[stamp(m.header)].y)
            for _, m in cents if stamp(m.header) in truth]
    assert len(errs) >= len(cents) // 2 and sorted(errs)[len(errs) // 2] < 0.05   # it tracks the school


STATS = ('n_left', 'n_right', 'mean_left', 'mean_right', 'difference', 'welch_p', 'welch_t', 'welch_df',
         'bhattacharyya', 'std_left', 'std_right', 'hist_left', 'hist_right', 'mean_bin_left',
         'mean_bin_right', 'n_steps', 'modes', 'reward_mean', 'autocorrelation_aware')


def test_protocol_bags_played_with_clock_and_recorded_again_analyse_the_same(processes, tmp_path):
    run = tmp_path / 'run'
    cmd = quick_protocol_cmd(run, tmp_path / 'cache', '--steps-scale', '0.05', '--speedup', '30',
                             '--switch-every', '10', '--seed', '5')
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr

    again = tmp_path / 'again'
    again.mkdir()
    for phase in ('train', 'learned', 'stay_at_edge', 'no_stimulus'):
        rec = record(processes, again / phase, '--use-sim-time', '--topics', *PHASE_TOPICS,
                     '--status-period', '0.2')
        # the topics the recorder takes (+ the run info): with --wait-for-subscribers, a topic nobody
        # subscribes to (fishrig/events) would hold the start for the whole wait
        out = play(run / phase, '--clock', '--rate', '10', '--topics', *PHASE_TOPICS, '/fishrig/run_info')
        src = bagio.read_bag(run / phase)
        n_played = sum(len(v) for t, v in src.messages.items() if t in {*PHASE_TOPICS, '/fishrig/run_info'})
        assert f'play: done: {n_played} messages' in out, out
        wait_recorded(rec, sum(len(src.messages.get(t, [])) for t in PHASE_TOPICS) + 1)   # + its run info
        assert rec.stop(signal.SIGINT) == 0, rec.output
        a, b = bagio.read_bag(run / phase), bagio.read_bag(again / phase)
        for topic in PHASE_TOPICS:                           # every message again, byte for byte
            if topic in a.topics():
                # (as a multiset: the recorder stamps on a 100 Hz /clock, so messages of one tick share
                # a stamp, and a stamp-ordered read does not keep their order; analyze orders by header)
                assert sorted(raw for _, raw in b.messages.get(topic, [])) == \
                    sorted(raw for _, raw in a.messages[topic]), topic
        # the new bag is stamped in the played bag time (sim time, from /clock), not wall time
        stamps = [ns for ns, _ in b.messages['/agent/step']]
        first, last = a.messages['/agent/step'][0][0], a.messages['/agent/step'][-1][0]
        assert first - 10**9 <= stamps[0] and stamps[-1] <= last + 10**9

    res = json.loads((run / 'analysis' / 'results.json').read_text())
    cp = subprocess.run([str(ROOT / 'tools' / 'analyze'), str(again), '--out', str(tmp_path / 'an'),
                         '--no-svg'], capture_output=True, text=True, timeout=180)
    assert cp.returncode == 0, cp.stderr
    res2 = json.loads((tmp_path / 'an' / 'results.json').read_text())
    assert set(res2['conditions']) == set(res['conditions']) == {'learned', 'stay_at_edge', 'no_stimulus'}
    for cond, r in res['conditions'].items():
        r2 = res2['conditions'][cond]
        assert r['n_steps'] == 45
        for key in STATS:
            assert r2[key] == r[key], (cond, key)
    assert res2['training'].keys() == res['training'].keys()
    for name, t in res['training'].items():
        assert {k: v for k, v in res2['training'][name].items()
                if k not in ('bag', 'run_info', 'source')} == \
            {k: v for k, v in t.items() if k not in ('bag', 'run_info', 'source')}
