"""What the rig's camera would see (pure module, no rclpy): the display's frame warped into camera
coordinates through the calibration (the backlit background, virtual fish included) with the simulated
school drawn over it as dark silhouettes, plus sensor noise; and the ground truth: the centroid of the
real-fish pixels, in viewport coordinates.

Geometry (paper section 2.3, one calibration file for everything):
    camera pixel (u, v) at the render size -> calibration pixel (u sx, v sy), s = camera_size / render size
    -> viewport (a u sx + b, c v sy + d) -> display (e x + f, g y + h)
so the display frame is sampled with one affine cv2.warpAffine(WARP_INVERSE_MAP).

The real fish sit in front of the display, so their silhouettes occlude virtual fish. Each fish is a
filled ellipse (body) plus a small triangle (tail) in a dark colour; the ground truth is taken from the
exact pixel mask the fish were drawn with (before blur and noise), mapped the way the tracker maps
moments, so "tracker error" means error against what a perfect segmentation would give.
"""

import math

import cv2
import numpy as np


class CameraView:
    def __init__(self, calibration, size=None, n_fish=3, fish_length=0.12, spread=0.06, noise=3.0,
                 blur_sigma=0.7, gain=0.95, outside_colour=(40, 40, 40), seed=None):
        """size = (width, height) rendered; default the calibration's camera_size. Lengths in viewport x
        units."""
        self.cal = calibration
        self.size = tuple(int(s) for s in (size or calibration.camera_size))
        w, h = self.size
        if w <= 0 or h <= 0:
            raise ValueError('camera size must be positive')
        self.sx = calibration.camera_size[0] / w
        self.sy = calibration.camera_size[1] / h
        self.n_fish = int(n_fish)
        self.fish_length = float(fish_length)
        self.spread = float(spread)
        self.noise = float(noise)
        self.blur_sigma = float(blur_sigma)
        self.gain = float(gain)
        self.outside_colour = tuple(int(c) for c in outside_colour)
        self.rng = np.random.default_rng(seed)
        c = self.cal
        # render pixel -> display pixel (for warpAffine with WARP_INVERSE_MAP)
        self.warp = np.array([[c.e * c.a * self.sx, 0.0, c.e * c.b + c.f],
                              [0.0, c.g * c.c * self.sy, c.g * c.d + c.h]], dtype=np.float64)
        # fish state: offsets from the school centroid (viewport), headings (rad), dark colours (BGR)
        self.offsets = self.rng.uniform(-self.spread, self.spread, (self.n_fish, 2))
        self.offsets -= self.offsets.mean(axis=0)
        self.headings = self.rng.uniform(0, 2 * math.pi, self.n_fish)
        self.colours = [tuple(int(v) for v in self.rng.integers(20, 50) + self.rng.integers(-6, 7, 3))
                        for _ in range(self.n_fish)]
        self._last = None
        self._noise_bank = None

    # --- helpers --------------------------------------------------------------------------------
    def viewport_to_pixel(self, x, y):
        u, v = self.cal.viewport_to_camera(x, y)
        return u / self.sx, v / self.sy

    def pixel_to_viewport(self, u, v):
        return self.cal.camera_to_viewport(u * self.sx, v * self.sy)

    def background(self, display_frame):
        """The camera's view of a display frame alone (no real fish, no noise): what tools/background
        captures."""
        w, h = self.size
        img = cv2.warpAffine(display_frame, self.warp, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=self.outside_colour)
        if self.gain != 1.0:
            img = cv2.convertScaleAbs(img, alpha=self.gain)
        if self.blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.blur_sigma)
        return img

    def _noise(self):
        if self.noise <= 0:
            return None
        if self._noise_bank is None:
            w, h = self.size
            bank = []
            for _ in range(4):
                n = self.rng.normal(0.0, self.noise, (h, w, 3))
                bank.append((np.clip(n, 0, 255).astype(np.uint8), np.clip(-n, 0, 255).astype(np.uint8)))
            self._noise_bank = bank
        return self._noise_bank[int(self.rng.integers(len(self._noise_bank)))]

    def step_fish(self, dt=0.1, wander=0.01, turn=0.5):
        """Let the fish wander about the centroid a little (offsets stay centred on it)."""
        self.offsets += self.rng.normal(0.0, wander * math.sqrt(dt), self.offsets.shape)
        self.offsets = np.clip(self.offsets, -self.spread, self.spread)
        self.offsets -= self.offsets.mean(axis=0)
        self.headings += self.rng.normal(0.0, turn * math.sqrt(dt), self.n_fish)

    def fish_mask(self, school_xy):
        """uint8 label image of the real fish (0 = none, i + 1 = fish i) for a school centroid (viewport)."""
        w, h = self.size
        mask = np.zeros((h, w), np.uint8)
        px_per_x = abs(1.0 / (self.cal.a * self.sx))
        length = max(4.0, self.fish_length * px_per_x)
        for i, ((ox, oy), th) in enumerate(zip(self.offsets, self.headings)):
            u, v = self.viewport_to_pixel(school_xy[0] + ox, school_xy[1] + oy)
            if not (np.isfinite(u) and np.isfinite(v)):
                continue
            c, s = math.cos(th), math.sin(th)
            body = cv2.ellipse2Poly((int(round(u * 16)), int(round(v * 16))),
                                    (int(round(length * 0.4 * 16)), int(round(length * 0.11 * 16))),
                                    int(round(math.degrees(th))), 0, 360, 10)
            # ellipse2Poly has no shift argument: build at 16x and divide, keeping sub-pixel placement
            body = np.round(body / 16.0).astype(np.int32)
            tail_base = (u - c * length * 0.35, v - s * length * 0.35)
            tail_end = (u - c * length * 0.55, v - s * length * 0.55)
            nx, ny = -s * length * 0.1, c * length * 0.1
            tail = np.array([[tail_base[0], tail_base[1]], [tail_end[0] + nx, tail_end[1] + ny],
                             [tail_end[0] - nx, tail_end[1] - ny]])
            cv2.fillPoly(mask, [body], i + 1)
            cv2.fillPoly(mask, [np.round(tail).astype(np.int32)], i + 1)
        return mask

    def fish_mask_at(self, fish, points=48):
        """uint8 label image of fish each at its own place (0 = none, i + 1 = fish i; a later fish
        occludes an earlier one). ``fish``: rows (x, y, ax, ay, bx, by) in viewport units, the centre
        and the half axes along and across the body; each ellipse is mapped into camera pixels
        through the calibration, so a fish looks as the viewport's geometry makes it look, and the
        frame's edge cuts a fish that reaches past it."""
        w, h = self.size
        mask = np.zeros((h, w), np.uint8)
        t = np.linspace(0.0, 2.0 * math.pi, points, endpoint=False)
        ct, st = np.cos(t), np.sin(t)
        for i, (x, y, ax, ay, bx, by) in enumerate(np.asarray(fish, dtype=np.float64)):
            u, v = self.viewport_to_pixel(x + ax * ct + bx * st, y + ay * ct + by * st)
            outline = np.stack([u, v], axis=1)
            if np.isfinite(outline).all():
                cv2.fillPoly(mask, [np.round(outline * 16).astype(np.int32)], i + 1, shift=4)
        return mask

    # --- the frame ------------------------------------------------------------------------------
    def render(self, display_frame, school_xy, fish=None, background=None):
        """(image bgr8 at the render size, ground-truth viewport centroid of the real-fish pixels or
        None). The real fish: ``fish`` (rows of ``fish_mask_at``) when given, else the view's own
        around ``school_xy``. ``background``: ``background(display_frame)`` when the caller has it
        already (a display frame seen before); it is drawn into."""
        if background is not None:
            img = background
        else:
            img = self.background(display_frame) if display_frame is not None else None
        w, h = self.size
        if img is None:
            img = np.full((h, w, 3), self.outside_colour, np.uint8)
        truth = None
        mask = None
        if fish is not None:
            mask = self.fish_mask_at(fish)
        elif school_xy is not None and all(np.isfinite(school_xy)):
            mask = self.fish_mask(school_xy)
        if mask is not None:
            m = cv2.moments(mask, binaryImage=True)
            if m['m00'] > 0:
                truth = self.pixel_to_viewport(m['m10'] / m['m00'], m['m01'] / m['m00'])
                bx, by, bw, bh = cv2.boundingRect(mask)
                # the fish's pixels, looked for in their bounding box only (a scan of the whole mask
                # was a tenth of the sim's rendering)
                ys, xs = np.nonzero(mask[by:by + bh, bx:bx + bw])
                ys += by
                xs += bx
                colours = np.array(self.colours, np.uint8)
                img[ys, xs] = colours[mask[ys, xs] - 1]            # each fish its own dark colour
                if self.blur_sigma > 0:
                    x0, y0 = bx, by
                    pad = int(math.ceil(3 * self.blur_sigma)) + 1
                    x0, y0 = max(0, x0 - pad), max(0, y0 - pad)
                    x1, y1 = min(w, x0 + bw + 2 * pad), min(h, y0 + bh + 2 * pad)
                    img[y0:y1, x0:x1] = cv2.GaussianBlur(img[y0:y1, x0:x1], (0, 0), self.blur_sigma)
        noise = self._noise()
        if noise is not None:
            img = cv2.subtract(cv2.add(img, noise[0]), noise[1])
        return img, truth


