"""The colour classifier from the page (no rclpy; tools/train_classifier's procedure,
fish_console.classify's training): freeze a camera frame, click real and virtual fish, train,
preview, write the LUT and the model only when confirmed."""

from __future__ import annotations

import math
import os

from fish_core.image import FrameError

from . import frames
from .router import ControlError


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


class ClassifierSetup:
    def __init__(self, bench):
        self.bench = bench
        self.state, self.port = bench.state, bench.port

    def classifier_freeze(self, data: dict) -> dict:
        frame, stamp = self.bench.camera(timeout=3.0)
        pid = self.bench.pend('frame', image=frame, preview=frames.encode_jpeg(frame, 4096, 90)[0])
        return {'id': pid, 'size': [int(frame.shape[1]), int(frame.shape[0])], 'stamp': stamp}

    def classifier_train(self, data: dict) -> dict:
        from fish_vision.classifier import ModelError

        from . import classify

        item = self.bench.pending.get(data.get('id')) if isinstance(data.get('id'), str) else None
        if item is None or item['kind'] != 'frame':
            raise ControlError('freeze a camera frame first (or it expired)', 404)
        frame = item['image']
        size = (frame.shape[1], frame.shape[0])
        real, virtual = _points(data, 'real', size), _points(data, 'virtual', size)
        radius = data.get('radius', 3)
        if isinstance(radius, bool) or not isinstance(radius, int) or not 1 <= radius <= 30:
            raise ControlError('radius must be a whole number of pixels, 1..30')
        lut_path = self.bench.lut_path()
        background = self._background()
        threshold = float(self.port.tracker_params.get('threshold') or 40.0)
        try:
            model, lut, report = classify.train(frame, real, virtual, radius, background, threshold)
            prev = classify.preview(frame, lut, background, threshold)
        except (ModelError, ValueError) as err:
            raise ControlError(str(err), 422) from None
        model_path = os.path.join(os.path.dirname(lut_path), 'classifier_model.npz')
        pid = self.bench.pend('classifier', model=model, lut=lut, path=lut_path, model_path=model_path,
                              preview=frames.encode_jpeg(prev, 960, 85)[0])
        report['background_used'] = background is not None
        return {'id': pid, 'report': report, 'path': lut_path, 'model_path': model_path}

    def _background(self):
        """The tracker's background image, or None (then every labelled pixel is used)."""
        from fish_vision.background import load_background

        try:
            return load_background(self.bench.background_path())
        except (ControlError, FrameError):
            return None

    def classifier_confirm(self, data: dict) -> dict:
        item = self.bench.take_pending(data, 'classifier')
        item['model'].save(item['model_path'])
        item['lut'].save(item['path'])
        self.port.info(f'classifier written to {item["path"]} and {item["model_path"]} '
                       '(confirmed in the page)')
        msg = f'wrote {item["path"]} and {item["model_path"]}' + self.bench.reread(
            {'lut_file': item['path']}, 'the tracker re-read the LUT')
        return {'message': msg}


POSTS = (
    ('/api/classifier/freeze', 'classifier_freeze'),
    ('/api/classifier/train', 'classifier_train'),
    ('/api/classifier/confirm', 'classifier_confirm'),
)
