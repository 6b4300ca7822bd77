"""What the console's set-up concerns share (no rclpy): the rig port, the configured files, camera
frames on demand, and computed results waiting for their confirmation.

Nothing is written before the user confirms a computed result (background, calibration, classifier):
the result waits, with its preview, under a random id for at most ``PENDING_TTL`` seconds; files go
only to the configured paths, atomically (the core's ``atomic_write`` through the savers), and the
tracker is then asked to re-read them.
"""

from __future__ import annotations

import os
import secrets
import threading
import time
from collections.abc import Callable

from fish_core.paths import project_root

from .router import ControlError, bytes_response

PENDING_TTL = 900.0      # s a computed background/calibration/classifier waits for its confirmation


def resolve_path(path: str) -> str:
    """A configured file: relative paths are taken from $FISHRIG_ROOT (as graph configurations name
    them), '' stays ''."""
    if not path:
        return path
    return path if os.path.isabs(path) else str(project_root() / path)


class Capture:
    """Every ``every``-th camera frame until ``n`` are kept (offered by the node's topic reader)."""

    def __init__(self, n: int, every: int):
        self.n, self.every = n, every
        self.count = 0
        self.frames: list = []
        self.done = threading.Event()

    def offer(self, data, published: int = 1):
        """A camera frame; ``published``: frames the camera published since the previous one offered
        (the reader keeps only the newest, so some may have gone by untaken)."""
        if self.done.is_set():
            return
        self.count += published
        if not self.frames or self.count >= self.every:
            self.frames.append(data)
            self.count = 0
            if len(self.frames) >= self.n:
                self.done.set()


class Workbench:
    """``state``: the ConsoleState the page shows; ``port``: the ROS side (control.py lists what it
    offers); ``params``: the console's own parameters; ``new_capture(n, every)``: a Capture."""

    def __init__(self, state, port, params: dict, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep, wall: Callable[[], float] = time.time,
                 new_capture: Callable[[int, int], Capture] = Capture):
        self.state, self.port, self.p = state, port, params
        self.clock, self.sleep, self.wall = clock, sleep, wall
        self.new_capture = new_capture
        self.pending: dict[str, dict] = {}
        self.captures: list[Capture] = []
        self.frame_waiters = 0
        self._lock = threading.RLock()

    # --- results waiting for their confirmation ------------------------------------------------
    def pend(self, kind: str, **item) -> str:
        pid = secrets.token_hex(8)
        self.pending[pid] = {'kind': kind, 'created': self.clock(), **item}
        return pid

    def take_pending(self, data: dict, kind: str) -> dict:
        pid = data.get('id')
        item = self.pending.get(pid) if isinstance(pid, str) else None
        if item is None or item['kind'] != kind:
            raise ControlError(f'no pending {kind} with id {pid!r} (expired or already written)', 404)
        del self.pending[pid]
        return item

    def expire(self):
        """Unconfirmed results older than PENDING_TTL go, and their set-up panel with them."""
        now = self.clock()
        for pid in [k for k, v in self.pending.items() if now - v['created'] > PENDING_TTL]:
            item = self.pending.pop(pid, None)
            if item is not None:
                self.state.setup.pop(item['kind'], None)

    def discard(self, data: dict) -> dict:
        pid = data.get('id')
        item = self.pending.pop(pid, None) if isinstance(pid, str) else None
        if item is None:
            raise ControlError(f'nothing pending with id {pid!r}', 404)
        self.state.setup.pop(item['kind'], None)
        return {'discarded': pid}

    def preview(self, pid: str) -> bytes:
        item = self.pending.get(pid)
        if item is None:
            raise ControlError('no such preview', 404)
        return item['preview']

    # --- camera frames -------------------------------------------------------------------------
    def camera(self, after_wall: float = 0.0, timeout: float = 5.0):
        """(bgr, stamp) of a camera frame received after ``after_wall``."""
        with self._lock:
            self.frame_waiters += 1
        try:
            return self.port.camera_frame(after_wall, timeout)
        finally:
            with self._lock:
                self.frame_waiters -= 1

    def collect(self, n: int, every: int, timeout: float) -> list:
        """Every ``every``-th camera frame until ``n`` (raw messages); ControlError 504 if they do not
        all come within ``timeout`` s."""
        cap = self.new_capture(n, every)
        with self._lock:
            self.captures.append(cap)
        try:
            if not cap.done.wait(timeout):
                raise ControlError(f'only {len(cap.frames)} of {n} camera frames arrived', 504)
        finally:
            with self._lock:
                self.captures.remove(cap)
        return cap.frames

    # --- the files the console writes ----------------------------------------------------------
    def _path(self, key: str, what: str) -> str:
        path = self.p.get(key) or self.port.tracker_params.get(key) or ''
        if not path:
            raise ControlError(f"no {what} file configured (the console's {key}, or the tracker's)", 409)
        return resolve_path(path)

    def background_path(self) -> str:
        return self._path('background_file', 'background')

    def lut_path(self) -> str:
        return self._path('lut_file', 'classifier LUT')

    def calibration_path(self) -> str:
        path = (self.p.get('calibration_file') or self.port.tracker_params.get('calibration_file')
                or os.path.join('config', 'calibration.yaml'))
        return resolve_path(path)

    def reread(self, values: dict, done: str) -> str:
        """Ask the tracker to re-read a file it was just given; say whether it did."""
        try:
            self.port.set_params('fish_tracker', values)
            return f'; {done}'
        except ControlError as err:
            return f'; the tracker did not re-read it: {err}'


# --- its routes (router.py): nothing pending is written; a preview is read-only -------------------
def _preview(request, controller):
    return bytes_response(controller.preview(request.path_params['pid']), 'image/jpeg')


POSTS = (('/api/discard', 'discard'),)
READS = ('preview',)
GETS = (('/api/preview/{pid:str}.jpg', _preview),)
