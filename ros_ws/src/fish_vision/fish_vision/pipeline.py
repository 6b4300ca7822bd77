"""The paper's real-fish tracker (section 5.1), four steps plus the camera -> viewport map. No rclpy.

Step 1  p'   = ||p - p~|| > theta        (Euclidean norm of the BGR difference to a stored background)
Step 2  p''  = p' and f(p) > 0            (SVM real-vs-virtual decision, via the exact colour LUT)
Step 3  p''' = opening(p'')               (`opening_iterations` erosions then as many dilations)
Step 4  centroid = (m10 / m00, m01 / m00) of p''', then x_viewport = a u + b, y_viewport = c v + d

How it stays fast (>= 200 frames/s at 1280x1080 on one core) while computing exactly the above:
- Step 1 never squares the whole image. The L1 norm |dB| + |dG| + |dR| >= the L2 norm, so pixels with
  L1 <= theta can never pass; cv2.absdiff + cv2.transform (saturating 8-bit channel sum) + cv2.compare
  give that candidate mask in ~3 ms, cv2.findNonZero lists the (few) candidates, and the exact integer
  test dB^2 + dG^2 + dR^2 > theta^2 runs on the candidates only.
- Step 2 looks the candidates' colours up in the 2^24-entry bool table (no per-pixel SVM).
- Steps 3 and 4 run on the bounding box of the surviving pixels (plus a margin wider than the opening
  reaches), which gives the same result as on the full image because everything outside is 0.
"""

from dataclasses import dataclass

import cv2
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


def opening_kernel(kernel_size):
    if kernel_size < 1:
        raise ValueError('kernel_size must be >= 1')
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (int(kernel_size), int(kernel_size)))


class Tracker:
    def __init__(self, background, lut=None, threshold=40.0, opening_iterations=2, kernel_size=3,
                 calibration=None):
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
        self._ones = np.ones((1, 3), np.float32)

    # --- step 1 ---------------------------------------------------------------------------------
    def foreground_points(self, frame):
        """(N, 2) int32 x, y of pixels with ||p - p~|| > theta (exact), and their (N, 3) BGR colours."""
        diff = cv2.absdiff(frame, self.background)
        if self.threshold < 255:
            l1 = cv2.transform(diff, self._ones)              # saturating 8-bit |dB| + |dG| + |dR|
            cand = cv2.compare(l1, self.threshold, cv2.CMP_GT)
        else:   # L1 saturates at 255: squared sum in 16 bits (saturating at 65535, still a valid pre-test)
            sq = cv2.transform(cv2.multiply(diff, diff, dtype=cv2.CV_16U), self._ones)
            cand = cv2.compare(sq, min(self.threshold ** 2, 65534.0), cv2.CMP_GT)
        pts = cv2.findNonZero(cand)
        if pts is None:
            return np.empty((0, 2), np.int32), np.empty((0, 3), np.uint8)
        pts = pts.reshape(-1, 2)
        flat = pts[:, 1] * self.width + pts[:, 0]
        d = np.take(diff.reshape(-1, 3), flat, axis=0).astype(np.int32)
        keep = np.einsum('ij,ij->i', d, d) > self.threshold ** 2
        if not keep.all():
            pts, flat = pts[keep], flat[keep]
        return pts, np.take(frame.reshape(-1, 3), flat, axis=0)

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
        return result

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
