"""tools/record against a live graph of test publishers in separate processes (real DDS)."""

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from helpers import testpub
from helpers.graph import wait_recorded
from helpers.testpub import expected_agent_step
from test_bagio import as_dict, assert_same

from fishrig_tools import bagio

ROOT = Path(__file__).resolve().parents[2]
PUB = testpub.COMMAND


def start_recorder(processes, out, *extra):
    rec = processes.start([str(ROOT / 'tools' / 'record'), '--out', str(out), '--status-period', '0',
                           '--discovery-period', '0.5', *extra], name='record')
    rec.wait_for_output('record: recording to', timeout=30)
    return rec


def pub(processes, *args):
    return processes.start(PUB + list(args), name=f'testpub {args[1]}')


def check_steps(steps, first=0):
    assert steps, 'no /agent/step messages recorded'
    for k, (_, msg) in enumerate(steps):
        assert_same(as_dict(msg), expected_agent_step(first + k))


def test_records_a_live_graph_intact_with_qos_and_run_info(processes, tmp_path):
    latched = pub(processes, '--topic', '/latched', '--type', 'int32', '--count', '3',
                  '--qos', 'transient_local', '--linger', '120')
    latched.wait_for_output('published 3')
    image = pub(processes, '--topic', '/camera/image_raw', '--type', 'image', '--forever', '--rate', '20')
    image.wait_for_output('publishing')
    rec = start_recorder(processes, tmp_path / 'bag', '--label', 'live graph test')
    steps = pub(processes, '--topic', '/agent/step', '--count', '300', '--rate', '200',
                '--wait-subscribers', '1')
    cen = pub(processes, '--topic', '/school/centroid', '--type', 'point', '--count', '100', '--rate', '100',
              '--qos', 'best_effort', '--wait-subscribers', '1')
    steps.wait_for_output('published 300', timeout=60)
    cen.wait_for_output('published 100', timeout=60)
    rec.wait_for_output('subscribed /latched')
    time.sleep(1.0)                                   # let the last samples reach the recorder
    assert rec.stop(signal.SIGINT) == 0, rec.output
    out = rec.output
    assert 'record: closed' in out and '/agent/step' in out and '300' in out

    bag = bagio.read_bag(tmp_path / 'bag')
    assert not bag.truncated and (tmp_path / 'bag' / 'metadata.yaml').is_file()
    assert (tmp_path / 'bag' / 'bag.mcap').is_file()
    topics = bag.topics()
    assert '/camera/image_raw' not in topics              # images only on request
    assert topics['/agent/step'] == 'fish_msgs/msg/AgentStep'
    decoded = bag.deserialize('/agent/step')
    assert len(decoded) == 300
    check_steps(decoded)
    assert [m.data for _, m in bag.deserialize('/latched')] == [0, 1, 2]      # transient local, late joiner
    points = bag.deserialize('/school/centroid')
    # best effort: allowed to lose a few, not to corrupt
    assert len(points) >= 90
    for _, m in points:
        i = m.header.stamp.sec - 1000
        assert m.point.x == pytest.approx((i % 100) / 100) and m.point.y == 0.5

    qos = {c.topic: c.offered_qos for c in bag.connections}
    assert qos['/school/centroid'][0].reliability.name == 'BEST_EFFORT'
    assert qos['/latched'][0].durability.name == 'TRANSIENT_LOCAL'
    assert qos['/agent/step'][0].reliability.name == 'RELIABLE'
    info = bag.run_info()
    assert info['label'] == 'live graph test' and info['event'] == 'final'
    assert info['git'] and len(info['git']['revision']) == 40
    assert info['command'][:3] == ['tools/record', '--out', str(tmp_path / 'bag')]
    assert info['type_hash_mismatches'] == {}             # our .msg-derived hash == the publisher's
    assert any(n.startswith('/testpub_agent_step') and 'use_sim_time' in p
               for n, p in info['parameters'].items())
    assert '"label": "live graph test"' in bag.custom_data[bagio.RUN_INFO_KEY]


