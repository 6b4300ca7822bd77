"""Start and stop a recording from the page (no rclpy): ``tools/record`` as a child process.

The bag folder is always ``<record_dir>/console-YYYYmmdd-HHMMSS`` (record_dir is a console parameter):
a request can give a label, never a path. The recorder records the tank the console watches
(``tools/record --namespace``: only that tank's topics, on its clock with use_sim_time). Stopping is
SIGINT, as a user's Ctrl-C, so the bag is closed properly.
"""

from __future__ import annotations

import datetime as dt
import os
import signal
import subprocess
import threading
import time
from collections import deque
from pathlib import Path

from fish_core.paths import project_root


def interrupt(proc, timeout):
    """SIGINT to a child the console started (it ends its work and exits by itself); waited for at
    most ``timeout`` s."""
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        pass


class RecordingError(RuntimeError):
    """A recording that cannot be started or stopped (message says why)."""


class Recorder:
    def __init__(self, record_dir, tool=None, use_sim_time=False, env=None):
        root = str(project_root())
        self.record_dir = Path(record_dir if os.path.isabs(record_dir) else os.path.join(root, record_dir))
        self.tool = tool or os.path.join(root, 'tools', 'record')
        self.use_sim_time = use_sim_time
        self.env = env
        self.proc = None
        self.path = None
        self.started = None
        self.lines = deque(maxlen=30)
        self.last_exit = None
        self._lock = threading.Lock()

    def _read(self, proc):
        for line in proc.stdout:
            self.lines.append(line.rstrip('\n'))

    def running(self):
        return self.proc is not None and self.proc.poll() is None

    def start(self, label='', namespace=''):
        with self._lock:
            if self.running():
                raise RecordingError(f'already recording to {self.path}')
            if not os.path.isfile(self.tool):
                raise RecordingError(f'recorder {self.tool} not found')
            label = ''.join(c for c in str(label) if c.isprintable())[:200]
            name = 'console-' + dt.datetime.now().strftime('%Y%m%d-%H%M%S')
            path = self.record_dir / name
            n = 1
            while path.exists():
                n += 1
                path = self.record_dir / f'{name}-{n}'
            self.record_dir.mkdir(parents=True, exist_ok=True)
            cmd = [self.tool, '--out', str(path), '--label', label or f'console recording {namespace or "/"}']
            if namespace:
                cmd += ['--namespace', namespace]
            if self.use_sim_time:
                cmd.append('--use-sim-time')
            self.proc = subprocess.Popen(
                cmd,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                stdin=subprocess.DEVNULL,
                env={**os.environ, **(self.env or {})},
                start_new_session=True,
            )
            threading.Thread(target=self._read, args=(self.proc,), daemon=True).start()
            self.path, self.started, self.last_exit = str(path), time.time(), None
            return self.status()

    def stop(self, timeout=15.0):
        with self._lock:
            if not self.running():
                raise RecordingError('not recording')
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
            self.last_exit = self.proc.returncode
            return self.status()

    def status(self):
        running = self.running()
        if self.proc is not None and not running and self.last_exit is None:
            self.last_exit = self.proc.returncode
        return {
            'running': running,
            'path': self.path,
            'started': self.started,
            'exit_code': None if running else self.last_exit,
            'log': list(self.lines)[-5:],
        }

    def close(self, timeout=1.0):
        """The console is stopping: SIGINT to a running recorder, which closes its bag by itself (its
        own process and session); waited for ``timeout`` s only, so the console's stop stays quick."""
        if self.running():
            interrupt(self.proc, timeout)
