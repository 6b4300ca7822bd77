"""fish_node.stop.StopGuard in plain Python processes (no ROS): the stop callbacks run at once from the
guard's thread while the main thread is busy, nothing is raised in the main thread, the deadline ends
a process that does not finish, also while its main thread holds the GIL in a C call (the C deadline;
the Python one cannot), a second signal ends it at once, and a process that finishes in time keeps
its own exit code."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from fish_node.stop import FORCED_TEXT, native_library

PROGRAM = r'''
import ctypes, os, signal, sys, time
from fish_node.stop import StopGuard
mode = sys.argv[1]
guard = StopGuard('testprog', grace=1.0, exit_code=7).install()
guard.on_stop(lambda: print('stop requested', flush=True))
guard.stage('busy in ' + mode)
print('ready', flush=True)
try:
    if mode == 'python-sleep':
        time.sleep(8)                          # never returns early: no KeyboardInterrupt
    elif mode == 'gil-held':
        # a C call that keeps the GIL, as rclpy's DDS teardown; the signal goes to another thread (as
        # to one of Fast DDS's), so the call is not even interrupted
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        ctypes.PyDLL(None).sleep(5)
    elif mode == 'finishes':
        guard.requested.wait(8)
        time.sleep(0.2)                        # a short clean-up
        print('cleaned up', flush=True)
        sys.exit(3)
except KeyboardInterrupt as err:
    print('raised', type(err).__name__, flush=True)
    raise
print('main thread went on', flush=True)
'''


def start(mode, env=None):
    p = subprocess.Popen([sys.executable, '-c', PROGRAM, mode], stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True, env={**os.environ, **(env or {})})
    assert p.stdout.readline().strip() == 'ready'
    return p


def stop(p, signals=(signal.SIGINT,), gap=0.3):
    t0 = time.monotonic()
    for i, sig in enumerate(signals):
        if i:
            time.sleep(gap)
        p.send_signal(sig)
    out, _ = p.communicate(timeout=20)
    return time.monotonic() - t0, p.returncode, out


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_the_deadline_ends_a_process_that_does_not_stop(sig):
    dt, code, out = stop(start('python-sleep'), (sig,))
    assert 'stop requested' in out and 'raised' not in out, out
    assert code == 7 and f'[testprog] {FORCED_TEXT}' in out and '(busy in python-sleep)' in out, out
    assert 0.8 <= dt < 3.0, (dt, out)


def test_the_c_deadline_fires_while_the_main_thread_holds_the_gil():
    assert native_library() is not None, 'libfishrig_stop.so is not built: run scripts/setup'
    dt, code, out = stop(start('gil-held'))
    assert code == 7 and FORCED_TEXT in out and dt < 3.0, (dt, out)


def test_without_the_c_library_the_gil_holds_the_deadline_back():
    # why the deadline is C: the Python fallback can only act once the C call returns
    dt, code, out = stop(start('gil-held', {'FISHRIG_STOP_LIB': '/nonexistent/libfishrig_stop.so'}))
    assert dt >= 3.5, (dt, out)


def test_a_second_signal_ends_it_at_once():
    dt, code, out = stop(start('python-sleep'), (signal.SIGINT, signal.SIGINT), gap=0.2)
    assert code == 7 and 'at a second SIGINT' in out and dt < 0.9, (dt, out)


def test_a_process_that_finishes_in_time_keeps_its_exit_code():
    dt, code, out = stop(start('finishes'))
    assert code == 3 and 'cleaned up' in out and FORCED_TEXT not in out and 'raised' not in out, out
