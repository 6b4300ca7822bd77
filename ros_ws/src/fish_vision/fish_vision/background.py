"""The tracker's background image p~ (paper section 5.1, step 1), no rclpy: the per-pixel median of
frames of the empty tank, and its file (PNG, written atomically; a file that claims more pixels than
a background may have is refused before it is decoded)."""

import os

import cv2
import numpy as np

from fish_core.atomic import atomic_write
from fish_core.image import FrameError

from .pipeline import check_frame


def median_background(frames):
    """Per-pixel median of a sequence of equally sized bgr8 frames (the stored background p~)."""
    frames = [check_frame(f) for f in frames]
    if not frames:
        raise FrameError('no frames for the background')
    if any(f.shape != frames[0].shape for f in frames):
        raise FrameError('background frames differ in size')
    return np.median(np.stack(frames), axis=0).round().astype(np.uint8)


#: largest background the tracker loads (pixels; 64 M px = 192 MB as bgr8): a PNG whose header claims
#: more is refused before it is decoded (a few MB of compressed zeros can claim gigabytes)
MAX_BACKGROUND_PIXELS = 64 * 1024 * 1024
PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'


def _png_size(head):
    """(width, height) from a PNG's IHDR chunk, or None if ``head`` is not the start of a PNG."""
    if len(head) < 24 or not head.startswith(PNG_SIGNATURE) or head[12:16] != b'IHDR':
        return None
    return int.from_bytes(head[16:20], 'big'), int.from_bytes(head[20:24], 'big')


def load_background(path):
    """The background image p~ (bgr8); FrameError naming the file if it is missing, not an image,
    truncated or corrupt, or larger than MAX_BACKGROUND_PIXELS."""
    try:
        with open(path, 'rb') as fh:
            head = fh.read(24)
    except OSError as err:
        raise FrameError(f'cannot read background image {path}: {err.strerror or err}') from None
    size = _png_size(head)
    if size is not None and size[0] * size[1] > MAX_BACKGROUND_PIXELS:
        raise FrameError(f'background image {path} claims {size[0]}x{size[1]} pixels, more than the '
                         f'{MAX_BACKGROUND_PIXELS} a background may have')
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise FrameError(f'cannot read background image {path} (missing, truncated or not an image)')
    return img


def save_background(path, image):
    check_frame(image, 'background image')
    ext = os.path.splitext(str(path))[1] or '.png'
    ok, buf = cv2.imencode(ext, image)
    if not ok:
        raise FrameError(f'cannot encode background as {ext}')
    atomic_write(path, lambda fh: fh.write(buf.tobytes()))
