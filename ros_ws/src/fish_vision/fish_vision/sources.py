"""Frame sources for fish_camera (no rclpy): V4L2/UVC device, video file, folder of images.

``open_source(spec, kind='auto', ...)`` returns a source with ``read() -> frame | None`` (None = no
frame this time), ``rate`` (the file's own frame rate, or None) and ``close()``; a source that cannot
be opened raises SourceError with a message naming the ``source`` parameter. A finished file raises
EndOfSource from read() unless it loops. ``Reopener`` wraps a device: a failed read closes it and
reopens it later with capped exponential back-off (``next_delay``), driven by an injected clock so it
is testable without hardware.
"""

import math
import os
import re
import time

import cv2
import numpy as np

IMAGE_EXTENSIONS = ('.png', '.jpg', '.jpeg', '.bmp', '.tif', '.tiff', '.ppm', '.pgm', '.webp')
KINDS = ('auto', 'device', 'file', 'folder')


class SourceError(RuntimeError):
    """The source cannot be opened or used (message names the parameter)."""


class EndOfSource(Exception):
    """A video file or image folder has no more frames (and does not loop)."""


def as_bgr(frame):
    """Any frame OpenCV gives (gray, BGRA, 16-bit) -> HxWx3 uint8 BGR, contiguous."""
    if frame is None or frame.size == 0:
        return None
    if frame.dtype != np.uint8:
        frame = cv2.convertScaleAbs(frame, alpha=255.0 / max(1.0, float(np.iinfo(frame.dtype).max))
                                    if frame.dtype.kind in 'ui' else 255.0)
    if frame.ndim == 2:
        frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    elif frame.shape[2] == 4:
        frame = cv2.cvtColor(frame, cv2.COLOR_BGRA2BGR)
    return np.ascontiguousarray(frame)


def resolve_kind(spec, kind='auto'):
    """('device', int | path) / ('file', path) / ('folder', path) for a `source` parameter value."""
    if kind not in KINDS:
        raise SourceError(f"bad parameter source_type: {kind!r} is not one of {', '.join(KINDS)}")
    spec = str(spec).strip()
    if not spec:
        raise SourceError('bad parameter source is empty '
                          '(give /dev/videoN, a camera index, a video file or a folder)')
    if kind == 'device' or (kind == 'auto' and (spec.isdigit() or re.fullmatch(r'/dev/video\d+', spec))):
        return 'device', (int(spec) if spec.isdigit() else spec)
    if kind == 'folder' or (kind == 'auto' and os.path.isdir(spec)):
        if not os.path.isdir(spec):
            raise SourceError(f'bad parameter source: folder {spec} does not exist')
        return 'folder', spec
    if not os.path.exists(spec):
        raise SourceError(f'bad parameter source: {spec} does not exist (not a device, file or folder)')
    return 'file', spec


# --- V4L2 / UVC device (or anything cv2.VideoCapture opens, treated as a live camera) ---------
SETTING_PROPS = {
    'width': cv2.CAP_PROP_FRAME_WIDTH,
    'height': cv2.CAP_PROP_FRAME_HEIGHT,
    'fps': cv2.CAP_PROP_FPS,
    'auto_exposure': cv2.CAP_PROP_AUTO_EXPOSURE,
    'exposure': cv2.CAP_PROP_EXPOSURE,
    'gain': cv2.CAP_PROP_GAIN,
    'buffersize': cv2.CAP_PROP_BUFFERSIZE,
}


class DeviceSource:
    live = True

    def __init__(self, target, settings=None, backend=None):
        self.target = target
        self.settings = {k: v for k, v in (settings or {}).items() if v is not None}
        if backend is None:
            backend = cv2.CAP_V4L2 if (isinstance(target, int) or str(target).startswith('/dev/video')) \
                and hasattr(cv2, 'CAP_V4L2') else cv2.CAP_ANY
        self.backend = backend
        self.cap = None
        self.refused = {}
        self.rate = None
        self.open()

    def open(self):
        cap = cv2.VideoCapture(self.target, self.backend)
        if not cap.isOpened():
            cap.release()
            raise SourceError(f'bad parameter source: cannot open camera {self.target!r}')
        self.refused = apply_settings(cap, self.settings)
        self.cap = cap

    def read(self):
        if self.cap is None:
            return None
        ok, frame = self.cap.read()
        return as_bgr(frame) if ok else None

    def close(self):
        if self.cap is not None:
            self.cap.release()
            self.cap = None


def apply_settings(cap, settings):
    """Set each CAP_PROP; return {name: (asked, got)} for those the backend refused or changed."""
    refused = {}
    for name, value in settings.items():
        prop = SETTING_PROPS[name]
        accepted = cap.set(prop, float(value))
        got = cap.get(prop)
        if not accepted or (name in ('width', 'height') and int(round(got)) != int(value)) or \
                (name == 'fps' and got > 0 and abs(got - value) > 0.5):
            refused[name] = (value, got)
    return refused


# --- video file ---------------------------------------------------------------------------------
class VideoFileSource:
    live = False

    def __init__(self, path, loop=False):
        self.path = path
        self.loop = loop
        self.cap = cv2.VideoCapture(path)
        if not self.cap.isOpened():
            self.cap.release()
            raise SourceError(f'bad parameter source: cannot open video file {path} '
                              '(not a video OpenCV can read)')
        ok, frame = self.cap.read()
        if not ok:
            self.cap.release()
            raise SourceError(f'bad parameter source: video file {path} has no readable frame')
        self._first = as_bgr(frame)
        rate = self.cap.get(cv2.CAP_PROP_FPS)
        self.rate = rate if rate and math.isfinite(rate) and rate > 0 else None
        self.frames = 0
        self.refused = {}

    def read(self):
        if self._first is not None:
            frame, self._first = self._first, None
            self.frames += 1
            return frame
        ok, frame = self.cap.read()
        if not ok:
            if not self.loop:
                raise EndOfSource(f'end of video file {self.path} after {self.frames} frames')
            self.cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, frame = self.cap.read()
            if not ok:                          # some containers cannot seek: reopen instead
                self.cap.release()
                self.cap = cv2.VideoCapture(self.path)
                ok, frame = self.cap.read()
                if not ok:
                    raise EndOfSource(f'video file {self.path} cannot be rewound')
        self.frames += 1
        return as_bgr(frame)

    def close(self):
        self.cap.release()


