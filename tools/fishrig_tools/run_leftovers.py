"""The processes of a tools/protocol run, found by their environment: every graph process of a run
carries its folder (RUN_ENV), so a --resume stops what a killed protocol process left running, and
fault injection (tests, bench/faults_protocol.py) kills one of them."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

RUN_ENV = 'FISHRIG_RUN'         # every graph process of a run carries its folder (to find leftovers)


def leftover_processes(run_dir):
    """PIDs of processes still running from an earlier incarnation of the run in ``run_dir`` (their
    environment names it): after the protocol process itself was killed, its graph went on."""
    want = f'{RUN_ENV}={Path(run_dir).resolve()}'.encode()
    pids = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if want in (entry / 'environ').read_bytes().split(b'\0'):
                pids.append(int(entry.name))
        except OSError:
            continue
    return pids


def kill_run_process(run_dir, executable):
    """SIGKILL to the run's process(es) whose command line names ``executable`` (not the ``ros2 run``
    wrapper), for fault injection (tests, bench/faults_protocol.py); returns how many."""
    killed = 0
    for pid in leftover_processes(run_dir):
        try:
            cmd = Path(f'/proc/{pid}/cmdline').read_bytes().decode(errors='replace')
            if executable in cmd and 'ros2' not in cmd.split('\0')[0]:
                os.kill(pid, signal.SIGKILL)
                killed += 1
        except OSError:               # gone meanwhile
            pass
    return killed


def stop_leftovers(run_dir, log=print, timeout=10.0):
    """SIGINT, then SIGKILL, to the leftover graph of a run (nothing else is touched)."""
    pids = leftover_processes(run_dir)
    if not pids:
        return 0
    log(f'protocol: stopping {len(pids)} process(es) left running by the previous incarnation')
    for sig in (signal.SIGINT, signal.SIGKILL):
        for pid in pids:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        end = time.monotonic() + timeout
        while time.monotonic() < end and leftover_processes(run_dir):
            time.sleep(0.1)
        pids = leftover_processes(run_dir)
        if not pids:
            break
    return len(pids)