def test_sim_time_messages_before_the_first_clock_keep_their_order(processes, tmp_path):
    # With --use-sim-time, ROS time is 0 until /clock arrives. Messages of that window must not get
    # wall-time stamps (they would sort after the whole sim-time run, as seen once in CI): they are
    # held and stamped with the first sim time, so the bag keeps arrival order and stays in sim time.
    rec = start_recorder(processes, tmp_path / 'bag', '--use-sim-time')
    steps = pub(processes, '--topic', '/agent/step', '--count', '200', '--rate', '50',
                '--wait-subscribers', '1')
    steps.wait_for_output('publishing', timeout=60)
    time.sleep(1.0)                                   # about 50 steps recorded before any clock
    clock = pub(processes, '--topic', '/clock', '--type', 'clock', '--forever', '--rate', '100',
                '--qos', 'best_effort')
    steps.wait_for_output('published 200', timeout=60)
    time.sleep(1.0)
    assert rec.stop(signal.SIGINT) == 0, rec.output
    clock.stop(signal.SIGINT)

    bag = bagio.read_bag(tmp_path / 'bag', topics=['/agent/step', bagio.RUN_INFO_TOPIC])
    decoded = bag.deserialize('/agent/step')
    assert len(decoded) == 200
    check_steps(decoded)                               # in publication order, all of them
    stamps = [ns for ns, _ in decoded]
    assert stamps == sorted(stamps)
    assert 500e9 <= stamps[0] and stamps[-1] < 600e9   # sim time, never wall time (~1.8e18 ns)
    assert stamps[0] == stamps[40]                     # the held ones share the first sim time
    assert all(500e9 <= ns < 600e9 for ns, _ in bag.messages[bagio.RUN_INFO_TOPIC])
    assert bag.run_info()['event'] == 'final'


def test_sigterm_mid_run_leaves_a_valid_bag(processes, tmp_path):
    from rosbags.rosbag2 import Reader

    rec = start_recorder(processes, tmp_path / 'bag', '--topics', '/agent/step', '--status-period', '0.2')
    steps = pub(processes, '--topic', '/agent/step', '--forever', '--rate', '100', '--wait-subscribers', '1')
    steps.wait_for_output('publishing', timeout=30)
    wait_recorded(rec, 11 + 1)                                # mid-run: the steps asked for below + run info
    assert rec.stop(signal.SIGTERM) == 0, rec.output
    with Reader(tmp_path / 'bag') as reader:                  # plain rosbags: metadata and summary intact
        n = sum(c.msgcount for c in reader.connections if c.topic == '/agent/step')
    bag = bagio.read_bag(tmp_path / 'bag')
    assert not bag.truncated and n > 10
    decoded = bag.deserialize('/agent/step')
    assert len(decoded) == n
    check_steps(decoded)
    assert bag.run_info()['event'] == 'final'


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_sigkill_leaves_a_bag_readable_up_to_the_last_flush(processes, tmp_path, storage):
    rec = start_recorder(processes, tmp_path / 'bag', '--topics', '/agent/step', '--storage', storage,
                         '--flush-period', '0.5')
    steps = pub(processes, '--topic', '/agent/step', '--forever', '--rate', '100', '--wait-subscribers', '1')
    steps.wait_for_output('publishing', timeout=30)
    time.sleep(2.5)
    os.killpg(rec.proc.pid, signal.SIGKILL)                   # hard kill (the recorder leads its own group)
    rec.proc.wait(10)
    assert not (tmp_path / 'bag' / 'metadata.yaml').exists()
    bag = bagio.read_bag(tmp_path / 'bag')
    assert bag.truncated and bag.note.startswith('bag truncated: read ')
    decoded = bag.deserialize('/agent/step')
    assert len(decoded) > 10                                   # what was flushed before the kill
    check_steps(decoded)                                       # a clean prefix: 0, 1, 2, ... intact

    proc = subprocess.run([str(ROOT / 'tools' / 'analyze'), str(tmp_path / 'bag'),
                           '--out', str(tmp_path / 'an'), '--no-svg'],
                          capture_output=True, text=True, timeout=120)
    assert 'Traceback' not in proc.stderr
    assert proc.returncode == 0, proc.stderr
    assert f'bag truncated: read {bag.message_count} messages' in proc.stderr
    assert 'bag truncated' in (tmp_path / 'an' / 'report.md').read_text()


@pytest.mark.graph
def test_bad_options_exit_with_one_line(tmp_path):
    (tmp_path / 'exists').mkdir()
    proc = subprocess.run([str(ROOT / 'tools' / 'record'), '--out', str(tmp_path / 'exists')],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and 'exists already' in proc.stderr and 'Traceback' not in proc.stderr
    proc = subprocess.run([str(ROOT / 'tools' / 'record'), '--help'], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0 and '--storage' in proc.stdout and '--use-sim-time' in proc.stdout
