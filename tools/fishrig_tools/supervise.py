"""Supervision of a graph's processes (as ros2 launch's respawn / required): each process with its output
read line by line, its exits handled by a supervisor thread (reported, restarted or given up), the graph
stopped in order. A process that exits with code 2 (a bad parameter or file: fish_node's StartupError,
tools' usage errors) is never restarted: it would refuse the same configuration again."""

from __future__ import annotations

import os
import re
import select
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from collections import deque

from fish_node import dds
from fish_node.stop import PARENT_ENV, RELEASE_ENV, STOP_SIGNALS

from .cli import USAGE
from .graph_config import RECORDER_NAME, ROOT, SUPERVISION_DEFAULTS, GraphDied

TAIL_LINES = 40
CONFIG_ERROR = USAGE            # the exit code of a process that refused its configuration
# a ROS log line's level and stamp: '[ERROR] [1797860930.962148395] [q_agent]: bad parameter ...'
_LOG_PREFIX = re.compile(r'^\[(ERROR|FATAL|WARN|INFO|DEBUG)\] \[[0-9.]+\] ')


def respawn_env_for(env, respawn_env):
    """What of its ``respawn_env`` a restarted process gets: all of it, except a Fast DDS
    profile when the one in force is the user's own (no fishrig marker), which is left alone."""
    out = dict(respawn_env)
    current = env.get(dds.ENV_PROFILE)
    if dds.ENV_PROFILE in out and current and not dds.is_fishrig_profile(current):
        del out[dds.ENV_PROFILE]
    return out


def signals_blocked_start(cmd, env):
    """Whether ``cmd`` is one of fishrig's wrappers, which take over stop signals that are blocked
    at their start (scripts/ros2 for nodes; tools/* via scripts/exec-signals-blocked); any other
    command (the real ros2cli, for one) gets the signals as usual."""
    exe = cmd[0] if os.sep in cmd[0] else shutil.which(cmd[0], path=env.get('PATH'))
    if not exe:
        return False
    real = os.path.realpath(exe)
    return any(real.startswith(str(ROOT / sub) + os.sep) for sub in ('scripts', 'tools'))


class GraphProcess:
    """One process of the graph; its output lines go to `log` with the name in front. ``sup`` holds
    its supervision settings (see ``supervision``); ``restart()`` starts the same command again."""

    def __init__(self, name, cmd, log, width, env=None, sup=None, respawn_env=None):
        self.name = name
        self.cmd = list(cmd)
        self.tail = deque(maxlen=TAIL_LINES)
        self.stopping = False
        self.sup = dict(sup or SUPERVISION_DEFAULTS)
        self.restarts = deque()          # wall times of the restarts inside the window
        self.respawn_at = None           # when a scheduled restart is due (monotonic s)
        self.exit_seen = False           # its last exit has been handled by the supervisor
        self.given_up = False            # down for good (no respawn, or too many restarts)
        self.starts = 0
        self._log = log
        # the node stops itself if this process is killed (fish_node.stop.watch_parent)
        self._env = {**os.environ, **(env or {}), PARENT_ENV: str(os.getpid())}
        self._respawn_env = respawn_env_for(self._env, respawn_env or {})
        self._prefix = f'[{name}]'.ljust(width + 2) + ' '
        self._spawn()

    def _spawn(self):
        # fishrig's own wrappers (scripts/ros2, tools/*) start with the stop signals blocked (the mask
        # survives fork and exec): a stop sent while the child's interpreter starts, before its
        # first line blocks them itself, stays pending for the node's first import (fish_node.early)
        # instead of a KeyboardInterrupt traceback from the wrapper's line 0
        blocked = signals_blocked_start(self.cmd, self._env)
        old = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS) if blocked else None
        self._close_release()
        # the node closes its end once it has published its last message (fish_node.stop.RELEASE_ENV)
        self._release, release_w = os.pipe()
        try:
            self.proc = subprocess.Popen(self.cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL, text=True, bufsize=1, errors='replace',
                                         env={**self._env, RELEASE_ENV: str(release_w)},
                                         start_new_session=True, pass_fds=(release_w,))
        finally:
            os.close(release_w)
            if old is not None:
                signal.pthread_sigmask(signal.SIG_SETMASK, old)
        self.pid = self.proc.pid
        self.starts += 1
        self.exit_seen = False
        self._reader = threading.Thread(target=self._read, name=f'graph-{self.name}', daemon=True)
        self._reader.start()

    def _close_release(self):
        if getattr(self, '_release', None) is not None:
            os.close(self._release)
            self._release = None

    def released(self, timeout=0.0):
        """Whether the process has published its last message: it closed its release pipe (a
        fishrig node after its spin and close()) or it has exited; waits up to ``timeout`` s."""
        if self.proc.poll() is not None or self._release is None:
            return True
        ready, _, _ = select.select([self._release], [], [], max(0.0, timeout))
        return bool(ready) or self.proc.poll() is not None

    def restart(self):
        self._reader.join(1.0)
        self.respawn_at = None
        self._env.update(self._respawn_env)     # its respawn_env (configuration, node), from now on
        self._spawn()

    def _read(self):
        for line in self.proc.stdout:
            line = line.rstrip('\n')
            self.tail.append(line)
            if self._log is not None:
                self._log(self._prefix + line)

    @property
    def returncode(self):
        return self.proc.poll()

    @property
    def alive(self):
        return self.proc.poll() is None

    def send(self, sig):
        if self.proc.poll() is None:
            try:
                os.killpg(self.pid, sig)       # its own session: the node and anything it spawned
            except ProcessLookupError:
                pass

    def wait(self, timeout):
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def describe_exit(self):
        code = self.proc.poll()
        if code is None:
            return 'still running'
        if code < 0:
            try:
                sig = signal.Signals(-code).name
            except ValueError:
                sig = f'signal {-code}'
            return f'killed by {sig} (exit code {code})'
        return f'exit code {code}' + (': a configuration error' if code == CONFIG_ERROR else '')

    def error_line(self):
        """The last line it printed that says an error (else its last line), without the ROS log
        level and stamp: what a configuration error is reported with."""
        self._reader.join(1.0)
        lines = [t.strip() for t in self.tail if t.strip()]
        errors = [t for t in lines if t.startswith(('[ERROR]', '[FATAL]')) or 'error' in t.lower()]
        line = (errors or lines or ['(it printed nothing)'])[-1]
        return _LOG_PREFIX.sub('', line)

    def report(self, lines=15):
        self._reader.join(1.0)
        tail = list(self.tail)[-lines:]
        text = f'process {self.name} died: {self.describe_exit()}'
        if tail:
            text += f'; last {len(tail)} log line(s):\n' + '\n'.join('    ' + t for t in tail)
        else:
            text += ' (it printed nothing)'
        return text

