"""The paper's real-fish tracker (section 5.1), four steps plus the camera -> viewport map. No rclpy.

Step 1  p'   = ||p - p~|| > theta        (Euclidean norm of the BGR difference to a stored background)
Step 2  p''  = p' and f(p) > 0            (SVM real-vs-virtual decision, via the exact colour LUT)
Step 3  p''' = opening(p'')               (`opening_iterations` erosions then as many dilations)
Step 4  centroid = (m10 / m00, m01 / m00) of p''', then x_viewport = a u + b, y_viewport = c v + d

How it stays fast (>= 500 frames/s at 1280x1080 on one core) while computing exactly the above:
- Step 1 never squares the whole image. ||d||_2 <= sqrt(3) max(|dB|, |dG|, |dR|), so a pixel none of
  whose channel differences exceeds theta / sqrt(3) can never pass: cv2.absdiff and one cv2.compare
  over the frame's bytes (SIMD, no per-pixel channel arithmetic) give that byte mask, cv2.cvtColor to
  grey merges each pixel's three bytes (non-zero iff one is), cv2.findNonZero lists the (few)
  candidate pixels, and one compiled loop (numba) runs the exact integer test
  dB^2 + dG^2 + dR^2 > theta^2 on them only, handing out the survivors' positions and colours (the
  foreground only from here on).
- Optionally only a region of interest is looked at (``roi``: the tank's calibrated area,
  ``tank_roi``): pixels outside it are never foreground.
- Step 2 looks the candidates' colours up in the 2^24-entry bool table (no per-pixel SVM).
- Steps 3 and 4 run on the bounding box of the surviving pixels (plus a margin wider than the opening
  reaches), which gives the same result as on the full image because everything outside is 0.
"""

import math
from dataclasses import dataclass

import cv2
import numba
import numpy as np

from fish_core.calibration import Calibration
from fish_core.image import FrameError

from .classifier import ColourLut


@dataclass
class TrackResult:
    centroid: tuple = None           # viewport (x, y), or None when no real-fish pixel is left
    centroid_camera: tuple = None    # camera pixels (u, v) in the frame's own pixel grid
    n_foreground: int = 0            # pixels passing step 1
    n_real: int = 0                  # pixels passing steps 1 + 2
    n_final: int = 0                 # pixels left after the opening (m00)
    spread: tuple = None             # viewport (var_x, var_y, cov_xy) of the final pixels (population)
    mask: np.ndarray = None          # p''' over the whole frame (uint8 0/255), only when asked for
    foreground: np.ndarray = None    # (N, 2) x, y of step-1 pixels, only when asked for
    real_points: np.ndarray = None   # (N, 2) x, y of step-2 pixels, only when asked for


def check_frame(frame, name='frame'):
    if frame is None or not isinstance(frame, np.ndarray):
        raise FrameError(f'{name} is not an image array')
    if frame.size == 0:
        raise FrameError(f'{name} is empty')
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise FrameError(f'{name} must be HxWx3 uint8 (bgr8), got shape {frame.shape} dtype {frame.dtype}')
    return frame


# compiled at import for every frame layout (a frame may be a strided view, or read-only: the console's
# frozen frames, a message's buffer) and cached on disk, so no first frame waits for the compiler
# (one signature: the frame typed read-only, which a writable array converts to without ambiguity)
def _foreground_signature():
    t = numba.types
    frame = t.Array(t.uint8, 3, 'A', readonly=True)
    return t.int64(t.int32[:, ::1], t.uint8[:, :, ::1], frame, t.int64, t.int64, t.int64, t.int32[:, ::1],
                   t.uint8[:, ::1])


