"""Drawing the virtual group into a display frame (BGR uint8), no rclpy.

A frame is the uniform background with one stimulus per fish, placed with the calibration's
viewport -> display map (paper section 2.3: x_d = e x_v + f, y_d = g y_v + h). Stimuli:

- ``fish``       the texture sprite (BGRA, alpha-blended), facing the group's heading (paper Fig. 2)
- ``silhouette`` the sprite's shape filled with one colour (``stimulus_color``)
- ``dots``       a filled disc per fish (radius ``dot_radius``, viewport widths)
- ``stripes``    one patch of vertical bars covering the group, moving with it

(the last three are the paper's future work: abstract stimuli). All per-frame work reuses buffers
allocated at construction; only the small sprite regions are blended in float32.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

STIMULI = ('fish', 'silhouette', 'dots', 'stripes')

#: Default arrangement of the 4 fish (viewport units: x in widths, y in heights) around the centroid,
#: facing right: a loose diamond with a leader ahead, two flankers and one trailing fish, as in the
#: paper's Fig. 2. Flattened [x0, y0, x1, y1, ...] (ROS parameters have no nested lists).
DEFAULT_OFFSETS = (0.075, 0.005,     # leader
                   0.005, -0.075,    # upper flanker
                   -0.005, 0.07,     # lower flanker
                   -0.07, 0.0)       # trailing fish


class RenderError(ValueError):
    """A rendering set-up that cannot work (message names the parameter or the file)."""


def load_sprite(path):
    """BGRA uint8 sprite from a PNG with an alpha channel (clear RenderError otherwise)."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise RenderError(f'sprite: cannot read image file {path}')
    if img.ndim != 3 or img.shape[2] != 4:
        raise RenderError(f'sprite: {path} has no alpha channel (need a PNG with transparency)')
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if not img[..., 3].any():
        raise RenderError(f'sprite: {path} is fully transparent')
    return img


def _premultiply(bgra):
    a = bgra[..., 3:4].astype(np.float32) / 255.0
    return bgra[..., :3].astype(np.float32) * a, a


def blend(frame, colour_premul, alpha, cx, cy):
    """Alpha-blend a premultiplied patch (h, w, 3) float32 with alpha (h, w, 1) centred at pixel
    (cx, cy) into ``frame`` in place; parts outside the frame are clipped. Returns the drawn box."""
    h, w = alpha.shape[:2]
    x0 = int(round(cx - w / 2.0))
    y0 = int(round(cy - h / 2.0))
    fh, fw = frame.shape[:2]
    ax0, ay0 = max(0, -x0), max(0, -y0)
    ax1, ay1 = min(w, fw - x0), min(h, fh - y0)
    if ax1 <= ax0 or ay1 <= ay0:
        return None
    roi = frame[y0 + ay0:y0 + ay1, x0 + ax0:x0 + ax1]
    a = alpha[ay0:ay1, ax0:ax1]
    out = roi * (1.0 - a) + colour_premul[ay0:ay1, ax0:ax1]
    np.copyto(roi, out + 0.5, casting='unsafe')
    return (x0 + ax0, y0 + ay0, x0 + ax1, y0 + ay1)


def _bgr(rgb, name):
    vals = [int(v) for v in rgb]
    if len(vals) != 3 or any(v < 0 or v > 255 for v in vals):
        raise RenderError(f'{name} must be three integers 0..255 (R, G, B), got {list(rgb)!r}')
    return vals[2], vals[1], vals[0]


