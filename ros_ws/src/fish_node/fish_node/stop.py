"""Ctrl-C that always works: SIGINT / SIGTERM handled in a thread of their own, with a deadline.

The problem (issue 11, item 7). rclpy's own handling raises ``KeyboardInterrupt`` in the main thread at
the next bytecode and shuts the context down from a C++ thread. That fails in three ways:

- a main thread blocked in C (a Fast DDS participant being created or destroyed, a camera being
  opened, ``time.sleep`` in a constructor) does not see the signal until the call returns: the
  signal is delivered to any thread, usually not the main one, so the call is not even interrupted.
  Fast DDS 2.14 waits 2 s on each shared-memory port mutex that a SIGKILLed process left locked
  (``/dev/shm/sem.fastrtps_port*_mutex``), when it opens a port and again when it removes it, so a
  node next to such leftovers needs seconds to stop after SIGINT while printing nothing;
- the exception lands at an arbitrary point: inside rclpy's executor constructor (``Exception
  ignored in: Executor.__del__``), inside a finalizer where it is swallowed, or during the imports
  (a traceback instead of a normal stop);
- nothing bounds the time the clean-up takes.

:class:`StopGuard` instead lets the signal only write a byte into a wake-up pipe (Python's C-level
handler does that from whatever thread received it, ``signal.set_wakeup_fd``); a watcher thread reads
the pipe at once and calls the stop callbacks (wake the executor). The main thread sees no exception;
it finds the stop requested (``requested``) and leaves through its normal clean-up. If the process
is still alive ``grace`` seconds after the signal (the clean-up hangs in DDS, a constructor blocks in
a driver), it prints one line and ends with ``_exit``; a second signal ends it at once.

That deadline cannot be a Python thread: rclpy holds the GIL while Fast DDS creates or destroys a
participant, so no Python code runs during exactly the stalls it is there for. It is a small C
library (``native/fishrig_stop.c``, built by scripts/setup into ``$VIRTUAL_ENV/lib``) whose signal
handler posts a semaphore to a watcher thread of its own and then calls Python's handler. Without
the library (not built) a Python thread keeps the deadline, which then only holds while the GIL is
free. Force callbacks (a supervisor that kills its children) need Python: with any registered, a
Python deadline 0.25 s before the native one runs them and exits; the native one still ends the
process if the GIL is not free by then.

``fish_node.run`` uses the guard for every node; the tools (record, play, protocol) install it around
their main loops. No rclpy import here.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: seconds from the first signal to a forced exit (the normal stop of a node takes 0.1-0.7 s)
DEFAULT_GRACE = 1.5
#: FISHRIG_STOP_EARLY=<exit code>: set by `ros2 run` (scripts/ros2, which also blocks the stop
#: signals across the exec) for a fish_node executable and by the tools/ wrappers: a Ctrl-C during the
#: imports ends the process quietly with that code (fish_node.early) instead of a KeyboardInterrupt
EARLY_ENV = 'FISHRIG_STOP_EARLY'
FORCED_TEXT = 'still stopping'
#: FISHRIG_PARENT_PID=<pid>: set by tools/graph for the processes it starts: when that parent is gone
#: (tools/graph or tools/protocol killed with SIGKILL: nothing of theirs runs to stop the nodes, which
#: sit in sessions of their own), the process stops itself as on SIGTERM instead of running on orphaned
PARENT_ENV = 'FISHRIG_PARENT_PID'
PARENT_POLL = 0.5           # s between checks of the parent
#: FISHRIG_RELEASE_FD=<fd>: set by tools/graph for the processes it starts: the write end of a pipe
#: that the node closes once it has published its last message (its spin is over and ``close()`` ran),
#: before the DDS teardown. The graph stops its recorder then, not when the node's process is gone:
#: a teardown that hangs until the stop deadline no longer delays the recorder's own stop
RELEASE_ENV = 'FISHRIG_RELEASE_FD'
#: the native deadline (see the module docstring); FISHRIG_STOP_LIB overrides the path
NATIVE_LIB = 'libfishrig_stop.so'


def native_library():
    """The loaded C deadline library, or None when it is not built."""
    global _NATIVE
    if _NATIVE is None:
        path = os.environ.get('FISHRIG_STOP_LIB') or str(Path(sys.prefix) / 'lib' / NATIVE_LIB)
        try:
            lib = ctypes.CDLL(path)
            lib.fishrig_stop_install.argtypes = [ctypes.c_char_p, ctypes.c_double, ctypes.c_int, ctypes.c_int]
            lib.fishrig_stop_install.restype = ctypes.c_int
            lib.fishrig_stop_stage.argtypes = [ctypes.c_char_p]
            _NATIVE = lib
        except (OSError, AttributeError):
            _NATIVE = False
    return _NATIVE or None


_NATIVE = None
_GUARD = None               # the process's installed guard (stop_requested, take_stop)


def stop_requested() -> bool:
    """Whether the installed StopGuard has seen a stop signal (False without a guard)."""
    return _GUARD is not None and _GUARD.requested.is_set()


def take_stop() -> bool:
    """True once, the first time it is called after a stop signal: a loop that can unwind safely
    there (tools/protocol's driver) raises KeyboardInterrupt at that known point, not at a random one."""
    global _TAKEN
    if stop_requested() and not _TAKEN:
        _TAKEN = True
        return True
    return False


_TAKEN = False


class StopGuard:
    """Handle SIGINT and SIGTERM as a stop request (see the module docstring).

    ``name`` prefixes the forced-exit line; ``grace`` is the deadline in seconds (``None``: none);
    ``exit_code`` is the code of a forced exit. ``interrupt_main``: also raise KeyboardInterrupt in
    the main thread, as Python's default handler does (a tool whose clean-up unwinds from it; the
    guard then only adds the deadline). ``second_signal_exits=False``: a second signal is handled in
    Python, after the force callbacks (a supervisor that must kill its children first). Install it
    from the main thread, as early as possible:
    ``guard = StopGuard('fish_tracker').install()``.
    """

    def __init__(self, name: str, grace: float | None = DEFAULT_GRACE, exit_code: int = 0,
                 interrupt_main: bool = False, native: bool = True, second_signal_exits: bool = True):
        self.name = name
        self.grace = grace
        self.exit_code = exit_code
        self.interrupt_main = interrupt_main
        self.second_signal_exits = second_signal_exits
        self.native = None              # the C deadline, once installed
        self.requested = threading.Event()      # a stop signal arrived
        self.signal_name: str | None = None
        self.signal_time: float | None = None   # time.monotonic() of the first signal
        self._stage = 'starting'
        self._on_stop: list[Callable[[], object]] = []
        self._on_force: list[Callable[[], object]] = []
        self._lock = threading.Lock()
        self._finished = threading.Event()
        self._installed = False
        self._want_native = native
        self._read_fd = self._write_fd = -1
        self._old_wakeup_fd = -1
        self._old_handlers: dict = {}

    # -- set-up ------------------------------------------------------------------------------------
    def install(self) -> StopGuard:
        if self._installed:
            return self
        if threading.current_thread() is not threading.main_thread():
            raise RuntimeError('StopGuard.install() must run in the main thread')
        self._read_fd, self._write_fd = os.pipe()
        os.set_blocking(self._write_fd, False)
        handler = _interrupt_in_main_thread if self.interrupt_main else _ignore_in_main_thread
        for sig in STOP_SIGNALS:
            self._old_handlers[sig] = signal.signal(sig, handler)
        self._old_wakeup_fd = signal.set_wakeup_fd(self._write_fd, warn_on_full_buffer=False)
        threading.Thread(target=self._watch, name=f'{self.name}-stop-guard', daemon=True).start()
        if self._want_native and self.grace is not None:
            lib = native_library()
            second_exits = 1 if self.second_signal_exits else 0
            if lib is not None and lib.fishrig_stop_install(self.name.encode(), float(self.grace),
                                                            int(self.exit_code), second_exits) == 0:
                self.native = lib       # over Python's handler, which it calls in turn
        self._installed = True
        global _GUARD
        _GUARD = self
        # `ros2 run` may have started us with the signals blocked (see EARLY_ENV): one that arrived
        # during the imports is pending and is delivered now, to the handler just installed
        if os.environ.pop(EARLY_ENV, None) is not None or _blocked():
            signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
        watch_parent(os.environ)
        return self

    def uninstall(self):
        """Restore the previous handlers (a test or a tool that goes on without the guard)."""
        if not self._installed:
            return
        if self.native is not None:
            self.native.fishrig_stop_uninstall()
        signal.set_wakeup_fd(self._old_wakeup_fd)
        for sig, handler in self._old_handlers.items():
            signal.signal(sig, handler)
        self._installed = False
        self._finished.set()
        os.close(self._write_fd)         # the watcher's read returns b'' and it ends

    def on_stop(self, callback: Callable[[], object]) -> None:
        """Call ``callback()`` (in the guard's thread) when the stop is requested; at once if it was."""
        with self._lock:
            self._on_stop.append(callback)
            late = self.requested.is_set()
        if late:
            _call(callback)

    def on_force(self, callback: Callable[[], object]) -> None:
        """Call ``callback()`` right before a forced exit (e.g. kill the processes this one started);
        needs the GIL (see the module docstring)."""
        with self._lock:
            self._on_force.append(callback)

    def stage(self, what: str) -> None:
        """Name what the process does now (shown in the forced-exit line: 'destroying the node')."""
        self._stage = what
        if self.native is not None:
            self.native.fishrig_stop_stage(what.encode(errors='replace'))

    def finished(self) -> None:
        """The normal stop is over: no forced exit from now on."""
        if self.native is not None:
            self.native.fishrig_stop_finished()
        self._finished.set()

    def request(self, why: str = 'request') -> None:
        """Request the stop from the program itself (as a signal would; no deadline)."""
        self._stop(why, deadline=False)

    # -- the guard thread --------------------------------------------------------------------------
    def _watch(self):
        numbers = {int(s): s for s in STOP_SIGNALS}
        while True:
            try:
                data = os.read(self._read_fd, 64)
            except OSError:
                return
            if not data:
                return
            for byte in data:
                if byte in numbers:
                    self._on_signal(numbers[byte])

    def _on_signal(self, sig):
        if self._finished.is_set():
            return
        if self.requested.is_set() and self.signal_time is not None:
            self._force(f'second {sig.name}')
            return
        self.signal_name = sig.name
        self.signal_time = time.monotonic()
        self._stop(sig.name, deadline=True)

    def _stop(self, why, deadline):
        with self._lock:
            first = not self.requested.is_set()
            self.requested.set()
            callbacks = list(self._on_stop) if first else []
        for callback in callbacks:
            _call(callback)
        if deadline and self.grace is not None and (self.native is None or self._on_force):
            threading.Thread(target=self._deadline, name=f'{self.name}-stop-deadline', daemon=True).start()

    def _deadline(self):
        early = 0.25 if self.native is not None else 0.0    # before the native one (force callbacks)
        if not self._finished.wait(max(0.0, self.grace - early)):
            self._force(f'{time.monotonic() - (self.signal_time or 0):.1f} s after {self.signal_name}')

    def _force(self, why):
        if self._finished.is_set():
            return
        line = f'[{self.name}] {FORCED_TEXT} {why} ({self._stage}); exiting now\n'
        try:
            os.write(2, line.encode())
        except OSError:
            pass
        with self._lock:
            callbacks = list(self._on_force)
        for callback in callbacks:
            _call(callback)
        _flush_briefly()
        os._exit(self.exit_code)


def watch_parent(environ=os.environ) -> bool:
    """With ``FISHRIG_PARENT_PID`` naming this process's parent: a daemon thread that sends the
    process SIGTERM (a normal stop, with the guard's deadline) once the parent has gone (the process
    is re-parented). The variable is taken out of the environment, so the process's own children do
    not watch a grandparent. Returns whether a watch was started."""
    value = environ.pop(PARENT_ENV, None)
    if value is None or not value.isdigit() or int(value) != os.getppid():
        return False
    parent = int(value)

    def watch():
        while os.getppid() == parent:
            time.sleep(PARENT_POLL)
        try:
            os.write(2, f'parent process {parent} gone: stopping\n'.encode())
        except OSError:
            pass
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name='parent-watch', daemon=True).start()
    return True


