"""ArUco calibration pattern (no rclpy): markers at known display pixels, drawn and found again.

The console's automatic calibration asks the display to show this pattern (runtime parameter
``calibration_pattern:=aruco``), finds the markers in camera frames (``detect_markers``,
``average_detections``) and fits the maps of the paper's section 2.3 from where each known corner is
seen (fish_console.calib). The layout is published with the pattern
(``display/calibration_pattern``, JSON), so the console never has to guess it.

Coordinates are OpenCV's pixel-centre convention (pixel i covers [i - 0.5, i + 0.5]): a marker drawn on
pixels x0 .. x0 + s - 1 has its outer corners at x0 - 0.5 and x0 + s - 0.5, which is where
cv2.aruco's detector reports them; corners are listed top-left, top-right, bottom-right, bottom-left.
"""

from __future__ import annotations

import cv2
import numpy as np

DICTIONARY = 'DICT_4X4_50'
PATTERNS = ('none', 'aruco')


def dictionary(name=DICTIONARY):
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def marker_layout(display_size, cols=4, rows=3, size_frac=0.16, margin_frac=0.05):
    """Markers on a cols x rows grid over the display: [{'id', 'corners': [[x, y] x 4]}, ...].

    ``size_frac`` is the marker side as a fraction of the display height, ``margin_frac`` the distance
    of the outer markers from the edges (fraction of each dimension); sides and positions are whole
    pixels. Raises ValueError if the markers would not fit or overlap."""
    width, height = (int(v) for v in display_size)
    side = int(round(size_frac * height))
    if side < 12:
        raise ValueError(f'markers of {side} px are too small to be found (display {width}x{height})')
    mx, my = int(round(margin_frac * width)), int(round(margin_frac * height))
    xs = np.linspace(mx, width - mx - side, cols).round().astype(int)
    ys = np.linspace(my, height - my - side, rows).round().astype(int)
    if (
        xs[0] < 0
        or ys[0] < 0
        or (cols > 1 and np.diff(xs).min() < side * 1.25)
        or (rows > 1 and np.diff(ys).min() < side * 1.25)
    ):
        raise ValueError(f'{cols}x{rows} markers of {side} px do not fit on a {width}x{height} display')
    out = []
    for r, y0 in enumerate(ys):
        for c, x0 in enumerate(xs):
            x, y, s = float(x0) - 0.5, float(y0) - 0.5, float(side)
            out.append({'id': r * cols + c, 'corners': [[x, y], [x + s, y], [x + s, y + s], [x, y + s]]})
    return out


def render_pattern(display_size, layout, background=(255, 255, 255), name=DICTIONARY):
    """The display frame (BGR uint8) showing ``layout``'s markers on a white background (the quiet
    zone the detector needs)."""
    width, height = (int(v) for v in display_size)
    frame = np.empty((height, width, 3), np.uint8)
    frame[:] = background
    d = dictionary(name)
    for m in layout:
        (x, y), (x1, _), _, _ = m['corners']
        side = int(round(x1 - x))
        x0, y0 = int(round(x + 0.5)), int(round(y + 0.5))
        img = cv2.aruco.generateImageMarker(d, int(m['id']), side)
        frame[y0 : y0 + side, x0 : x0 + side] = img[:, :, None]
    return frame


def detect_markers(frame: np.ndarray, name: str = DICTIONARY) -> dict[int, np.ndarray]:
    """{marker id: (4, 2) corners in frame pixels (TL, TR, BR, BL)} found in a BGR or grey frame."""
    if frame.ndim == 3:
        frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(dictionary(name), params)
    corners, ids, _ = detector.detectMarkers(frame)
    if ids is None:
        return {}
    found = {}
    for c, i in zip(corners, ids.ravel()):
        if int(i) in found:  # the same id twice: neither can be trusted
            found[int(i)] = None
        else:
            found[int(i)] = c.reshape(4, 2).astype(float)
    return {k: v for k, v in found.items() if v is not None}


def average_detections(detections: list[dict[int, np.ndarray]], min_frames: int = 1) -> dict[int, np.ndarray]:
    """Mean corners of each marker over several frames (noise averages out); markers seen in fewer
    than ``min_frames`` frames are left out."""
    ids = {}
    for det in detections:
        for k, v in det.items():
            ids.setdefault(k, []).append(v)
    return {k: np.mean(v, axis=0) for k, v in ids.items() if len(v) >= min_frames}