@numba.njit(_foreground_signature(), cache=True, nogil=True, boundscheck=False)
def _exact_foreground(cand, diff, frame, x0, y0, theta2, points, colours):
    """The candidate pixels ``cand`` ((N, 2) x, y in the region) -> those with dB^2 + dG^2 + dR^2 >
    theta2: their frame x, y in ``points`` and BGR in ``colours``; returns how many."""
    n = 0
    for i in range(cand.shape[0]):
        x, y = cand[i, 0], cand[i, 1]
        d0 = np.int32(diff[y, x, 0])
        d1 = np.int32(diff[y, x, 1])
        d2 = np.int32(diff[y, x, 2])
        if d0 * d0 + d1 * d1 + d2 * d2 > theta2:
            fx, fy = x + x0, y + y0
            points[n, 0], points[n, 1] = fx, fy
            colours[n, 0], colours[n, 1], colours[n, 2] = frame[fy, fx, 0], frame[fy, fx, 1], frame[fy, fx, 2]
            n += 1
    return n


def tank_roi(calibration, size):
    """(x0, y0, x1, y1): the frame pixels (size = (width, height)) the calibration maps into the
    viewport [0, 1] x [0, 1] (the tank's calibrated area), rounded outwards and clipped to the frame."""
    w, h = size
    cw, ch = calibration.camera_size
    us, vs = calibration.viewport_to_camera(np.array([0.0, 1.0]), np.array([0.0, 1.0]))
    us, vs = us * (w / cw), vs * (h / ch)
    x0, x1 = max(0, math.floor(us.min())), min(w, math.ceil(us.max()) + 1)
    y0, y1 = max(0, math.floor(vs.min())), min(h, math.ceil(vs.max()) + 1)
    if x0 >= x1 or y0 >= y1:
        raise ValueError(f'the calibrated viewport lies outside the {w}x{h} frame (no region of interest)')
    return x0, y0, x1, y1


def opening_kernel(kernel_size):
    if kernel_size < 1:
        raise ValueError('kernel_size must be >= 1')
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (int(kernel_size), int(kernel_size)))


