"""sensor_msgs/Image <-> numpy without per-pixel Python loops (no rclpy import; works on message objects,
as image_geometry does: any object with the Image fields will do)."""

from __future__ import annotations

import array
import numbers
from typing import Any

import numpy as np


class FrameError(ValueError):
    """An image that cannot be used (wrong encoding, shape or type, empty, data that does not match its
    size, a size that differs from the background); the message says which, ``kind`` names the class of
    problem in one word (``empty``, ``encoding``, ``geometry``, ``short``, ``size``, ``frame``) so that
    a node can throttle its warnings per kind."""

    def __init__(self, message: str, kind: str = 'frame') -> None:
        super().__init__(message)
        self.kind = kind


def _dimension(msg: Any, name: str) -> int:
    value = getattr(msg, name, None)
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
        raise FrameError(f'image {name} must be an integer >= 0, got {value!r}', 'geometry')
    return int(value)


def fill_image(msg: Any, frame: np.ndarray, encoding: str = 'bgr8') -> Any:
    """Fill an Image message's geometry and data from an HxWx3 uint8 array (one copy, ~1 ms per 4 MB)."""
    frame = np.ascontiguousarray(frame)
    msg.height, msg.width = int(frame.shape[0]), int(frame.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    # bytes per row from the shape: a contiguous array's strides[0] is arbitrary when it has one row
    msg.step = int(frame.shape[1] * frame.itemsize * (frame.shape[2] if frame.ndim == 3 else 1))
    data = array.array('B')
    data.frombytes(frame.data)
    msg.data = data
    return msg


def image_to_bgr(msg: Any) -> np.ndarray:
    """A bgr8 (or rgb8, converted) Image as an HxWx3 uint8 array; FrameError with the reason otherwise.

    Every check comes before any array is made, and the result is never larger than ``msg.data``:
    a header claiming enormous dimensions over a short buffer is refused, not allocated."""
    width, height, step = (_dimension(msg, n) for n in ('width', 'height', 'step'))
    try:
        n_bytes = len(msg.data)
    except TypeError:
        raise FrameError(f'image data is not a byte buffer ({type(msg.data).__name__})', 'geometry') from None
    if width == 0 or height == 0 or n_bytes == 0:
        raise FrameError(f'empty image ({width}x{height}, {n_bytes} bytes)', 'empty')
    if msg.encoding not in ('bgr8', 'rgb8'):
        raise FrameError(f'unsupported encoding {msg.encoding!r} (the tracker needs bgr8)', 'encoding')
    row = width * 3
    if step < row:
        raise FrameError(f'image step {step} is shorter than a row of {width} bgr8 pixels ({row} bytes)',
                         'geometry')
    if n_bytes < step * height:
        raise FrameError(f'image data too short: {n_bytes} bytes for {width}x{height} step {step}', 'short')
    try:
        buf = np.frombuffer(msg.data, dtype=np.uint8, count=step * height).reshape(height, step)
    except (TypeError, ValueError, BufferError) as err:
        raise FrameError(f'image data is not a byte buffer: {err}', 'geometry') from None
    frame = buf[:, :row].reshape(height, width, 3)
    if msg.encoding == 'rgb8':
        frame = frame[:, :, ::-1]
    return np.ascontiguousarray(frame)
