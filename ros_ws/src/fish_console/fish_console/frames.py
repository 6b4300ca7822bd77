"""Camera/display frames for the browser (no rclpy): throttling, JPEG encoding, the binary packet.

Images reach the console at the camera's rate (50 frames per wall second in sim-image at 5x); the
page needs about 10. The node's reader keeps only the newest serialized message per channel inside
DDS and takes it when :class:`FrameThrottle` says a frame is due, so frames that would never be
shown are never copied or decoded. Image messages are converted with the core's
``fish_core.image.image_to_bgr`` (its ``FrameError`` names what is wrong with a frame).

A frame goes to the browser as one binary websocket message::

    byte 0      channel (1 camera, 2 tracker mask = tracker/debug_image, 3 display)
    bytes 1-3   zero
    bytes 4-7   n = length of the JSON header (uint32, little endian)
    8 .. 8+n    JSON header: stamp (source header stamp, s), recv (wall time the console got it, s),
                sent (wall time the packet was made, s), width/height (JPEG), src_width/src_height
                (the message), seq
    8+n ..      JPEG bytes
"""

from __future__ import annotations

import json
import struct
import time

import cv2
import numpy as np

CHANNELS = {'camera': 1, 'mask': 2, 'display': 3}
CHANNEL_NAMES = {v: k for k, v in CHANNELS.items()}


class EncodeError(ValueError):
    """A frame that cannot be encoded (message says why)."""


class FrameThrottle:
    """At most ``max_fps`` frames per second; the schedule does not drift (a late frame does not
    push the next one later than one period after the previous due time, unless it was a whole
    period late)."""

    def __init__(self, max_fps: float):
        if not max_fps > 0:
            raise ValueError('max_fps must be > 0')
        self.period = 1.0 / float(max_fps)
        self.next_due = 0.0

    def due(self, now: float) -> bool:
        return now >= self.next_due

    def take(self, now: float) -> bool:
        """True (and the slot is used) if a frame may go out at ``now``."""
        if now < self.next_due:
            return False
        nominal = self.next_due + self.period
        self.next_due = nominal if nominal > now else now + self.period
        return True

    def wait_time(self, now: float) -> float:
        return max(0.0, self.next_due - now)


def fit_width(shape, max_width: int):
    """(width, height) after scaling an image of ``shape`` (h, w, ...) down to at most max_width."""
    h, w = shape[:2]
    if max_width <= 0 or w <= max_width:
        return w, h
    return int(max_width), max(1, int(round(h * max_width / w)))


def scale_down(frame: np.ndarray, size) -> np.ndarray:
    """``frame`` resized to ``size`` (w, h), never up. Area averaging by a whole factor first (OpenCV's
    fast path; a fractional INTER_AREA is ~5x slower on a 1366x768 frame), then bilinear to the size."""
    h, w = frame.shape[:2]
    if size == (w, h):
        return frame
    k = min(w // size[0], h // size[1])
    if k >= 2:
        frame = cv2.resize(frame, (w // k, h // k), interpolation=cv2.INTER_AREA)
        if (frame.shape[1], frame.shape[0]) == tuple(size):
            return frame
    return cv2.resize(frame, tuple(size), interpolation=cv2.INTER_AREA if k < 2 else cv2.INTER_LINEAR)


def encode_jpeg(frame: np.ndarray, max_width: int = 640, quality: int = 75) -> tuple[bytes, tuple[int, int]]:
    """JPEG bytes of a BGR (or grey) uint8 image scaled down to at most ``max_width`` pixels."""
    if (
        not isinstance(frame, np.ndarray)
        or frame.dtype != np.uint8
        or frame.ndim not in (2, 3)
        or frame.size == 0
    ):
        raise EncodeError(
            f'expected a non-empty uint8 image, got {getattr(frame, "shape", None)} '
            f'{getattr(frame, "dtype", type(frame).__name__)}'
        )
    if not 1 <= int(quality) <= 100:
        raise EncodeError(f'JPEG quality must be in 1..100, got {quality}')
    size = fit_width(frame.shape, max_width)
    frame = scale_down(frame, size)
    ok, buf = cv2.imencode('.jpg', frame, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise EncodeError('cv2.imencode failed')
    return buf.tobytes(), size


def pack_frame(channel: str, header: dict, jpeg: bytes) -> bytes:
    head = json.dumps(header, separators=(',', ':')).encode()
    return struct.pack('<B3xI', CHANNELS[channel], len(head)) + head + jpeg


def unpack_frame(packet: bytes) -> tuple[str, dict, bytes]:
    """Inverse of :func:`pack_frame` (the page does the same in JavaScript)."""
    if len(packet) < 8:
        raise ValueError('frame packet shorter than its 8-byte prefix')
    code, n = struct.unpack_from('<B3xI', packet, 0)
    if code not in CHANNEL_NAMES or 8 + n > len(packet):
        raise ValueError(f'bad frame packet (channel {code}, header length {n}, {len(packet)} bytes)')
    return CHANNEL_NAMES[code], json.loads(packet[8 : 8 + n]), packet[8 + n :]


def make_packet(
    channel: str,
    frame: np.ndarray,
    stamp: float,
    recv: float,
    seq: int,
    max_width: int = 640,
    quality: int = 75,
) -> bytes:
    jpeg, (w, h) = encode_jpeg(frame, max_width, quality)
    header = {
        'stamp': stamp,
        'recv': recv,
        'sent': time.time(),
        'width': w,
        'height': h,
        'src_width': int(frame.shape[1]),
        'src_height': int(frame.shape[0]),
        'seq': seq,
    }
    return pack_frame(channel, header, jpeg)
