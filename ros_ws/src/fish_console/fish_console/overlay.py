"""Overlays on the camera and display views (no rclpy): where the viewport, the cell grid, the target
cell, the real centroid and the virtual group are, in the pixels of a given frame.

Paper section 2.3: x_viewport = a u + b (camera pixel u at the calibration's camera_size), display
pixel = e x_viewport + f. A frame of another size than camera_size is rescaled (as the tracker does).
The page draws these primitives on a canvas over the JPEG; :func:`draw` draws them with OpenCV for
a snapshot file. Primitive coordinates are in the frame's own pixels (pixel-centre convention).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

LAYERS = ('viewport', 'grid', 'target', 'real', 'virtual')
COLOURS_BGR = {
    'viewport': (0, 220, 255),
    'grid': (200, 200, 200),
    'target': (60, 200, 60),
    'real': (255, 140, 40),
    'virtual': (40, 90, 255),
}


def _finite(*values):
    return all(v is not None and isinstance(v, (int, float)) and math.isfinite(v) for v in values)


class ViewMap:
    """viewport (x, y) -> pixel of one view (camera frame or display frame)."""

    def __init__(self, sx, ox, sy, oy, size):
        self.sx, self.ox, self.sy, self.oy = float(sx), float(ox), float(sy), float(oy)
        self.size = (int(size[0]), int(size[1]))

    @classmethod
    def camera(cls, cal, frame_size):
        """u_frame = (x - b) / a * W / cw: inverse of the tracker's map, in the frame's pixels."""
        cw, ch = cal.camera_size
        w, h = frame_size
        kx, ky = w / cw, h / ch
        return cls(kx / cal.a, -cal.b / cal.a * kx, ky / cal.c, -cal.d / cal.c * ky, frame_size)

    @classmethod
    def display(cls, cal, frame_size=None):
        size = frame_size or cal.display_size
        kx, ky = size[0] / cal.display_size[0], size[1] / cal.display_size[1]
        return cls(cal.e * kx, cal.f * kx, cal.g * ky, cal.h * ky, size)

    def __call__(self, x, y):
        return [self.sx * x + self.ox, self.sy * y + self.oy]

    def to_viewport(self, u, v):
        return [(u - self.ox) / self.sx, (v - self.oy) / self.sy]

    def as_dict(self):
        return {'sx': self.sx, 'ox': self.ox, 'sy': self.sy, 'oy': self.oy, 'size': list(self.size)}


def absolute_cell(w_mirrored, direction, num_cells):
    """The mirrored frame's cell (cell W-1 = target end) as an absolute cell (0 = left)."""
    return int(w_mirrored) if direction >= 0 else int(num_cells) - 1 - int(w_mirrored)


def primitives(view: ViewMap, num_cells: int, step=None, real=None, virtual=None):
    """Overlay primitives for one view.

    step: dict with w_target, direction, x_target, y_target (an AgentStep as a dict) or None;
    real / virtual: (x, y) viewport or None. Returns {layer: ...} with polygons [[u, v], ...],
    segments [[u0, v0, u1, v1], ...] and points [u, v] (radius r in pixels for the virtual group)."""
    out = {'viewport': [view(0, 0), view(1, 0), view(1, 1), view(0, 1)]}
    w = max(1, int(num_cells))
    out['grid'] = [view(k / w, 0) + view(k / w, 1) for k in range(1, w)]
    out['target'] = None
    if step is not None and int(step.get('w_target', -1)) >= 0:
        k = absolute_cell(step['w_target'], step.get('direction', 1), w)
        rect = [view(k / w, 0), view((k + 1) / w, 0), view((k + 1) / w, 1), view(k / w, 1)]
        point = (
            view(step['x_target'], step['y_target'])
            if _finite(step.get('x_target'), step.get('y_target'))
            else None
        )
        out['target'] = {'cell': k, 'rect': rect, 'point': point}
    out['real'] = view(*real) if real is not None and _finite(*real) else None
    out['virtual'] = None
    if virtual is not None and _finite(*virtual):
        out['virtual'] = {'point': view(*virtual), 'r': abs(view.sx) * 0.09}  # ~ the group's extent
    return out


def _pt(p):
    return int(round(p[0])), int(round(p[1]))


def draw(frame: np.ndarray, prims: dict, layers=LAYERS) -> np.ndarray:
    """A copy of ``frame`` with the chosen layers drawn (for a snapshot; the page draws its own)."""
    out = frame.copy()
    if 'grid' in layers:
        for u0, v0, u1, v1 in prims.get('grid') or []:
            cv2.line(out, _pt((u0, v0)), _pt((u1, v1)), COLOURS_BGR['grid'], 1, cv2.LINE_AA)
    t = prims.get('target')
    if 'target' in layers and t:
        poly = np.array([_pt(p) for p in t['rect']], np.int32)
        shade = out.copy()
        cv2.fillPoly(shade, [poly], COLOURS_BGR['target'])
        cv2.addWeighted(shade, 0.25, out, 0.75, 0, dst=out)
        if t.get('point'):
            cv2.drawMarker(out, _pt(t['point']), COLOURS_BGR['target'], cv2.MARKER_TILTED_CROSS, 14, 2)
    if 'viewport' in layers and prims.get('viewport'):
        cv2.polylines(
            out,
            [np.array([_pt(p) for p in prims['viewport']], np.int32)],
            True,
            COLOURS_BGR['viewport'],
            2,
            cv2.LINE_AA,
        )
    v = prims.get('virtual')
    if 'virtual' in layers and v:
        cv2.circle(out, _pt(v['point']), max(3, int(round(v['r']))), COLOURS_BGR['virtual'], 2, cv2.LINE_AA)
        cv2.drawMarker(out, _pt(v['point']), COLOURS_BGR['virtual'], cv2.MARKER_CROSS, 12, 2)
    if 'real' in layers and prims.get('real'):
        cv2.drawMarker(out, _pt(prims['real']), COLOURS_BGR['real'], cv2.MARKER_CROSS, 22, 2)
        cv2.circle(out, _pt(prims['real']), 6, COLOURS_BGR['real'], 2, cv2.LINE_AA)
    return out
