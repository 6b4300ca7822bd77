"""What the console does for a request from the page (no rclpy): mode and direction, tank, recording,
display pause, tracker tuning, background capture, calibration (clicked and ArUco), classifier
training, and the read-only Q table and snapshots.

Every request is checked here before anything happens; a refused one raises
:class:`~fish_console.server.ControlError` with a message for the page and an HTTP status. Nothing is
written before the user confirms a computed result (background, calibration, classifier): the result
waits, with its preview, under a random id for at most ``PENDING_TTL`` seconds; files go only to the
configured paths, atomically (the core's ``atomic_write`` through the savers), and the tracker is then
asked to re-read them.

The ROS side is a *port* (``console_node.ConsoleNode`` implements it; the unit tests give their own):

- ``tank`` (namespace, '' = the root) and ``tanks()``; ``switch_tank(ns)``
- ``set_mode(mode, direction) -> message`` (the agent's ``q_agent/set_mode``)
- ``set_params(node, values)`` for ``fish_tracker`` and ``virtual_fish_display`` (raises ControlError
  with the node's reason when it refuses); ``send_params(node, values) -> bool``, the same without
  waiting for the answer (False: the node is not there), for :meth:`Controller.housekeeping`, which
  runs in the node's executor and must never block it
- ``camera_frame(after_wall, timeout) -> (bgr, stamp)``: a camera frame received after ``after_wall``
- ``newest(channel) -> (bgr, stamp) | None``: the newest frame of ``camera``, ``mask`` or ``display``
- ``decode(raw) -> (bgr, stamp)``: a serialized sensor_msgs/Image (what a capture collects)
- ``pattern()``: the newest ``display/calibration_pattern`` layout (dict) or None
- ``agent_params``, ``tracker_params``: the parameters read from those nodes (dicts)
- ``info(text)``, ``warning(text)``: the node's logger
"""

from __future__ import annotations

import math
import os
import secrets
import threading
import time
from collections.abc import Callable
from typing import Any

from fish_core.calibration import CalibrationError, load_calibration, save_calibration
from fish_core.image import FrameError
from fish_core.paths import project_root
from fish_core.policies import POLICIES
from fish_core.topics import normalize_namespace
from fish_vision import markers

from . import calib, frames, overlay
from .qtable import QTableError, read_table
from .recording import Recorder, RecordingError
from .server import ControlError

PENDING_TTL = 900.0      # s a computed background/calibration/classifier waits for its confirmation
MAX_PATTERN_FRAMES = 50  # camera frames looked at for the markers of an automatic calibration
MASK_HOLD = 5.0          # s the tracker's debug image stays on after the last page stopped showing it
TRACKER_SETTINGS = {'threshold': float, 'opening_iterations': int, 'kernel_size': int}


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


def _points(data: dict, key: str, size) -> list:
    """[[u, v], ...] of the request (at most 500) inside a frame of ``size`` (w, h)."""
    w, h = size
    pts = data.get(key) or []
    if not isinstance(pts, list) or len(pts) > 500:
        raise ControlError(f'{key} must be a list of at most 500 [u, v] points')
    out = []
    for p in pts:
        if not (isinstance(p, list) and len(p) == 2
                and all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c)
                        for c in p)
                and 0 <= p[0] < w and 0 <= p[1] < h):
            raise ControlError(f'{key}: {p!r} is not a point in the {w}x{h} frame')
        out.append((float(p[0]), float(p[1])))
    return out