# --- folder of images ----------------------------------------------------------------------------
class FolderSource:
    live = False

    def __init__(self, folder, loop=False):
        self.folder = folder
        self.loop = loop
        self.files = sorted(os.path.join(folder, f) for f in os.listdir(folder)
                            if f.lower().endswith(IMAGE_EXTENSIONS))
        if not self.files:
            raise SourceError(f'bad parameter source: folder {folder} holds no images '
                              f'({", ".join(IMAGE_EXTENSIONS)})')
        self.index = 0
        self.frames = 0
        self.rate = None
        self.refused = {}
        self.skipped = []
        if self._peek() is None:
            raise SourceError(f'bad parameter source: no image in folder {folder} is readable')

    def _peek(self):
        for path in self.files:
            if cv2.imread(path, cv2.IMREAD_UNCHANGED) is not None:
                return path
        return None

    def read(self):
        for _ in range(len(self.files)):
            if self.index >= len(self.files):
                if not self.loop:
                    raise EndOfSource(f'end of image folder {self.folder} after {self.frames} frames')
                self.index = 0
            path = self.files[self.index]
            self.index += 1
            frame = as_bgr(cv2.imread(path, cv2.IMREAD_UNCHANGED))
            if frame is not None:
                self.frames += 1
                return frame
            self.skipped.append(path)
        raise EndOfSource(f'no readable image left in {self.folder}')

    def close(self):
        pass


def open_source(spec, kind='auto', loop=False, settings=None):
    kind, target = resolve_kind(spec, kind)
    if kind == 'device':
        return DeviceSource(target, settings)
    if kind == 'folder':
        return FolderSource(target, loop)
    return VideoFileSource(target, loop)


# --- reopening a vanished camera -----------------------------------------------------------------
def next_delay(delay, initial=0.5, factor=2.0, maximum=8.0):
    """Capped exponential back-off: 0 -> initial -> initial*factor -> ... -> maximum."""
    return initial if delay <= 0 else min(maximum, delay * factor)


class Reopener:
    """A live source that survives its device vanishing: after `failures` failed reads in a row it is
    closed; reopening is tried at growing intervals until it works. ``events`` collects log lines."""

    def __init__(self, source, opener, clock=time.monotonic, failures=3, initial=0.5, maximum=8.0):
        self.source = source
        self.opener = opener          # () -> new source; raises SourceError while the device is gone
        self.clock = clock
        self.failures = failures
        self.initial, self.maximum = initial, maximum
        self.misses = 0
        self.delay = 0.0
        self.retry_at = None
        self.reopened = 0
        self.events = []

    @property
    def rate(self):
        return self.source.rate if self.source is not None else None

    def read(self):
        if self.source is None:
            now = self.clock()
            if self.retry_at is not None and now < self.retry_at:   # None: try at once
                return None
            try:
                self.source = self.opener()
            except SourceError as err:
                self.delay = next_delay(self.delay, self.initial, 2.0, self.maximum)
                self.retry_at = now + self.delay
                self.events.append(f'camera still unavailable ({err}); next try in {self.delay:g} s')
                return None
            self.reopened += 1
            self.misses = 0
            self.delay = 0.0
            self.events.append(f'camera reopened (reopen #{self.reopened})')
        frame = self.source.read()
        if frame is not None:
            self.misses = 0
            return frame
        self.misses += 1
        if self.misses >= self.failures:
            self.source.close()
            self.source = None
            self.delay = next_delay(0.0, self.initial, 2.0, self.maximum)
            self.retry_at = self.clock() + self.delay
            self.events.append(f'camera lost after {self.misses} failed reads; reopening in {self.delay:g} s')
        return None

    def close(self):
        if self.source is not None:
            self.source.close()
            self.source = None


class Prefetcher:
    """Decodes the next frames of a file source in a background thread (OpenCV releases the GIL while
    decoding), so decoding overlaps publishing: read() hands out the next decoded frame or None if it
    is not ready yet; EndOfSource is passed on in order."""

    def __init__(self, source, depth=2):
        import queue
        import threading

        self.source = source
        self.rate = source.rate
        self.live = source.live
        self.refused = source.refused
        self._queue = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='fish_camera-decode', daemon=True)
        self._thread.start()

    def _run(self):
        import queue
        while not self._stop.is_set():
            try:
                item = self.source.read()
            except EndOfSource as end:
                item = end
            except Exception as err:   # handed to the reader
                item = EndOfSource(f'reading the source failed: {err}')
            while not self._stop.is_set():
                try:
                    self._queue.put(item, timeout=0.1)
                    break
                except queue.Full:
                    continue
            if isinstance(item, EndOfSource):
                return

    def read(self, timeout=0.0):
        """The next decoded frame; waits up to `timeout` s for it (None if still not ready)."""
        import queue
        try:
            item = self._queue.get(timeout=timeout) if timeout > 0 else self._queue.get_nowait()
        except queue.Empty:
            return None
        if isinstance(item, EndOfSource):
            raise item
        return item

    def close(self):
        self._stop.set()
        self._thread.join(2.0)
        self.source.close()