def take_release_fd(environ=os.environ) -> int | None:
    """The ``FISHRIG_RELEASE_FD`` pipe end this process got from tools/graph (None: none), taken out
    of the environment and made non-inheritable, so only this process holds it."""
    value = environ.pop(RELEASE_ENV, None)
    if value is None or not value.isdigit():
        return None
    fd = int(value)
    try:
        os.set_inheritable(fd, False)
    except OSError:             # not open (a process started some other way with the variable set)
        return None
    return fd


def release_supervisor(fd: int | None) -> None:
    """Tell tools/graph that this process has published its last message (close the pipe end)."""
    if fd is not None:
        try:
            os.close(fd)
        except OSError:
            pass


def exit_now(code: int):
    """End the process now: flush stdout and stderr, then ``os._exit``, skipping the interpreter's
    finalization, where Fast DDS's static teardown costs 0.2-0.4 s and can crash after peers were
    killed (ros2/rmw_fastrtps#761). For a node or tool whose run is over (its files closed)."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:           # a closed pipe: nothing more can be said anyway
            pass
    os._exit(code)


def _ignore_in_main_thread(signum, frame):
    """The Python-level handler: the watcher thread has already seen the signal (wake-up fd)."""


def _interrupt_in_main_thread(signum, frame):
    raise KeyboardInterrupt


def kill_children(sig=signal.SIGKILL) -> list[int]:
    """Send ``sig`` to the process group of every child of this process (tools/graph starts each
    node in a session of its own); a supervisor's force callback. Returns the pids."""
    me = str(os.getpid())
    pids = []
    for pid in os.listdir('/proc'):
        if not pid.isdigit():
            continue
        try:
            with open(f'/proc/{pid}/stat') as fh:
                fields = fh.read().rsplit(')', 1)[1].split()
        except OSError:
            continue
        if fields[1] == me:                 # ppid
            pids.append(int(pid))
            targets = [(os.kill, int(pid))]
            if int(fields[2]) != os.getpgrp():      # its own group (never ours)
                targets.insert(0, (os.killpg, int(fields[2])))
            for kill, target in targets:
                try:
                    kill(target, sig)
                except (ProcessLookupError, PermissionError):
                    pass
    return pids


def _blocked() -> bool:
    try:
        return bool(set(signal.pthread_sigmask(signal.SIG_BLOCK, [])) & set(STOP_SIGNALS))
    except (AttributeError, OSError):
        return False


def _call(callback):
    try:
        callback()
    except Exception as err:   # a stop callback must not keep the others from running
        try:
            os.write(2, f'stop callback {callback!r} failed: {err}\n'.encode())
        except OSError:
            pass


def _flush_briefly(timeout=0.2):
    """Flush Python's stdout/stderr buffers unless the main thread holds them (never wait long)."""
    def flush():
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:
                pass
    t = threading.Thread(target=flush, daemon=True)
    t.start()
    t.join(timeout)