class GraphHandle:
    """A running graph: `.processes` (name -> GraphProcess, recorder under 'record'), `.check()`,
    `.wait()`, `.stop()`; a context manager that stops the graph on exit."""

    def __init__(self, config, log=print):
        self.config = config
        self.log = log
        self.processes = {}
        self._tmp = tempfile.TemporaryDirectory(prefix='fishrig-graph-')
        self.stopped = False
        self.events = []                 # every death, restart and give-up: dicts (see _event)
        self.stopped_asked = False
        self.on_event = None             # callable(event dict), e.g. a ROS publisher of fishrig/events
        self._lock = threading.RLock()
        self._supervisor = None

    def start_supervisor(self, period=0.1):
        """Supervise in a thread of its own, so restarts happen whatever the caller is busy with."""
        def loop():
            while not self.stopped_asked:
                try:
                    self.supervise()
                except Exception as err:     # a supervisor that dies silently would be worse
                    if self.log is not None:
                        self.log(f'[graph] supervisor error: {err}')
                time.sleep(period)
        self._supervisor = threading.Thread(target=loop, name='graph-supervisor', daemon=True)
        self._supervisor.start()

    @property
    def nodes(self):
        return {k: p for k, p in self.processes.items() if k != RECORDER_NAME}

    def _event(self, kind, p, **extra):
        ev = {'t_wall': time.time(), 'kind': kind, 'process': p.name, 'pid': p.pid, 'start': p.starts,
              **extra}
        self.events.append(ev)
        if self.log is not None:
            text = f"[graph] {time.strftime('%H:%M:%S')} {p.name} {kind}"
            if kind == 'died':
                text += f" ({ev['exit']}); last lines:\n" + '\n'.join('    ' + t for t in ev['tail'])
            elif kind == 'respawning':
                text += f" in {ev['delay']:g} s (restart {ev['restart']} " \
                        f"of at most {p.sup['max_restarts']} " \
                        f"in {p.sup['restart_window']:g} s)"
            elif kind == 'gave_up':
                text += f": {ev['why']}"
            elif kind == 'restarted' and p._respawn_env:
                text += f" (with its respawn_env: {', '.join(sorted(p._respawn_env))})"
            self.log(text)
        if self.on_event is not None:
            try:
                self.on_event(ev)
            except Exception as err:    # an event sink must never stop the supervision
                if self.log is not None:
                    self.log(f'[graph] could not publish event: {err}')
        return ev

    def supervise(self, now=None):
        """Handle exits and due restarts (call often; check() and wait() do): see ``_handle_exit``."""
        now = time.monotonic() if now is None else now
        with self._lock:
            for p in list(self.processes.values()):
                if p.stopping or p.given_up:
                    continue
                if p.respawn_at is not None:
                    if now >= p.respawn_at and not self.stopped and not self.stopped_asked:
                        p.restart()
                        self._event('restarted', p)
                elif not p.alive and not p.exit_seen:
                    self._handle_exit(p, now)

    def _handle_exit(self, p, now):
        """A process that exited unasked is reported with its exit code and last lines, then restarted
        after respawn_delay if it may respawn and has restarted fewer than max_restarts times in
        restart_window s, else given up (down for good). Exit code 2 is a configuration error: given
        up at once with its error line, since a restart would refuse the same parameter or file."""
        p.exit_seen = True
        p._reader.join(1.0)
        self._event('died', p, exit=p.describe_exit(), code=p.returncode, tail=list(p.tail)[-10:])
        while p.restarts and now - p.restarts[0] > p.sup['restart_window']:
            p.restarts.popleft()
        extra = {}
        if p.returncode == CONFIG_ERROR:
            extra['error'] = p.error_line()
            why = f"configuration error (exit code {CONFIG_ERROR}): {extra['error']}; not restarted"
        elif not p.sup['respawn']:
            why = 'it does not respawn'
        elif len(p.restarts) >= p.sup['max_restarts']:
            why = f"{len(p.restarts)} restarts within {p.sup['restart_window']:g} s"
        else:
            p.restarts.append(now)
            p.respawn_at = now + p.sup['respawn_delay']
            self._event('respawning', p, delay=p.sup['respawn_delay'], restart=len(p.restarts))
            return
        p.given_up = True
        self._event('gave_up', p, why=why + ('; it is required: the run ends' if p.sup['required']
                                             else '; not required: the graph runs on without it'), **extra)

    def down(self):
        """Processes that are down for good (given up), required or not."""
        return [p for p in self.processes.values() if p.given_up]

    def check(self, raise_on_dead=False):
        """Required processes that are down for good (empty list: the run can go on)."""
        self.supervise()
        dead = [p for p in self.down() if p.sup['required']]
        if dead and raise_on_dead:
            raise GraphDied('\n'.join(p.report() for p in dead))
        return dead

    def wait(self, timeout=None, poll=0.2, stop_event=None):
        """Block until a process dies, `stop_event` is set or `timeout` s pass; returns check()."""
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            dead = self.check()
            if dead or (stop_event is not None and stop_event.is_set()):
                return dead
            if end is not None and time.monotonic() >= end:
                return dead
            time.sleep(poll if end is None else max(0.0, min(poll, end - time.monotonic())))

    def stop(self, timeout=10.0):
        """SIGINT to every node (reverse start order), wait up to `timeout` s for each to have
        published its last message (``released``); then SIGINT to the recorder (so it records to the
        end); wait up to `timeout` s for every exit; SIGKILL to any straggler. Returns
        {name: (exit code, killed)}; idempotent."""
        result = {}
        with self._lock:                 # no restart may start while the graph stops
            self.stopped_asked = True
            for p in self.processes.values():
                p.stopping = True
        nodes = [p for p in reversed(list(self.processes.values())) if p.name != RECORDER_NAME]
        recorder = self.processes.get(RECORDER_NAME)
        for p in nodes:
            p.send(signal.SIGINT)
        end = time.monotonic() + timeout
        # the recorder records until every node has published its last message, not until every
        # node's DDS teardown is over (one can hang there up to its stop deadline)
        for p in nodes:
            while not p.released(min(0.1, max(0.0, end - time.monotonic()))) and time.monotonic() < end:
                pass
        if recorder is not None:
            recorder.send(signal.SIGINT)
        recorder_end = time.monotonic() + timeout
        for p in nodes:
            result[p.name] = self._reap(p, end, timeout)
        if recorder is not None:
            result[recorder.name] = self._reap(recorder, recorder_end, timeout)
        for p in self.processes.values():
            p._reader.join(1.0)
            p._close_release()
        if self._supervisor is not None:
            self._supervisor.join(2.0)
        if not self.stopped:
            self._tmp.cleanup()
        self.stopped = True
        return result

    def _reap(self, p, end, timeout):
        """Wait for ``p`` to exit until ``end``, then SIGKILL it; -> (exit code, killed)."""
        code = p.wait(max(0.0, end - time.monotonic()))
        if code is not None:
            return code, False
        p.send(signal.SIGKILL)
        code = p.wait(5.0)
        if self.log is not None:
            self.log(f'[graph] {p.name} did not stop within {timeout:g} s after SIGINT: killed')
        return code, True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
        return False
