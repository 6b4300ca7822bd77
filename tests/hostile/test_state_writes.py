"""fish_core.atomic: the two ways a state file is replaced, and what a kill at any moment leaves.

``atomic_write`` (temp file + rename) for tables and calibrations; ``rewrite_small`` (one in-place
pwrite of at most a page, padded) for the run state the nodes write at every step. A process killed
while it rewrites leaves the old or the new record whole: shown by killing a writer many times at
random moments and reading what it left."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from fish_core.atomic import PAGE_SIZE, atomic_write, rewrite_small


def test_rewrite_small_keeps_a_file_json_can_read_whatever_the_length(tmp_path):
    path = tmp_path / 'state.json'
    rewrite_small(path, json.dumps({'step': 1, 'pad': 'x' * 200}))        # created (atomic_write)
    assert json.loads(path.read_text()) == {'step': 1, 'pad': 'x' * 200}
    size = path.stat().st_size
    rewrite_small(path, json.dumps({'step': 2}))                          # shorter: padded, same size
    assert path.stat().st_size == size and json.load(path.open()) == {'step': 2}
    rewrite_small(path, json.dumps({'step': 3, 'pad': 'y' * 500}))        # longer: the file grows
    assert json.loads(path.read_text()) == {'step': 3, 'pad': 'y' * 500}
    inode = path.stat().st_ino
    rewrite_small(path, json.dumps({'step': 4}))
    assert path.stat().st_ino == inode                                    # in place, no rename
    big = json.dumps({'pad': 'z' * (2 * PAGE_SIZE)})                     # over a page: atomic_write
    rewrite_small(path, big)
    assert path.read_text() == big and path.stat().st_ino != inode
    assert sorted(p.name for p in tmp_path.iterdir()) == ['state.json']  # no temp file left


def test_atomic_write_leaves_the_old_file_when_the_writer_fails(tmp_path):
    path = tmp_path / 'table.npz'
    path.write_bytes(b'old')

    def broken(fh):
        fh.write(b'half')
        raise RuntimeError('disk gone')

    with pytest.raises(RuntimeError):
        atomic_write(path, broken)
    assert path.read_bytes() == b'old' and sorted(p.name for p in tmp_path.iterdir()) == ['table.npz']


WRITER = '''
import json, sys
from fish_core.atomic import rewrite_small
path = sys.argv[1]
i = 0
print('ready', flush=True)
while True:
    i += 1
    rewrite_small(path, json.dumps({"step": i, "pad": "p" * (i % 300)}))
'''


def test_a_writer_killed_at_random_moments_leaves_a_whole_record(tmp_path):
    path = tmp_path / 'state.json'
    last = 0
    for _ in range(25):
        proc = subprocess.Popen([sys.executable, '-c', WRITER, str(path)], stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == 'ready'
        time.sleep(0.02 + 0.05 * (_ % 5) / 5)
        proc.send_signal(signal.SIGKILL)
        proc.wait(5)
        state = json.loads(path.read_text())               # never a mix of two records
        assert set(state) == {'step', 'pad'} and state['pad'] == 'p' * (state['step'] % 300)
        last = state['step']
    assert last > 0 and not [p for p in os.listdir(tmp_path) if p != 'state.json']
