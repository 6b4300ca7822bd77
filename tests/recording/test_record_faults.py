"""tools/record when things go wrong: a SIGKILL (the bag is repaired into a complete one that rosbags
and the mcap library open), a restart (the recorder continues the same bag in a new file), a full
disk (recording stops with a clear message, the bag stays readable, a protocol run stops cleanly)."""

import os
import signal
import subprocess
from pathlib import Path

import pytest
from helpers import testpub
from helpers.graph import quick_protocol_cmd, wait_recorded
from helpers.testpub import expected_agent_step
from test_bagio import as_dict, assert_same

from fishrig_tools import bagio

ROOT = Path(__file__).resolve().parents[2]
PUB = testpub.COMMAND
pytestmark = pytest.mark.graph


def start_recorder(processes, out, *extra):
    rec = processes.start([str(ROOT / 'tools' / 'record'), '--out', str(out), '--status-period', '0.2',
                           '--discovery-period', '0.3', '--no-params', '--topics', '/agent/step', *extra],
                          name='record')
    rec.wait_for_output('record: recording to', timeout=30)
    return rec


def steps_pub(processes, *extra):
    p = processes.start(PUB + ['--topic', '/agent/step', '--rate', '100', '--wait-subscribers', '1', *extra],
                        name='testpub')
    p.wait_for_output('publishing', timeout=30)
    return p


def _rosbags_count(path):
    from rosbags.rosbag2 import Reader
    with Reader(path) as reader:
        return sum(1 for _ in reader.messages())


def _mcap_count(path):
    from mcap.reader import make_reader
    n = 0
    for file in sorted(Path(path).glob('*.mcap')):
        with open(file, 'rb') as fh:
            n += sum(1 for _ in make_reader(fh).iter_messages())
    return n


def test_a_killed_recording_is_repaired_into_a_complete_bag(processes, tmp_path):
    bag = tmp_path / 'bag'
    rec = start_recorder(processes, bag, '--flush-period', '0.3')
    pub = steps_pub(processes, '--forever')
    wait_recorded(rec, 120)
    os.killpg(rec.proc.pid, signal.SIGKILL)
    rec.proc.wait(10)
    pub.stop()
    salvaged = bagio.read_bag(bag)
    assert salvaged.truncated
    n = salvaged.message_count
    out = subprocess.run([str(ROOT / 'tools' / 'record'), '--out', str(bag), '--repair'], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0 and '1 file(s) repaired' in out.stdout, out.stdout + out.stderr
    assert _rosbags_count(bag) == n == _mcap_count(bag)        # every reader, every message read before
    fixed = bagio.read_bag(bag)
    assert not fixed.truncated
    steps = fixed.deserialize('/agent/step')
    for k, (_, m) in enumerate(steps):
        assert_same(as_dict(m), expected_agent_step(k))


def test_a_restarted_recorder_continues_the_same_bag_in_a_new_file(processes, tmp_path):
    bag = tmp_path / 'bag'
    rec = start_recorder(processes, bag, '--flush-period', '0.3', '--append')
    pub = steps_pub(processes, '--forever')
    wait_recorded(rec, 100)
    os.killpg(rec.proc.pid, signal.SIGKILL)
    rec.proc.wait(10)
    first = bagio.read_bag(bag).message_count
    rec2 = start_recorder(processes, bag, '--flush-period', '0.3', '--append')   # as the supervisor does
    assert 'repaired' in rec2.output and 'continuing' in rec2.output
    wait_recorded(rec2, 100)
    assert rec2.stop(signal.SIGINT) == 0, rec2.output
    pub.stop()
    files = bagio.listed_files(bag)
    assert len(files) == 2 and not any(p.name.startswith('.part-') for p in bag.iterdir())
    total = _rosbags_count(bag)
    assert total == _mcap_count(bag) and total >= first + 100
    steps = [m.step for _, m in bagio.read_bag(bag).deserialize('/agent/step')]
    assert steps == sorted(steps) and len(set(steps)) == len(steps)   # one bag, in order, nothing twice


@pytest.fixture
def small_disk(tmp_path):
    """A 256 KiB tmpfs: a full disk for real (root only, as in CI; without it the test fails)."""
    mnt = tmp_path / 'disk'
    mnt.mkdir()
    r = subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=256k', 'tmpfs', str(mnt)], capture_output=True,
                       text=True)
    assert r.returncode == 0, f'cannot mount a small tmpfs for the full-disk test: {r.stderr}'
    try:
        yield mnt
    finally:
        subprocess.run(['umount', '-l', str(mnt)], capture_output=True)


def test_a_full_disk_stops_recording_with_a_clear_message_and_a_readable_bag(processes, small_disk):
    bag = small_disk / 'bag'
    rec = start_recorder(processes, bag, '--flush-period', '0.2')
    pub = steps_pub(processes, '--forever', '--rate', '2000')
    code = rec.proc.wait(90)
    pub.stop()
    assert code == 1, rec.output
    assert 'the disk is full' in rec.output and 'Traceback' not in rec.output
    got = bagio.read_bag(bag)
    steps = got.deserialize('/agent/step')
    assert got.message_count > 100 and len(steps) > 100             # everything up to the last flush
    for k, (_, m) in enumerate(steps[:50]):
        assert_same(as_dict(m), expected_agent_step(k))


def test_a_protocol_on_a_full_disk_stops_cleanly(small_disk, tmp_path):
    out = small_disk / 'run'
    proc = subprocess.run(quick_protocol_cmd(out, tmp_path / 'cache', '--speedup', 'max', '--seed', '2'),
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert 'disk full' in proc.stderr and 'Traceback' not in proc.stdout + proc.stderr
