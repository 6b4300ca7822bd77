"""Any camera source in a thread of its own, each frame handed to a callback: for a node that takes
frames from a camera in its own process (the tracker's ``source:=camera``) instead of over a topic.
No rclpy.

``CameraStream(spec, deliver, log, clock_ns, ...)`` opens ``spec`` as the camera node would (a
device, a video file, a folder of images: ``sources.open_source``; ``aravis://`` / ``pylon://``:
``genicam.open_camera``, reopened with back-off when it vanishes) and, once ``start()``ed, calls
``deliver(image, stamp_ns)`` for every frame from its grab thread: a GenICam camera at its own pace,
stamped by ``genicam.GrabLoop`` (exposure timestamps mapped onto the host clock); a file or folder at
``fps`` (0 = the file's own rate; a folder or a file without one: as fast as ``deliver`` returns),
stamped with ``clock_ns()`` as it is read. A file that ends (no ``loop``) stops the stream and sets
``finished`` to the reason. Bad settings raise SourceError naming the parameter (``name_prefix``
puts the node's own parameter names in the messages)."""

from __future__ import annotations

import threading
import time

from . import genicam
from .sources import EndOfSource, Prefetcher, Reopener, SourceError, next_delay, open_source


def log_with(logger):
    """A ``log(level, text)`` (level 'error', 'warn' or 'info') onto a node's logger: one call site per
    severity, as rclpy refuses a severity change at the same caller."""
    def log(level, text):
        if level == 'error':
            logger.error(text)
        elif level == 'warn':
            logger.warning(text)
        else:
            logger.info(text)
    return log


def camera_reopener(scheme, ident, settings, clock_ns, maximum, log):
    """A Reopener of a GenICam camera, opened at once; a camera not there yet (a wrong id) is said
    with the cameras that are there and tried again with back-off (settings it refuses raise)."""
    opener = lambda: genicam.open_camera(scheme, ident, settings, clock_ns)  # noqa: E731
    reopener = Reopener(None, opener, maximum=maximum)
    try:
        reopener.source = opener()
    except genicam.CameraSettingError:
        raise
    except SourceError as err:
        reopener.delay = next_delay(0.0, reopener.initial, 2.0, reopener.maximum)
        reopener.retry_at = time.monotonic() + reopener.delay
        log('error', f'{err}; retrying in {reopener.delay:g} s, then with back-off')
    return reopener


class CameraStream:
    def __init__(self, spec, deliver, log, clock_ns, fps=0.0, width=0, height=0, loop=False,
                 pixel_format='', features='', stamp_source='camera', reopen_max_delay=8.0):
        self.spec, self.deliver, self.log, self.clock_ns = spec, deliver, log, clock_ns
        self.finished = None            # why the stream ended (a file's end, or a failure)
        self.failed = False
        self.frames = 0
        self._stop = threading.Event()
        self._thread = None
        self.grab = None
        uri = genicam.parse_camera_uri(spec)
        if uri is not None:
            scheme, ident = uri
            settings = genicam.camera_settings({
                'fps': fps, 'width': width, 'height': height, 'pixel_format': pixel_format,
                'features': features})
            genicam.check_bindings(scheme)
            self.source = camera_reopener(scheme, ident, settings, clock_ns, reopen_max_delay, log)
            self.grab = genicam.GrabLoop(self.source, self._grabbed, log, stamp_source=stamp_source)
            self.kind, self.rate = scheme, fps or None
            return
        sizes = {'width': width or None, 'height': height or None, 'fps': fps or None, 'buffersize': 1}
        source = open_source(spec, 'auto', loop, sizes)
        self.kind = 'device' if source.live else 'file/folder'
        if source.live:
            self.source = Reopener(source, lambda: open_source(spec, 'device', loop, sizes),
                                   maximum=reopen_max_delay)
        else:
            self.source = Prefetcher(source)
        self.rate = fps or source.rate or None
        self._pacer = genicam.TriggerPacer(self.rate) if self.rate and not source.live else None

    def _grabbed(self, grab, stamp_ns):
        self.frames += 1
        self.deliver(grab.image, stamp_ns)

    def _read_loop(self):
        while not self._stop.is_set():
            if self._pacer is not None:
                self._pacer.wait()
            try:
                frame = self.source.read(0.5) if isinstance(self.source, Prefetcher) else self.source.read()
            except EndOfSource as end:
                self.finished = f'{end}; tracked {self.frames} frames'
                return
            stamp = self.clock_ns()
            for line in getattr(self.source, 'events', ()):
                self.log('warn', line)
            if getattr(self.source, 'events', None):
                self.source.events.clear()
            if frame is None:
                continue
            self.frames += 1
            self.deliver(frame, stamp)

    def _run(self):
        try:
            if self.grab is not None:
                self.grab.run()
            else:
                self._read_loop()
        except Exception as err:  # the reason goes to the node, which ends with it
            self.failed = True
            self.finished = f'camera stream failed: {type(err).__name__}: {err}'

    def start(self):
        self._thread = threading.Thread(target=self._run, name='camera-stream', daemon=True)
        self._thread.start()

    def stop(self):
        self._stop.set()
        if self.grab is not None:
            self.grab.stop()
        if self._thread is not None:
            self._thread.join(5.0)
        self.source.close()
