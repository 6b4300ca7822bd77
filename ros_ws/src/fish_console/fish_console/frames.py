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
from types import SimpleNamespace

import cv2
import numpy as np

from fish_core.image import FrameError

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


def parse_image_cdr(raw) -> SimpleNamespace:
    """A serialized sensor_msgs/Image (little-endian CDR, as DDS delivers it to a raw reader) as an
    object with the Image fields the core's ``fish_core.image.image_to_bgr`` reads -- without
    deserializing it: ``data`` is a view into ``raw``, so a 3 MB display frame is not copied into a
    Python message (rclpy's deserialize_message was a tenth of the console's CPU). FrameError (kind
    ``short`` or ``encoding``) when the bytes are not a whole little-endian Image."""
    view = memoryview(raw).cast('B')
    if len(view) < 4 or view[1] != 1:      # encapsulation: 0x00 0x01 = CDR little endian
        raise FrameError('not a little-endian CDR message', 'encoding')
    pos = 4

    def u32():
        nonlocal pos
        pos += -(pos - 4) % 4                # 4-byte alignment, counted after the encapsulation
        if pos + 4 > len(view):
            raise FrameError(f'serialized image cut short at byte {pos} of {len(view)}', 'short')
        value = int.from_bytes(view[pos:pos + 4], 'little')
        pos += 4
        return value

    def string():
        nonlocal pos
        n = u32()
        if pos + n > len(view):
            raise FrameError(f'serialized image cut short in a string at byte {pos}', 'short')
        text = bytes(view[pos:pos + n]).rstrip(b'\0').decode('utf-8', 'replace')
        pos += n
        return text

    sec, nanosec = u32(), u32()
    sec = sec - (1 << 32) if sec >= 1 << 31 else sec     # int32
    frame_id = string()
    height, width = u32(), u32()
    encoding = string()
    if pos + 1 > len(view):
        raise FrameError('serialized image cut short before is_bigendian', 'short')
    is_bigendian = view[pos]
    pos += 1
    step = u32()
    n = u32()
    if pos + n > len(view):
        raise FrameError(f'serialized image data cut short: {len(view) - pos} of {n} bytes', 'short')
    header = SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec), frame_id=frame_id)
    return SimpleNamespace(header=header, height=height, width=width, encoding=encoding,
                           is_bigendian=is_bigendian, step=step, data=view[pos:pos + n])