class Controller:
    """The console's request handling. ``params``: the console's own parameters (host, port, files,
    preview sizes, record_dir, manage_tracker_debug); ``state``: the ConsoleState the page shows."""

    def __init__(self, state, port, params: dict, recorder: Recorder | None = None,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
                 wall: Callable[[], float] = time.time):
        self.state = state
        self.port = port
        self.p = params
        self.recorder = recorder
        self.clock, self.sleep, self.wall = clock, sleep, wall
        self.pending: dict[str, dict] = {}
        self.captures: list[Capture] = []
        self.frame_waiters = 0
        self.wanted: set[str] = set()        # image channels some page shows (camera, mask, display)
        self._mask_seen = -math.inf
        self._debug_on = None                # what the console last set the tracker's debug to
        self._lock = threading.RLock()

    # --- housekeeping (the node calls it a few times a second) -----------------------------------
    def housekeeping(self):
        """Expire unconfirmed results; switch the tracker's debug image on while a page shows the mask
        and off MASK_HOLD s after (only if the console turned it on)."""
        now = self.clock()
        for pid in [k for k, v in self.pending.items() if now - v['created'] > PENDING_TTL]:
            item = self.pending.pop(pid, None)
            if item is not None:
                self.state.setup.pop(item['kind'], None)
        if self.recorder is not None:
            self.state.set(recording=self.recorder.status() if self.recorder.proc else None)
        if not self.p.get('manage_tracker_debug', True):
            return
        if 'mask' in self.wanted:
            self._mask_seen = now
        want = now - self._mask_seen < MASK_HOLD
        if want != bool(self._debug_on) and (want or self._debug_on) and self.port.send_params(
                'fish_tracker', {'debug': want}):
            self._debug_on = want            # (no tracker, as in sim: asked again at the next round)

    def channels_changed(self, wanted):
        self.wanted = set(wanted)

    def forget_tank(self):
        """A new tank is watched: its tracker's debug state is unknown, pending results are kept."""
        self._debug_on = None

    # --- control ---------------------------------------------------------------------------------
    def set_mode(self, data: dict) -> dict:
        mode = data.get('mode', '')
        direction = data.get('direction', 0)
        if mode not in ('', *POLICIES):
            raise ControlError(f'mode must be one of {", ".join(POLICIES)} (or "" to keep it), got {mode!r}')
        if isinstance(direction, bool) or direction not in (-1, 0, 1):
            raise ControlError(f'direction must be -1, 0 or +1, got {direction!r}')
        message = self.port.set_mode(mode, int(direction))
        self.port.info(f'mode request from the page: mode={mode or "(same)"} direction={direction}: '
                       f'{message}')
        return {'message': message}

    def set_tank(self, data: dict) -> dict:
        """Watch another tank: one of the namespaces seen on the network (a namespace with agent/step,
        as tools/graph --namespace puts a whole graph there)."""
        ns = data.get('namespace')
        tanks = list(self.port.tanks())
        known = {normalize_namespace(t) for t in tanks} | {self.port.tank}
        try:
            wanted = normalize_namespace(ns) if isinstance(ns, str) else None
        except ValueError:
            wanted = None
        if wanted is None or wanted not in known:
            raise ControlError(f'unknown tank {ns!r} (tanks on the network: {", ".join(tanks) or "none"})')
        self.port.switch_tank(wanted)
        return {'namespace': wanted or '/'}

    def record(self, data: dict) -> dict:
        if self.recorder is None:
            raise ControlError('recording is not available in this console', 409)
        action = data.get('action')
        try:
            if action == 'start':
                return {'recording': self.recorder.start(data.get('label', ''), self.port.tank)}
            if action == 'stop':
                return {'recording': self.recorder.stop()}
        except RecordingError as err:
            raise ControlError(str(err), 409) from None
        raise ControlError('action must be start or stop')

    # --- protocol runs started from the page (fish_console.protocol_runs) -----------------------
    def _runs(self, method: str, *args, **kw):
        """ProtocolRuns.METHOD(...), its RunError as a ControlError for the page."""
        from .protocol_runs import RunError

        if self.state.runs is None:
            raise ControlError('this console starts no protocol runs (its protocol_config is empty: '
                               'tools/graph CONFIG --console sets it)', 409)
        try:
            return getattr(self.state.runs, method)(*args, **kw)
        except RunError as err:
            raise ControlError(str(err), err.status) from None

    def protocol_start(self, data: dict) -> dict:
        from .protocol_runs import other_run

        snap = self.state.snapshot()
        st = self._runs('start', data, namespace=self.port.tank,
                        other_run=other_run(snap['protocol'], snap['protocol_age']),
                        blocked=snap['checklist']['blocked'])
        self.port.info(f'protocol run {st["run"]["name"]} started from the page ({st["run"]["protocol"]})')
        return {'message': f'started {st["run"]["protocol"]} -> {st["run"]["out"]}', 'protocol_run': st}

    def protocol_stop(self, data: dict) -> dict:
        st = self._runs('stop')
        return {'message': f'{st["run"]["name"]}: {st["run"]["state"]}', 'protocol_run': st}

    def protocol_report(self, name: str, which: str) -> tuple[bytes, str]:
        return self._runs('report_file', name, which)

    def display(self, data: dict) -> dict:
        values = {}
        if 'paused' in data:
            if not isinstance(data['paused'], bool):
                raise ControlError('paused must be true or false')
            values['paused'] = data['paused']
        if 'pattern' in data:
            if data['pattern'] not in ('none', 'aruco'):
                raise ControlError('pattern must be none or aruco')
            values['calibration_pattern'] = data['pattern']
        if not values:
            raise ControlError('give paused and/or pattern')
        self.port.set_params('virtual_fish_display', values)
        if 'paused' in values:
            self.state.set(display_paused=values['paused'])
        return {'display': values}

    def tracker(self, data: dict) -> dict:
        values = {}
        for k, v in data.items():
            kind = TRACKER_SETTINGS.get(k)
            if kind is None:
                raise ControlError(f'unknown tracker setting {k!r} ({", ".join(TRACKER_SETTINGS)})')
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ControlError(f'{k} must be a number')
            if kind is int and float(v) != int(v):
                raise ControlError(f'{k} must be a whole number')
            values[k] = kind(v)
        if not values:
            raise ControlError('nothing to set')
        self.port.set_params('fish_tracker', values)
        self.port.tracker_params.update(values)
        self.state.set(tracker_params={**self.state.tracker_params, **values})
        return {'tracker': values}

    # --- files the console writes ------------------------------------------------------------------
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

    def load_calibration(self):
        """The calibration the overlays are drawn from (none, with a warning, if it cannot be read)."""
        path = self.calibration_path()
        try:
            self.state.set_calibration(load_calibration(path), path)
        except CalibrationError as err:
            self.state.set_calibration(None, path)
            self.port.warning(f'overlays off: {err}')

    def _pend(self, kind: str, **item) -> str:
        pid = secrets.token_hex(8)
        self.pending[pid] = {'kind': kind, 'created': self.clock(), **item}
        return pid

    def _take_pending(self, data: dict, kind: str) -> dict:
        pid = data.get('id')
        item = self.pending.get(pid) if isinstance(pid, str) else None
        if item is None or item['kind'] != kind:
            raise ControlError(f'no pending {kind} with id {pid!r} (expired or already written)', 404)
        del self.pending[pid]
        return item

    def _reread(self, values: dict, done: str) -> str:
        """Ask the tracker to re-read a file it was just given; say whether it did."""
        try:
            self.port.set_params('fish_tracker', values)
            return f'; {done}'
        except ControlError as err:
            return f'; the tracker did not re-read it: {err}'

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

    # background ---------------------------------------------------------------------------------
    def background_capture(self, data: dict) -> dict:
        from fish_vision.background import median_background

        n, every = data.get('frames', 30), data.get('every', 5)
        pause = data.get('pause_display', True)
        if not (isinstance(n, int) and not isinstance(n, bool) and 3 <= n <= 200
                and isinstance(every, int) and not isinstance(every, bool) and 1 <= every <= 100):
            raise ControlError('frames must be 3..200 and every 1..100 (whole numbers)')
        if not isinstance(pause, bool):
            raise ControlError('pause_display must be true or false')
        path = self.background_path()
        if pause:
            self.port.set_params('virtual_fish_display', {'paused': True})
            self.sleep(1.0)        # a display frame or two without fish before capturing
        cap = Capture(n, every)
        with self._lock:
            self.captures.append(cap)
        try:
            if not cap.done.wait(30.0 + n * every * 0.5):
                raise ControlError(f'only {len(cap.frames)} of {n} camera frames arrived', 504)
        finally:
            with self._lock:
                self.captures.remove(cap)
            if pause:
                try:
                    self.port.set_params('virtual_fish_display', {'paused': False})
                except ControlError as err:
                    self.port.warning(f'could not resume the display: {err}')
        try:
            bg = median_background([self.port.decode(d)[0] for d in cap.frames])
        except FrameError as err:
            raise ControlError(f'no background from these frames: {err}', 422) from None
        size = [int(bg.shape[1]), int(bg.shape[0])]
        pid = self._pend('background', image=bg, preview=frames.encode_jpeg(bg, 960, 85)[0], path=path)
        self.state.setup['background'] = {'id': pid, 'path': path, 'frames': n, 'every': every, 'size': size}
        return {'id': pid, 'path': path, 'size': size, 'frames': n}

    def background_confirm(self, data: dict) -> dict:
        from fish_vision.background import save_background

        item = self._take_pending(data, 'background')
        save_background(item['path'], item['image'])
        self.port.info(f'background written to {item["path"]} (confirmed in the page)')
        self.state.setup.pop('background', None)
        msg = f'wrote {item["path"]}' + self._reread({'background_file': item['path']},
                                                    'the tracker re-read it')
        return {'message': msg}

    # calibration ----------------------------------------------------------------------------------
    def _camera(self, after_wall: float = 0.0, timeout: float = 5.0):
        with self._lock:
            self.frame_waiters += 1
        try:
            return self.port.camera_frame(after_wall, timeout)
        finally:
            with self._lock:
                self.frame_waiters -= 1

    def calibration_auto(self, data: dict) -> dict:
        import cv2
        import numpy as np

        mode = data.get('mode', 'viewport_is_display')
        if mode not in calib.MODES:
            raise ControlError(f'mode must be one of {", ".join(calib.MODES)}')
        old = self.state.calibration
        if mode == 'keep_camera_map' and old is None:
            raise ControlError('keep_camera_map needs a calibration file to keep a..d from', 409)
        self.port.set_params('virtual_fish_display', {'calibration_pattern': 'aruco'})
        detections, frame, info = [], None, None
        try:
            deadline = self.clock() + 5.0
            while self.clock() < deadline:
                info = self.port.pattern()
                if info and info.get('shown'):
                    break
                self.sleep(0.1)
            if not (info and info.get('shown')):
                raise ControlError('the display did not report its calibration pattern '
                                   '(display/calibration_pattern)', 504)
            self.sleep(0.3)                  # the camera sees the markers from the next frames on
            t0 = self.wall()
            deadline = self.clock() + 10.0
            for _ in range(MAX_PATTERN_FRAMES):   # 5 frames with markers, within 10 s and 50 frames
                if len(detections) >= 5 or self.clock() > deadline:
                    break
                frame, _ = self._camera(after_wall=t0)
                t0 = self.wall()
                det = markers.detect_markers(frame, info.get('dictionary', 'DICT_4X4_50'))
                if len(det) >= 2:
                    detections.append(det)
        finally:
            try:
                self.port.set_params('virtual_fish_display', {'calibration_pattern': 'none'})
            except ControlError as err:
                self.port.warning(f'could not switch the calibration pattern off: {err}')
        if not detections:
            raise ControlError('no ArUco markers found in the camera frames: is the display in view?', 422)
        found = markers.average_detections(detections, min_frames=max(1, len(detections) // 2))
        size = (frame.shape[1], frame.shape[0])
        try:
            cal, report = calib.fit_maps(found, info['markers'], size, info['display_size'], mode, base=old)
        except (ValueError, KeyError, TypeError) as err:
            raise ControlError(f'calibration not possible: {err}', 422) from None
        report['frames'] = len(detections)
        preview = frame.copy()
        for k, c in found.items():
            cv2.polylines(preview, [np.round(c).astype(np.int32)], True, (0, 220, 0), 2)
            cv2.putText(preview, str(k), tuple(int(v) for v in c[0]), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                        (0, 0, 255), 2)
        prims = overlay.primitives(overlay.ViewMap.camera(cal, size), 10)
        preview = overlay.draw(preview, prims, ('viewport', 'grid'))
        return self._pending_calibration(cal, report, frames.encode_jpeg(preview, 960, 85)[0])

    def calibration_manual(self, data: dict) -> dict:
        old = self.state.calibration
        try:
            size = data.get('camera_size') or list(self.state.frames.get('camera') or ())
            if not size:
                raise ControlError('no camera frame seen yet: the frame size is unknown', 409)
            display_size = tuple(old.display_size) if old is not None else (1366, 768)
            cal = calib.manual(size, display_size, data['bounds'], data.get('display_points'),
                               data.get('camera_points'), base=old)
        except (KeyError, TypeError) as err:
            raise ControlError(f'bad calibration request: {err}') from None
        except ValueError as err:
            raise ControlError(str(err), 422) from None
        frame, _ = self._camera(timeout=2.0)
        prims = overlay.primitives(overlay.ViewMap.camera(cal, (frame.shape[1], frame.shape[0])), 10)
        preview = overlay.draw(frame, prims, ('viewport', 'grid'))
        return self._pending_calibration(cal, {'clicked': True}, frames.encode_jpeg(preview, 960, 85)[0])

    def _pending_calibration(self, cal, report, preview) -> dict:
        path = self.calibration_path()
        pid = self._pend('calibration', calibration=cal, preview=preview, path=path)
        out = {'id': pid, 'path': path, 'report': report,
               'compare': calib.compare(cal, self.state.calibration)}
        self.state.setup['calibration'] = out
        return out

    def calibration_confirm(self, data: dict) -> dict:
        item = self._take_pending(data, 'calibration')
        save_calibration(item['path'], item['calibration'])
        self.port.info(f'calibration written to {item["path"]} (confirmed in the page)')
        self.state.set_calibration(item['calibration'], item['path'])
        self.state.setup.pop('calibration', None)
        msg = f'wrote {item["path"]}' + self._reread(
            {'calibration_file': item['path']},
            'the tracker re-read it (the display reads e..h when it starts)')
        return {'message': msg}

    # classifier (tools/train_classifier in the page) ----------------------------------------------
    def classifier_freeze(self, data: dict) -> dict:
        frame, stamp = self._camera(timeout=3.0)
        pid = self._pend('frame', image=frame, preview=frames.encode_jpeg(frame, 4096, 90)[0])
        return {'id': pid, 'size': [int(frame.shape[1]), int(frame.shape[0])], 'stamp': stamp}

    def classifier_train(self, data: dict) -> dict:
        from fish_vision.background import load_background
        from fish_vision.classifier import ModelError

        from . import classify

        item = self.pending.get(data.get('id')) if isinstance(data.get('id'), str) else None
        if item is None or item['kind'] != 'frame':
            raise ControlError('freeze a camera frame first (or it expired)', 404)
        frame = item['image']
        size = (frame.shape[1], frame.shape[0])
        real, virtual = _points(data, 'real', size), _points(data, 'virtual', size)
        radius = data.get('radius', 3)
        if isinstance(radius, bool) or not isinstance(radius, int) or not 1 <= radius <= 30:
            raise ControlError('radius must be a whole number of pixels, 1..30')
        lut_path = self.lut_path()
        background = None
        try:
            background = load_background(self.background_path())
        except (ControlError, FrameError):
            pass                             # without it every labelled pixel is used
        threshold = float(self.port.tracker_params.get('threshold') or 40.0)
        try:
            model, lut, report = classify.train(frame, real, virtual, radius, background, threshold)
            prev = classify.preview(frame, lut, background, threshold)
        except (ModelError, ValueError) as err:
            raise ControlError(str(err), 422) from None
        model_path = os.path.join(os.path.dirname(lut_path), 'classifier_model.npz')
        pid = self._pend('classifier', model=model, lut=lut, preview=frames.encode_jpeg(prev, 960, 85)[0],
                         path=lut_path, model_path=model_path)
        report['background_used'] = background is not None
        return {'id': pid, 'report': report, 'path': lut_path, 'model_path': model_path}

    def classifier_confirm(self, data: dict) -> dict:
        item = self._take_pending(data, 'classifier')
        item['model'].save(item['model_path'])
        item['lut'].save(item['path'])
        self.port.info(f'classifier written to {item["path"]} and {item["model_path"]} '
                       '(confirmed in the page)')
        msg = f'wrote {item["path"]} and {item["model_path"]}' + self._reread(
            {'lut_file': item['path']}, 'the tracker re-read the LUT')
        return {'message': msg}

    # --- read-only ---------------------------------------------------------------------------------
    def qtable(self) -> dict:
        params = self.port.agent_params
        if not params:
            raise ControlError('q_agent has not answered yet (parameters checkpoint, q_table)', 503)
        paths = [resolve_path(params.get(k) or '') for k in ('checkpoint', 'q_table')]
        step = self.state.step
        st = (step['w_real'], step['w_virtual']) if step and (step['w_virtual'] or 0) >= 0 else None
        try:
            table = read_table(paths, st)
        except QTableError as err:
            raise ControlError(str(err), 422) from None
        if table is None:
            raise ControlError('the agent has no Q table file (checkpoint and q_table are empty or absent)',
                               404)
        return table

    def snapshot_png(self, channel: str, layers) -> bytes:
        import cv2

        got = self.port.newest(channel)
        if got is None:
            raise ControlError(f'no {channel} frame yet', 404)
        img = got[0]
        st = self.state
        cal = st.calibration
        if cal is not None and channel in ('camera', 'mask') and layers:
            prims = overlay.primitives(overlay.ViewMap.camera(cal, (img.shape[1], img.shape[0])),
                                       int((st.step or {}).get('num_cells') or 10), st.step,
                                       st.centroid[:2] if st.centroid else None,
                                       st.virtual[:2] if st.virtual else None)
            img = overlay.draw(img, prims, [x for x in layers if x in overlay.LAYERS])
        ok, buf = cv2.imencode('.png', img)
        if not ok:
            raise ControlError('the snapshot could not be encoded', 500)
        return buf.tobytes()

    def close(self):
        if self.recorder is not None:
            self.recorder.close()
        if self.state.runs is not None:
            self.state.runs.close()


__all__: list[Any] = ['Capture', 'ControlError', 'Controller', 'PENDING_TTL', 'resolve_path']