class Renderer:
    """Frames of the display for a group of fish (positions in viewport units)."""

    def __init__(self, calibration, stimulus='fish', sprite=None, background_color=(220, 230, 240),
                 stimulus_color=(40, 40, 40), fish_length=0.12, dot_radius=0.015, stripe_period=0.03,
                 size=None):
        if stimulus not in STIMULI:
            raise RenderError(f'stimulus must be one of {", ".join(STIMULI)}, got {stimulus!r}')
        self.cal = calibration
        self.stimulus = stimulus
        width, height = size or calibration.display_size
        self.size = (int(width), int(height))
        self.background_bgr = _bgr(background_color, 'background_color')
        self.stimulus_bgr = _bgr(stimulus_color, 'stimulus_color')
        for name, value in (('fish_length', fish_length), ('dot_radius', dot_radius),
                            ('stripe_period', stripe_period)):
            if not (math.isfinite(value) and 0.0 < value <= 1.0):
                raise RenderError(f'{name} must be in (0, 1] viewport widths, got {value!r}')
        self.background = np.empty((self.size[1], self.size[0], 3), np.uint8)
        self.background[:] = self.background_bgr
        self.frame = self.background.copy()
        scale = abs(calibration.e)              # display pixels per viewport width
        self.fish_length_px = max(2, int(round(fish_length * scale)))
        self.dot_radius_px = max(1, int(round(dot_radius * scale)))
        self.stripe_period_px = max(2, int(round(stripe_period * scale)))
        self._sprites = {}
        if stimulus in ('fish', 'silhouette'):
            if sprite is None:
                raise RenderError('sprite: a sprite image is needed for stimulus fish/silhouette')
            self._prepare_sprite(sprite)

    def _prepare_sprite(self, bgra):
        h, w = bgra.shape[:2]
        length = self.fish_length_px
        height = max(1, int(round(h * length / w)))
        small = cv2.resize(bgra, (length, height), interpolation=cv2.INTER_AREA)
        if self.stimulus == 'silhouette':
            small = small.copy()
            small[..., :3] = self.stimulus_bgr
        # the display's x axis may point left (e < 0) or its y axis up (g < 0): flip so the sprite
        # looks right in viewport coordinates (x right, y down)
        if self.cal.e < 0:
            small = small[:, ::-1]
        if self.cal.g < 0:
            small = small[::-1]
        right = _premultiply(np.ascontiguousarray(small))
        left = _premultiply(np.ascontiguousarray(small[:, ::-1]))
        self._sprites = {1: right, -1: left}

    def to_display(self, xy):
        """(n, 2) viewport -> (n, 2) display pixel coordinates."""
        xy = np.asarray(xy, dtype=float)
        return np.column_stack(self.cal.viewport_to_display(xy[:, 0], xy[:, 1]))

    def render(self, fish_xy=None, heading=1):
        """The frame for fish at viewport positions ``fish_xy`` ((n, 2)) facing ``heading`` (+1 right,
        -1 left); None -> background only (no_stimulus). Returns the internal buffer (overwritten by
        the next call)."""
        frame = self.frame
        np.copyto(frame, self.background)
        if fish_xy is None or len(fish_xy) == 0:
            return frame
        px = self.to_display(fish_xy)
        if self.stimulus in ('fish', 'silhouette'):
            colour, alpha = self._sprites[1 if heading >= 0 else -1]
            for cx, cy in px:
                blend(frame, colour, alpha, cx, cy)
        elif self.stimulus == 'dots':
            for cx, cy in px:
                cv2.circle(frame, (int(round(cx)), int(round(cy))), self.dot_radius_px, self.stimulus_bgr,
                           -1, cv2.LINE_AA)
        else:   # stripes: vertical bars over the group's bounding box (plus half a fish each side)
            pad = self.fish_length_px // 2
            x0, y0 = np.floor(px.min(axis=0)).astype(int) - pad
            x1, y1 = np.ceil(px.max(axis=0)).astype(int) + pad
            centre = int(round(px[:, 0].mean()))
            fh, fw = frame.shape[:2]
            x0, y0, x1, y1 = max(0, x0), max(0, y0), min(fw, x1), min(fh, y1)
            if x1 > x0 and y1 > y0:
                cols = np.arange(x0, x1) - centre          # phase fixed to the group: bars move with it
                bars = (np.floor_divide(cols, self.stripe_period_px // 2 or 1) % 2) == 0
                frame[y0:y1, x0:x1][:, bars] = self.stimulus_bgr
        return frame
