"""Helpers for graph tests: real `ros2 run` processes and an rclpy node that waits for messages."""

import os
import re
import signal
import subprocess
import threading
import time
from collections import deque
from pathlib import Path

#: environment of a node that publishes camera- or display-sized images (MBs): the large shared-memory
#: segment keeps them in shared memory; with the default 512 KB one they go out as UDP fragments, and
#: on a loaded machine a best-effort frame of 3 MB loses a fragment nearly every time
LARGE_IMAGES_ENV = {'FASTRTPS_DEFAULT_PROFILES_FILE':
                    str(Path(__file__).resolve().parents[2] / 'config' / 'dds' / 'fastdds_large_images.xml')}


ROOT = Path(__file__).resolve().parents[2]


def quick_protocol_cmd(out, cache_dir, *flags):
    """The tools/protocol command of a test run into ``out``: a short warm start (20000 steps, its Q
    table cached in ``cache_dir``), no progress line, then ``flags``."""
    return [str(ROOT / 'tools' / 'protocol'), '--out', str(out), '--warm-start-steps', '20000',
            '--cache-dir', str(cache_dir), '--no-progress', *flags]


class NodeProcess:
    """One `ros2 run PKG EXE ...` child process with its output collected line by line."""

    def __init__(self, cmd, env=None, name=None):
        self.cmd = list(cmd)
        self.name = name or ' '.join(self.cmd[:3])
        self.lines = deque(maxlen=5000)
        self._lock = threading.Lock()
        self._drained = False
        self.proc = subprocess.Popen(self.cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, text=True, bufsize=1,
                                     env={**os.environ, **(env or {})}, start_new_session=True)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            with self._lock:
                self.lines.append(line.rstrip('\n'))

    @property
    def output(self):
        # a process that has exited may have lines left in the pipe (a loaded machine: the exit code
        # was there, the output not yet): read them before answering, once
        if not self._drained and self.proc.poll() is not None:
            self._reader.join(5)
            self._drained = True
        with self._lock:
            return '\n'.join(self.lines)

    def wait_for_output(self, text, timeout=20.0):
        """Block until `text` appears in the output; raise with the output so far if it does not."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.output:
                return True
            if self.proc.poll() is not None:
                time.sleep(0.2)
                if text in self.output:
                    return True
                raise AssertionError(f'{self.name} exited ({self.proc.returncode}) before printing '
                                     f'{text!r}:\n{self.output}')
            time.sleep(0.05)
        raise AssertionError(f'{self.name} did not print {text!r} within {timeout} s:\n{self.output}')

    def send_signal(self, sig):
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, sig)

    def stop(self, sig=signal.SIGINT, timeout=10.0):
        """Stop like Ctrl-C would; kill if it does not exit in time. Returns the exit code."""
        if self.proc.poll() is None:
            self.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.send_signal(signal.SIGKILL)
                self.proc.wait(5)
        self._reader.join(2)
        return self.proc.returncode


class ProcessGroup:
    """The processes of one test; stop_all() tears them down in reverse start order."""

    def __init__(self):
        self.items = []

    def ros2_run(self, package, executable, *args, params=None, env=None):
        cmd = ['ros2', 'run', package, executable, *args]
        if params:
            cmd += ['--ros-args'] + [w for k, v in params.items() for w in ('-p', f'{k}:={v}')]
        proc = NodeProcess(cmd, env=env, name=f'{package}/{executable}')
        self.items.append(proc)
        return proc

    def start(self, cmd, env=None, name=None):
        proc = NodeProcess(cmd, env=env, name=name)
        self.items.append(proc)
        return proc

    def stop_all(self):
        for proc in reversed(self.items):
            proc.stop()


def wait_for(predicate, timeout, what):
    """Until ``predicate()`` is true (polled every 50 ms); AssertionError '<what> within <timeout> s'
    if it is not in time. What a test waits for instead of sleeping."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f'{what} within {timeout} s')


def spin_until(node, predicate, timeout=10.0, executor=None):
    """Spin `node` until predicate() is true; returns whether it became true in time."""
    import rclpy

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        if executor is not None:
            executor.spin_once(timeout_sec=0.05)
        else:
            rclpy.spin_once(node, timeout_sec=0.05)
    return predicate()


def call_service(node, client, request, timeout=15.0, resend_after=3.0):
    """Call an idempotent service and spin until it answers; returns the response (None on timeout).

    A response can be lost for good when the server's response writer has not yet discovered the
    client's response reader (Fast DDS drops it after 100 ms: ros2/ros2#1253, rmw_fastrtps#704), so
    the request is sent again every ``resend_after`` s -- only safe for idempotent requests."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        future = client.call_async(request)
        if spin_until(node, future.done, min(resend_after, max(0.0, deadline - time.monotonic()))):
            return future.result()
        client.remove_pending_request(future)
    return None


def set_parameters(node, target, **values):
    """Set parameters of the node named ``target`` (e.g. '/fish_tracker') through its set_parameters
    service, from the test's ``node``; returns the SetParameters results, one per value."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    cli = node.create_client(SetParameters, f'{target}/set_parameters')
    assert cli.wait_for_service(timeout_sec=15)
    req = SetParameters.Request(
        parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
    )
    res = call_service(node, cli, req)
    assert res is not None, 'set_parameters did not answer'
    return res.results


def wait_recorded(rec, at_least, timeout=30.0):
    """Until tools/record (started with a --status-period) says it holds at least this many messages:
    a loaded machine can take longer than any fixed sleep to deliver the last ones."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        counts = [int(c) for c in re.findall(r'record: (\d+) messages on', rec.output)]
        if counts and max(counts) >= at_least:
            return
        time.sleep(0.1)
    raise AssertionError(f'the recorder never held {at_least} messages:\n{rec.output[-2000:]}')


def child_pids(pid):
    """The pids of the processes whose parent is ``pid`` (from /proc)."""
    out = []
    for q in os.listdir('/proc'):
        if q.isdigit():
            try:
                if int(Path(f'/proc/{q}/stat').read_text().rsplit(')', 1)[1].split()[1]) == pid:
                    out.append(int(q))
            except (OSError, IndexError, ValueError):
                pass
    return out


def pid_alive(pid):
    """Whether ``pid`` runs (a zombie does not)."""
    try:
        state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except OSError:
        return False
    return state != 'Z'