class Tracker:
    def __init__(self, background, lut=None, threshold=40.0, opening_iterations=2, kernel_size=3,
                 calibration=None, roi=None):
        self.background = np.ascontiguousarray(check_frame(background, 'background image'))
        self.height, self.width = self.background.shape[:2]
        self.lut = lut if lut is not None else ColourLut.all_real()
        if not 0 < threshold < 442:
            raise ValueError('threshold must be in (0, 442) (the largest BGR distance is 441.7)')
        self.threshold = float(threshold)
        self.opening_iterations = int(opening_iterations)
        if self.opening_iterations < 0:
            raise ValueError('opening_iterations must be >= 0')
        self.kernel_size = int(kernel_size)
        self.kernel = opening_kernel(self.kernel_size)
        self.margin = (self.kernel_size // 2 + 1) * max(1, self.opening_iterations) + 2
        self.calibration = calibration if calibration is not None else Calibration.for_sizes(
            (self.width, self.height))
        cw, ch = self.calibration.camera_size
        # a..d were measured at camera_size; a frame of another size is rescaled onto that grid
        self.sx = cw / self.width
        self.sy = ch / self.height
        # roi: None = the whole frame; 'tank' = tank_roi of the calibration; or (x0, y0, x1, y1)
        if roi == 'tank':
            roi = tank_roi(self.calibration, (self.width, self.height))
        elif isinstance(roi, str):
            raise ValueError(f"roi must be None, 'tank' or (x0, y0, x1, y1), got {roi!r}")
        self.roi = (0, 0, self.width, self.height) if roi is None else tuple(int(r) for r in roi)
        x0, y0, x1, y1 = self.roi
        if not (0 <= x0 < x1 <= self.width and 0 <= y0 < y1 <= self.height):
            raise ValueError(f'roi {self.roi} is not inside the {self.width}x{self.height} frame')
        # the largest channel difference a pixel may show and still not be foreground: theta / sqrt(3)
        # rounded down (differences are integers; a lower bound only adds candidates)
        self._byte_threshold = math.floor(self.threshold / math.sqrt(3.0) - 1e-9)
        self._background_roi = self.background[y0:y1, x0:x1]

    # --- step 1 ---------------------------------------------------------------------------------
    def foreground_points(self, frame):
        """(N, 2) int32 x, y of pixels with ||p - p~|| > theta (exact), and their (N, 3) BGR colours."""
        x0, y0, x1, y1 = self.roi
        diff = cv2.absdiff(frame[y0:y1, x0:x1], self._background_roi)
        above = cv2.compare(diff.reshape(y1 - y0, 3 * (x1 - x0)), self._byte_threshold, cv2.CMP_GT)
        # a pixel is a candidate if any of its bytes is: grey of 0/255 channels is 0 only for 0, 0, 0
        cand = cv2.findNonZero(cv2.cvtColor(above.reshape(diff.shape), cv2.COLOR_BGR2GRAY))
        if cand is None:
            return np.empty((0, 2), np.int32), np.empty((0, 3), np.uint8)
        cand = cand.reshape(-1, 2)
        points = np.empty((len(cand), 2), np.int32)
        colours = np.empty((len(cand), 3), np.uint8)
        n = _exact_foreground(cand, diff, frame, x0, y0, math.floor(self.threshold ** 2), points, colours)
        return points[:n], colours[:n]

    # --- all steps ------------------------------------------------------------------------------
    def process(self, frame, want_mask=False):
        check_frame(frame)
        if frame.shape != self.background.shape:
            raise FrameError(f'frame is {frame.shape[1]}x{frame.shape[0]} but the background is '
                             f'{self.width}x{self.height}', 'size')
        fg, colours = self.foreground_points(frame)
        result = TrackResult(n_foreground=len(fg))
        real = fg[self.lut.is_real_bgr(colours)] if len(fg) else fg
        result.n_real = len(real)
        if want_mask:
            result.foreground, result.real_points = fg, real
            result.mask = np.zeros((self.height, self.width), np.uint8)
        if not len(real):
            return result
        bx, by, bw, bh = cv2.boundingRect(np.ascontiguousarray(real, dtype=np.int32).reshape(-1, 1, 2))
        x0, y0 = max(bx - self.margin, 0), max(by - self.margin, 0)
        x1, y1 = min(bx + bw + self.margin, self.width), min(by + bh + self.margin, self.height)
        roi = np.zeros((y1 - y0, x1 - x0), np.uint8)
        roi[real[:, 1] - y0, real[:, 0] - x0] = 255
        if self.opening_iterations:
            roi = cv2.morphologyEx(roi, cv2.MORPH_OPEN, self.kernel, iterations=self.opening_iterations)
        m = cv2.moments(roi, binaryImage=True)
        if want_mask:
            result.mask[y0:y1, x0:x1] = roi
        if m['m00'] <= 0:
            return result
        u = m['m10'] / m['m00'] + x0
        v = m['m01'] / m['m00'] + y0
        result.n_final = int(round(m['m00']))
        result.centroid_camera = (float(u), float(v))
        x, y = self.calibration.camera_to_viewport(u * self.sx, v * self.sy)
        if np.isfinite(x) and np.isfinite(y):
            result.centroid = (float(x), float(y))
            result.spread = self._spread(m)
        return result

    def _spread(self, m):
        """The school's second-order moments in the viewport from the mask's central moments (pixel
        units): the calibration is linear per axis, x = a u' + b with u' = u sx, so the variances scale by
        (a sx)^2 and (c sy)^2 and the covariance by their product."""
        kx = self.calibration.a * self.sx
        ky = self.calibration.c * self.sy
        n = m['m00']
        return (float(kx * kx * m['mu20'] / n), float(ky * ky * m['mu02'] / n),
                float(kx * ky * m['mu11'] / n))

    def debug_image(self, frame, result):
        """Frame with step-1 pixels tinted blue, step-2 green, final mask red, centroid cross."""
        out = frame.copy()
        if result.foreground is not None and len(result.foreground):
            out[result.foreground[:, 1], result.foreground[:, 0]] = (255, 128, 0)
        if result.real_points is not None and len(result.real_points):
            out[result.real_points[:, 1], result.real_points[:, 0]] = (0, 200, 0)
        if result.mask is not None:
            out[result.mask > 0] = (0, 0, 255)
        if result.centroid_camera is not None:
            cv2.drawMarker(out, (int(round(result.centroid_camera[0])),
                                 int(round(result.centroid_camera[1]))),
                           (0, 255, 255), cv2.MARKER_CROSS, 21, 2)
        return out
