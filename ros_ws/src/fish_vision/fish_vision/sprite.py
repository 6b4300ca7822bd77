"""The default virtual-fish texture: a rummy-nose-tetra-like sprite drawn procedurally (no rclpy).

The committed ``data/fish_sprite.png`` (installed to share/fish_vision, ``default_sprite_path``) was
made once with ``python -m fish_vision.sprite OUT.png``; it is a BGRA image of a fish facing RIGHT
(head at +x): silver body, red head and snout, black/white horizontally striped tail fin, smooth
alpha edges. The paper used a photograph of a real fish (its Fig. 2); any PNG with an alpha channel
can replace it (display parameter ``sprite``).
"""

import os
import sys

import cv2
import numpy as np

WIDTH, HEIGHT = 400, 130     # pixels of the committed sprite (scaled to `fish_length` at start-up)


def default_sprite_path():
    """share/fish_vision/fish_sprite.png, or the source tree's data/ copy."""
    try:
        from ament_index_python.packages import get_package_share_directory
        path = os.path.join(get_package_share_directory('fish_vision'), 'fish_sprite.png')
        if os.path.isfile(path):
            return path
    except (ImportError, LookupError, ValueError):   # not installed: fall back to the source tree
        pass
    package_dir = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    return os.path.join(package_dir, 'data', 'fish_sprite.png')


def draw_fish(width=WIDTH, height=HEIGHT, supersample=4):
    """BGRA uint8 image of a rummy-nose-tetra-like fish facing right."""
    s = supersample
    w, h = width * s, height * s
    cy = h // 2
    colour = np.zeros((h, w, 3), np.uint8)
    body_mask = np.zeros((h, w), np.uint8)

    # body: an ellipse from x = 0.26 w (caudal peduncle) to 0.97 w (snout)
    bx0, bx1 = int(0.24 * w), int(0.97 * w)
    bcx, brx, bry = (bx0 + bx1) // 2, (bx1 - bx0) // 2, int(0.30 * h)
    cv2.ellipse(body_mask, (bcx, cy), (brx, bry), 0, 0, 360, 255, -1, cv2.LINE_AA)
    # tail fin: a forked polygon behind the peduncle
    tail = np.array([[int(0.30 * w), cy], [int(0.02 * w), int(0.08 * h)], [int(0.12 * w), cy],
                     [int(0.02 * w), int(0.92 * h)]], np.int32)
    tail_mask = np.zeros((h, w), np.uint8)
    cv2.fillPoly(tail_mask, [tail], 255, cv2.LINE_AA)
    # dorsal and anal fins (translucent)
    fins = np.zeros((h, w), np.uint8)
    cv2.fillPoly(fins, [np.array([[int(0.52 * w), cy - bry + 6 * s], [int(0.58 * w), int(0.06 * h)],
                                  [int(0.64 * w), cy - bry + 8 * s]], np.int32)], 255, cv2.LINE_AA)
    cv2.fillPoly(fins, [np.array([[int(0.40 * w), cy + bry - 6 * s], [int(0.47 * w), int(0.90 * h)],
                                  [int(0.56 * w), cy + bry - 4 * s]], np.int32)], 255, cv2.LINE_AA)

    # silver body: vertical gradient, darker back, bright belly, a faint lateral line
    yy = (np.arange(h, dtype=np.float32) - cy) / bry
    shade = np.clip(200 - 45 * yy, 120, 245)[:, None].repeat(w, 1)
    body = np.stack([shade + 10, shade + 5, shade], -1)           # slightly bluish silver (BGR)
    cv2.line(body, (bx0, cy), (bx1 - brx // 3, cy - 2 * s), (150, 150, 150), 2 * s, cv2.LINE_AA)
    # red head: everything ahead of x = 0.78 w, fading in over 0.06 w
    xx = np.arange(w, dtype=np.float32) / w
    red = np.clip((xx - 0.76) / 0.06, 0.0, 1.0)[None, :, None]
    body = body * (1 - red) + np.array([30, 30, 215], np.float32) * red
    # eye
    cv2.circle(body, (int(0.90 * w), cy - int(0.05 * h)), int(0.045 * h), (20, 20, 20), -1, cv2.LINE_AA)
    cv2.circle(body, (int(0.905 * w), cy - int(0.06 * h)), int(0.015 * h), (230, 230, 230), -1, cv2.LINE_AA)

    # tail: horizontal bands white-black-white-black-white-black-white (black centre bar)
    band = np.full((h, 3), 235, np.float32)
    edges = np.linspace(0.08 * h, 0.92 * h, 8)
    for i in (1, 3, 5):                                  # black bars on the lobes and in the middle
        band[int(edges[i]):int(edges[i + 1])] = (25, 25, 25)
    tail_img = band[:, None, :].repeat(w, 1)

    t = tail_mask.astype(np.float32)[..., None] / 255
    b = body_mask.astype(np.float32)[..., None] / 255
    f = fins.astype(np.float32)[..., None] / 255 * 0.55
    img = tail_img * t
    img = img * (1 - f) + np.array([200, 200, 200], np.float32) * f
    img = img * (1 - b) + body * b
    a = np.maximum(np.maximum(t[..., 0], b[..., 0]), f[..., 0])
    colour = np.clip(img / np.maximum(a[..., None], 1e-6), 0, 255)
    out = np.dstack([colour, a * 255])
    out = cv2.resize(out, (width, height), interpolation=cv2.INTER_AREA)
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print('usage: python -m fish_vision.sprite OUT.png', file=sys.stderr)
        return 2
    if not cv2.imwrite(argv[0], draw_fish()):
        print(f'cannot write {argv[0]}', file=sys.stderr)
        return 1
    print(f'wrote {argv[0]}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
