"""Calibration from the page (no rclpy; tools/calibrate's procedure, fish_console.calib's maths): by
clicked boundaries and points, or automatically from the ArUco markers the display shows; previewed
(the new viewport and grid on the camera frame), written only when confirmed."""

from __future__ import annotations

from fish_core.calibration import CalibrationError, load_calibration, save_calibration
from fish_vision import markers

from . import calib, frames, overlay
from .router import ControlError

MAX_PATTERN_FRAMES = 50  # camera frames looked at for the markers of an automatic calibration


class CalibrationSetup:
    def __init__(self, bench):
        self.bench = bench
        self.state, self.port = bench.state, bench.port

    def load_calibration(self):
        """The calibration the overlays are drawn from (none, with a warning, if it cannot be read)."""
        path = self.bench.calibration_path()
        try:
            self.state.set_calibration(load_calibration(path), path)
        except CalibrationError as err:
            self.state.set_calibration(None, path)
            self.port.warning(f'overlays off: {err}')

    def calibration_auto(self, data: dict) -> dict:
        mode = data.get('mode', 'viewport_is_display')
        if mode not in calib.MODES:
            raise ControlError(f'mode must be one of {", ".join(calib.MODES)}')
        old = self.state.calibration
        if mode == 'keep_camera_map' and old is None:
            raise ControlError('keep_camera_map needs a calibration file to keep a..d from', 409)
        self.port.set_params('virtual_fish_display', {'calibration_pattern': 'aruco'})
        try:
            info = self._shown_pattern()
            detections, frame = self._detect(info)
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
        return self._pending(cal, report, _marker_preview(frame, found, cal, size))

    def _shown_pattern(self) -> dict:
        """The display's report of the pattern it shows (display/calibration_pattern), within 5 s."""
        info = None
        deadline = self.bench.clock() + 5.0
        while self.bench.clock() < deadline:
            info = self.port.pattern()
            if info and info.get('shown'):
                break
            self.bench.sleep(0.1)
        if not (info and info.get('shown')):
            raise ControlError('the display did not report its calibration pattern '
                               '(display/calibration_pattern)', 504)
        return info

    def _detect(self, info: dict):
        """(detections of frames with at least 2 markers, the last frame): 5 such frames, within 10 s
        and MAX_PATTERN_FRAMES frames."""
        detections, frame = [], None
        self.bench.sleep(0.3)            # the camera sees the markers from the next frames on
        t0 = self.bench.wall()
        deadline = self.bench.clock() + 10.0
        for _ in range(MAX_PATTERN_FRAMES):
            if len(detections) >= 5 or self.bench.clock() > deadline:
                break
            frame, _ = self.bench.camera(after_wall=t0)
            t0 = self.bench.wall()
            det = markers.detect_markers(frame, info.get('dictionary', 'DICT_4X4_50'))
            if len(det) >= 2:
                detections.append(det)
        return detections, frame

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
        frame, _ = self.bench.camera(timeout=2.0)
        prims = overlay.primitives(overlay.ViewMap.camera(cal, (frame.shape[1], frame.shape[0])), 10)
        preview = overlay.draw(frame, prims, ('viewport', 'grid'))
        return self._pending(cal, {'clicked': True}, frames.encode_jpeg(preview, 960, 85)[0])

    def _pending(self, cal, report, preview) -> dict:
        path = self.bench.calibration_path()
        pid = self.bench.pend('calibration', calibration=cal, preview=preview, path=path)
        out = {'id': pid, 'path': path, 'report': report,
               'compare': calib.compare(cal, self.state.calibration)}
        self.state.setup['calibration'] = out
        return out

    def calibration_confirm(self, data: dict) -> dict:
        item = self.bench.take_pending(data, 'calibration')
        save_calibration(item['path'], item['calibration'])
        self.port.info(f'calibration written to {item["path"]} (confirmed in the page)')
        self.state.set_calibration(item['calibration'], item['path'])
        self.state.setup.pop('calibration', None)
        msg = f'wrote {item["path"]}' + self.bench.reread(
            {'calibration_file': item['path']},
            'the tracker re-read it (the display reads e..h when it starts)')
        return {'message': msg}


def _marker_preview(frame, found, cal, size) -> bytes:
    """JPEG of the frame with the markers found (outline, id) and the new viewport and grid."""
    import cv2
    import numpy as np

    preview = frame.copy()
    for k, c in found.items():
        cv2.polylines(preview, [np.round(c).astype(np.int32)], True, (0, 220, 0), 2)
        cv2.putText(preview, str(k), tuple(int(v) for v in c[0]), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                    (0, 0, 255), 2)
    prims = overlay.primitives(overlay.ViewMap.camera(cal, size), 10)
    preview = overlay.draw(preview, prims, ('viewport', 'grid'))
    return frames.encode_jpeg(preview, 960, 85)[0]


POSTS = (
    ('/api/calibration/auto', 'calibration_auto'),
    ('/api/calibration/manual', 'calibration_manual'),
    ('/api/calibration/confirm', 'calibration_confirm'),
)
