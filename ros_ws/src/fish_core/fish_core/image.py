"""sensor_msgs/Image <-> numpy without per-pixel Python loops (no rclpy import; works on message objects,
as image_geometry does: any object with the Image fields will do)."""

from __future__ import annotations

import array
from typing import Any

import numpy as np


class FrameError(ValueError):
    """An image that cannot be used (wrong encoding, shape or type, empty, data that does not match its
    size, a size that differs from the background); the message says which."""


def fill_image(msg: Any, frame: np.ndarray, encoding: str = 'bgr8') -> Any:
    """Fill an Image message's geometry and data from an HxWx3 uint8 array (one copy, ~1 ms per 4 MB)."""
    frame = np.ascontiguousarray(frame)
    msg.height, msg.width = int(frame.shape[0]), int(frame.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = int(frame.strides[0])
    data = array.array('B')
    data.frombytes(frame.data)
    msg.data = data
    return msg


def image_to_bgr(msg: Any) -> np.ndarray:
    """A bgr8 (or rgb8, converted) Image as an HxWx3 uint8 view; FrameError with the reason otherwise."""
    if msg.width == 0 or msg.height == 0 or len(msg.data) == 0:
        raise FrameError(f'empty image ({msg.width}x{msg.height}, {len(msg.data)} bytes)')
    if msg.encoding not in ('bgr8', 'rgb8'):
        raise FrameError(f'unsupported encoding {msg.encoding!r} (the tracker needs bgr8)')
    row = msg.width * 3
    if msg.step < row or len(msg.data) < msg.step * msg.height:
        raise FrameError(f'image data too short: {len(msg.data)} bytes for {msg.width}x{msg.height} '
                         f'step {msg.step}')
    buf = np.frombuffer(msg.data, dtype=np.uint8, count=msg.step * msg.height).reshape(msg.height, msg.step)
    frame = buf[:, :row].reshape(msg.height, msg.width, 3)
    if msg.encoding == 'rgb8':
        frame = frame[:, :, ::-1]
    return np.ascontiguousarray(frame)
