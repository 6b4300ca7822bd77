"""fishrig_tools.dds_cleanup removes the Fast DDS shared-memory files of dead processes and nothing
else: files a live process maps or holds open, lock files a live process holds, files younger than the
minimum age and files that are not Fast DDS's stay. Real processes hold the files here (in a folder
of the test's own, laid out as Fast DDS lays out /dev/shm); the graph test at the end does the same
with real nodes in /dev/shm."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fishrig_tools import dds_cleanup

OLD = 3600.0
SEG = 'fastrtps_0123456789abcdef'
SEG2 = 'fastrtps_fedcba9876543210'

HOLDER = r'''
import fcntl, mmap, os, sys
folder, what = sys.argv[1], sys.argv[2:]
keep = []
for item in what:
    mode, name = item.split(':')
    path = os.path.join(folder, name)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    if mode == 'map':
        os.ftruncate(fd, 4096)
        keep.append(mmap.mmap(fd, 4096))
        os.close(fd)
    elif mode == 'lock':
        fcntl.flock(fd, fcntl.LOCK_EX)
        keep.append(fd)
    elif mode == 'shared':
        fcntl.flock(fd, fcntl.LOCK_SH)
        keep.append(fd)
    elif mode == 'open':
        keep.append(fd)
print('ready', flush=True)
sys.stdin.read()
'''


class Holder:
    """A process that maps / locks / opens files of the folder until it is stopped or killed."""

    def __init__(self, folder, *items):
        self.proc = subprocess.Popen([sys.executable, '-c', HOLDER, str(folder), *items],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert self.proc.stdout.readline().strip() == 'ready'

    def kill(self):
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(5)

    def stop(self):
        if self.proc.poll() is None:
            self.proc.stdin.close()
            self.proc.wait(5)


def make(folder, *names, age=OLD):
    for name in names:
        path = Path(folder) / name
        if not path.exists():
            path.write_bytes(b'')
        t = time.time() - age
        os.utime(path, (t, t))


def age(folder, *names, seconds=OLD):
    t = time.time() - seconds
    for name in names:
        os.utime(Path(folder) / name, (t, t))


def clean(folder, **kw):
    # ctime cannot be set back: compare as if the files were an hour older
    return dds_cleanup.clean(folder, now=time.time() + OLD, **kw)


def test_groups():
    assert dds_cleanup._group_key('fastrtps_0123456789abcdef_el') == 'segment 0123456789abcdef'
    assert dds_cleanup._group_key('fastrtps_port7411_sl') == 'port 7411'
    assert dds_cleanup._group_key('sem.fastrtps_port7411_mutex') == 'port 7411'
    for other in ('sem.fastrtps_port7411', 'fastrtps_short', 'lttng-ust-wait-6', 'sem.GenICam_XML', 'x_el'):
        assert dds_cleanup._group_key(other) is None


def test_a_dead_processes_files_go_a_live_ones_stay(tmp_path):
    dead = Holder(tmp_path, f'map:{SEG2}', f'lock:{SEG2}_el', 'map:fastrtps_port7413',
                  'lock:fastrtps_port7413_el')
    live = Holder(tmp_path, f'map:{SEG}', f'lock:{SEG}_el', 'map:fastrtps_port7411',
                  'lock:fastrtps_port7411_el')
    try:
        dead.kill()
        make(tmp_path, 'sem.fastrtps_port7413_mutex', 'sem.fastrtps_port7411_mutex', 'lttng-ust-wait-6',
             'sem.168b261359195950f3GenICam_XML')
        report = clean(tmp_path)
        left = set(os.listdir(tmp_path))
        assert left == {SEG, f'{SEG}_el', 'fastrtps_port7411', 'fastrtps_port7411_el',
                        'sem.fastrtps_port7411_mutex', 'lttng-ust-wait-6',
                        'sem.168b261359195950f3GenICam_XML'}, left
        assert sorted(report.removed) == sorted([SEG2, f'{SEG2}_el', 'fastrtps_port7413',
                                                 'fastrtps_port7413_el', 'sem.fastrtps_port7413_mutex'])
        assert report.groups_removed == 2 and report.kept_in_use == 2 and not report.errors
        assert '2 stale Fast DDS shared-memory group(s) removed' in report.summary()
    finally:
        live.stop()


def test_a_lock_held_or_a_file_open_keeps_the_group(tmp_path):
    # a live listener holds only its lock file; another process has a port open but not mapped
    make(tmp_path, 'fastrtps_port7415', 'fastrtps_port7415_sl', 'fastrtps_port7417', f'{SEG}', f'{SEG}_el')
    holders = [Holder(tmp_path, 'shared:fastrtps_port7415_sl'), Holder(tmp_path, 'open:fastrtps_port7417'),
               Holder(tmp_path, f'lock:{SEG}_el')]
    try:
        report = clean(tmp_path)
        assert report.removed == [] and report.kept_in_use == 3
        assert set(os.listdir(tmp_path)) == {'fastrtps_port7415', 'fastrtps_port7415_sl', 'fastrtps_port7417',
                                             SEG, f'{SEG}_el'}
    finally:
        for h in holders:
            h.stop()
    report = clean(tmp_path)                  # their holders are gone now
    assert report.groups_removed == 3 and os.listdir(tmp_path) == []


def test_young_files_stay(tmp_path):
    # a participant creating its segment right now has not mapped or locked it yet
    (tmp_path / SEG).write_bytes(b'')
    report = dds_cleanup.clean(tmp_path, min_age=5.0)
    assert report.removed == [] and report.kept_young == 1 and os.listdir(tmp_path) == [SEG]
    report = dds_cleanup.clean(tmp_path, min_age=5.0, now=time.time() + 10)
    assert report.removed == [SEG]


def test_dry_run_removes_nothing(tmp_path):
    make(tmp_path, SEG, f'{SEG}_el')
    report = clean(tmp_path, dry_run=True)
    assert sorted(report.removed) == [SEG, f'{SEG}_el']
    assert sorted(os.listdir(tmp_path)) == [SEG, f'{SEG}_el']


def test_other_users_files_stay(tmp_path, monkeypatch):
    make(tmp_path, SEG, f'{SEG}_el')
    monkeypatch.setattr(dds_cleanup.os, 'geteuid', lambda: os.stat(tmp_path / SEG).st_uid + 1)
    report = clean(tmp_path)
    assert report.removed == [] and report.kept_foreign == 1


def test_missing_folder_and_cli(tmp_path):
    assert dds_cleanup.clean(tmp_path / 'nope').removed == []
    make(tmp_path, SEG, f'{SEG}_el')
    out = subprocess.run([sys.executable, '-m', 'fishrig_tools.dds_cleanup', '--dir', str(tmp_path),
                          '--min-age', '0', '--dry-run'], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert f'would remove {SEG}_el' in out.stdout and '(dry run) 1 stale' in out.stdout
    assert sorted(os.listdir(tmp_path)) == [SEG, f'{SEG}_el']
    out = subprocess.run([sys.executable, '-m', 'fishrig_tools.dds_cleanup', '--min-age', '-1'],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and '--min-age' in out.stderr


# --- real Fast DDS files ------------------------------------------------------------------------------
def _shm_files(pid):
    with open(f'/proc/{pid}/maps') as fh:
        return sorted({m for m in re.findall(r'/dev/shm/(\S+)', fh.read()) if dds_cleanup._group_key(m)})


@pytest.mark.graph
def test_a_killed_nodes_shared_memory_is_cleaned_and_a_live_node_keeps_working(processes, rclpy_node):
    from geometry_msgs.msg import PointStamped
    from helpers.graph import spin_until
    # the victim discovers nobody (range OFF), so no other process maps its segment: after SIGKILL
    # its files are garbage; the live node's are in use by it (and by this test's node)
    victim = processes.ros2_run('fish_sim', 'sim_node', '--ros-args', '-r', '__ns:=/cleanup_victim',
                                env={'ROS_AUTOMATIC_DISCOVERY_RANGE': 'OFF'})
    live = processes.ros2_run('fish_sim', 'sim_node', '--ros-args', '-r', '__ns:=/cleanup_live')
    victim.wait_for_output('fish_sim ready', timeout=60)
    live.wait_for_output('fish_sim ready', timeout=60)
    got = []
    rclpy_node.create_subscription(PointStamped, '/cleanup_live/school/centroid', got.append, 10)
    assert spin_until(rclpy_node, lambda: len(got) >= 3, timeout=30), live.output[-2000:]
    victim_files, live_files = _shm_files(victim.proc.pid), _shm_files(live.proc.pid)
    victim_own = [f for f in victim_files if f not in live_files]
    assert any(not f.startswith(('fastrtps_port', 'sem.')) for f in victim_own), \
        f'the victim maps no segment of its own: {victim_files}'
    victim.send_signal(signal.SIGKILL)
    victim.proc.wait(5)
    assert all((Path('/dev/shm') / f).exists() for f in victim_own), 'SIGKILL left nothing behind?'
    report = dds_cleanup.clean(min_age=0.0)
    assert not [f for f in victim_own if (Path('/dev/shm') / f).exists()], report.summary()
    assert all((Path('/dev/shm') / f).exists() for f in live_files), report.summary()
    # the live node still talks over its (kept) shared memory
    n = len(got)
    assert spin_until(rclpy_node, lambda: len(got) >= n + 3, timeout=30), live.output[-2000:]