def synthetic_display_frame(display_size, virtual_xy, calibration, background=(225, 230, 235), n_fish=3,
                            fish_length=0.06, spread=0.05, seed=0):
    """A stand-in for the display's frame (tests, tools): uniform background and `n_fish`
    tetra-like sprites (silver body, red head, grey tail stripe) around virtual_xy (viewport)."""
    dw, dh = (int(s) for s in display_size)
    img = np.full((dh, dw, 3), background, np.uint8)
    if virtual_xy is None:
        return img
    rng = np.random.default_rng(seed)
    length = fish_length * abs(calibration.e)
    for _ in range(n_fish):
        x = virtual_xy[0] + rng.uniform(-spread, spread)
        y = virtual_xy[1] + rng.uniform(-spread, spread) * 0.5
        px, py = calibration.viewport_to_display(x, y)
        centre = (int(round(px)), int(round(py)))
        axes = (max(2, int(length * 0.45)), max(1, int(length * 0.12)))
        cv2.ellipse(img, centre, axes, 0, 0, 360, (190, 185, 175), -1, cv2.LINE_AA)           # silver body
        cv2.ellipse(img, (centre[0] + int(axes[0] * 0.6), centre[1]), (max(1, axes[0] // 3), axes[1]),
                    0, 0, 360, (60, 60, 200), -1, cv2.LINE_AA)                                 # red head
        cv2.line(img, (centre[0] - int(axes[0] * 0.8), centre[1] - axes[1]),
                 (centre[0] - int(axes[0] * 0.8), centre[1] + axes[1]), (120, 120, 120), 2)    # tail stripe
    return img
