"""Machine-vision (GenICam) camera logic shared by the Aravis and pylon sources: no rclpy, no vendor
library. Tested without hardware.

- ``parse_camera_uri``: ``aravis://[ID]`` / ``pylon://[SERIAL]`` -> (scheme, id or None).
- ``camera_settings``: the node's parameters -> a validated ``CameraSettings`` (``bad parameter NAME: ..``).
- ``to_bgr``: a raw frame in a GenICam pixel format (Mono8/10/12/16, Bayer*8/10/12/16, RGB8, BGR8,
  BGRa8) -> HxWx3 uint8 BGR.
- ``ClockMapper``: camera timestamps -> the host (ROS) clock, with offset and drift estimated from
  (camera timestamp, host receive time) pairs by a running lower-envelope fit.
- ``GenICamSource``: what the two vendor sources share (counters, notes, read-back values, setting
  exposure and gain: the vendor source writes the control, the check of its read-back is shared).
- ``Grab``: one frame as a source hands it out; ``NO_FRAME``: "nothing yet, nothing wrong" (a
  hardware-triggered camera waiting for its trigger), which a ``Reopener`` does not count as a failure.
"""

from __future__ import annotations

import collections
import dataclasses
import re
import threading
import time

import cv2
import numpy as np

from .sources import SourceError

SCHEMES = ('aravis', 'pylon')
TRIGGERS = ('free', 'software', 'hardware')
STAMP_SOURCES = ('camera', 'receive')


class CameraSettingError(SourceError):
    """A camera setting (a GenICam parameter of the node) it refuses at start-up, message ``bad parameter
    NAME: ...`` (not fish_core's ParameterError, a model parameter out of its range)."""

    def __init__(self, name, why):
        super().__init__(f'bad parameter {name}: {why}')
        self.name = name


class _NoFrame:
    """Sentinel: no frame arrived in time, and that is normal (hardware trigger not fired)."""

    def __repr__(self):
        return 'NO_FRAME'

    def __bool__(self):
        return False


NO_FRAME = _NoFrame()


@dataclasses.dataclass
class Grab:
    """One frame from a machine-vision camera."""
    image: np.ndarray          # HxWx3 uint8 BGR, contiguous
    camera_ns: int             # the camera's timestamp of the exposure (ns of its clock); 0 = none
    host_ns: int               # host clock (the node's ROS clock) when the buffer was handed over
    frame_id: int              # the camera's frame / block counter (gaps = frames lost on the way)


def parse_camera_uri(spec):
    """('aravis' | 'pylon', id or None) for ``aravis://ID`` / ``pylon://SERIAL``; None for other sources."""
    m = re.fullmatch(r'([a-z]+)://(.*)', str(spec).strip())
    if not m or m.group(1) not in SCHEMES:
        return None
    ident = m.group(2).strip().rstrip('/')
    return m.group(1), (ident or None)


# --- parameters -----------------------------------------------------------------------------------
@dataclasses.dataclass
class CameraSettings:
    """What the node asks of a machine-vision camera; None = leave the camera's own value."""
    width: int | None = None
    height: int | None = None
    offset_x: int | None = None
    offset_y: int | None = None
    fps: float | None = None              # AcquisitionFrameRate (free run) / trigger rate (software)
    exposure: float | None = None         # ExposureTime, us
    auto_exposure: int | None = None      # 1 = ExposureAuto Off, 0/2/3 = Continuous
    gain: float | None = None             # Gain, dB
    pixel_format: str | None = None       # GenICam name, e.g. Mono8, BayerRG8
    trigger: str = 'free'                 # free | software | hardware
    trigger_source: str = 'Line1'         # hardware trigger input
    packet_size: int | None = None        # GigE Vision GevSCPSPacketSize, bytes
    buffers: int = 8                      # stream buffers queued
    features: tuple = ()                  # ((GenICam feature name, value as text), ...) written last

    def asked(self):
        """{name: value} of the settings that were asked for (for logs)."""
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}


def camera_settings(p):
    """Validate the node's camera parameters (a dict of their values) -> CameraSettings.

    The ranges are checked by the parameter descriptors already; this checks what they cannot."""
    def opt(name, leave):
        v = p.get(name, leave)
        return None if v is None or v == leave else v

    fmt = str(p.get('pixel_format', '') or '').strip() or None
    if fmt is not None and fmt_info(fmt) is None:
        raise CameraSettingError('pixel_format', f'{fmt!r} is not a format fish_camera converts to bgr8 '
                                 f'(one of {", ".join(SUPPORTED_FORMATS)}; empty = leave the camera\'s)')
    trigger = str(p.get('trigger_mode', 'free') or 'free').strip().lower()
    if trigger not in TRIGGERS:
        raise CameraSettingError('trigger_mode', f'{trigger!r} is not one of {", ".join(TRIGGERS)}')
    source = str(p.get('trigger_source', 'Line1') or 'Line1').strip()
    if not re.fullmatch(r'[A-Za-z][A-Za-z0-9_]*', source):
        raise CameraSettingError('trigger_source', f'{source!r} is not a GenICam trigger source name '
                                 '(e.g. Line1)')
    fps = p.get('fps', 0.0) or None
    if trigger == 'software' and fps is None:
        raise CameraSettingError('fps', 'trigger_mode software needs fps > 0 (the rate of the software '
                                 'triggers)')
    packet = opt('packet_size', 0)
    if packet is not None and not 576 <= packet <= 65535:
        raise CameraSettingError('packet_size', f'{packet} is outside 576..65535 bytes '
                                 '(0 = leave / negotiate)')
    features = parse_features(p.get('features', '') or '')
    return CameraSettings(features=features, width=opt('width', 0), height=opt('height', 0),
                          offset_x=opt('offset_x', -1),
                          offset_y=opt('offset_y', -1), fps=fps, exposure=opt('exposure', -1.0),
                          auto_exposure=opt('auto_exposure', -1), gain=opt('gain', -1.0), pixel_format=fmt,
                          trigger=trigger, trigger_source=source, packet_size=packet,
                          buffers=int(p.get('buffers', 8) or 8))


def parse_features(text):
    """'Name=Value; Name2=Value2' -> (('Name', 'Value'), ...): GenICam features written as given."""
    out = []
    for item in str(text).split(';'):
        item = item.strip()
        if not item:
            continue
        name, eq, value = item.partition('=')
        name, value = name.strip(), value.strip()
        if not eq or not re.fullmatch(r'[A-Za-z_][A-Za-z0-9_]*', name) or not value:
            raise CameraSettingError('features', f'{item!r} is not Name=Value (GenICam feature name, its '
                                     'value; items separated by ;)')
        out.append((name, value))
    return tuple(out)


#: exposure and gain: the read-back value's key, its unit, and how far off (beyond 1 %) still counts as set
CONTROLS = {'exposure': ('exposure_us', 'us', 1.0), 'gain': ('gain_db', 'dB', 0.05)}


def close_enough(asked, got, rel=1e-3, absolute=1e-6):
    """A float setting read back as asked (cameras round to their increments)."""
    return got is not None and abs(float(got) - float(asked)) <= max(absolute, rel * abs(float(asked)))


# --- pixel formats ----------------------------------------------------------------------------------
# GenICam (PFNC) Bayer names give the colours of the top-left 2x2 cell's first row; OpenCV names its
# conversions after the second row's 2nd and 3rd pixels, so RG (R at 0,0) is OpenCV's BG, etc.
_BAYER = {'RG': cv2.COLOR_BayerBG2BGR, 'BG': cv2.COLOR_BayerRG2BGR,
          'GR': cv2.COLOR_BayerGB2BGR, 'GB': cv2.COLOR_BayerGR2BGR}
_ALIASES = {'RGB8Packed': 'RGB8', 'BGR8Packed': 'BGR8', 'BGRA8Packed': 'BGRa8', 'RGBA8Packed': 'RGBa8',
            'BGRA8': 'BGRa8', 'RGBA8': 'RGBa8'}


def fmt_info(name):
    """(bits per sample, channels, OpenCV code or None) for a supported GenICam pixel format, else None."""
    name = _ALIASES.get(name, name)
    m = re.fullmatch(r'Mono(8|10|12|14|16)', name)
    if m:
        return int(m.group(1)), 1, cv2.COLOR_GRAY2BGR
    m = re.fullmatch(r'Bayer(RG|BG|GR|GB)(8|10|12|16)', name)
    if m:
        return int(m.group(2)), 1, _BAYER[m.group(1)]
    return {'RGB8': (8, 3, cv2.COLOR_RGB2BGR), 'BGR8': (8, 3, None),
            'BGRa8': (8, 4, cv2.COLOR_BGRA2BGR), 'RGBa8': (8, 4, cv2.COLOR_RGBA2BGR)}.get(name)


SUPPORTED_FORMATS = ('Mono8', 'Mono10', 'Mono12', 'Mono14', 'Mono16', 'BayerRG8', 'BayerBG8', 'BayerGR8',
                     'BayerGB8', 'BayerRG10', 'BayerRG12', 'BayerRG16', '(and the other Bayer orders)',
                     'RGB8', 'BGR8', 'BGRa8', 'RGBa8')


def raw_array(data, width, height, fmt):
    """The frame's bytes (unpacked formats only) as a HxW or HxWxC array of uint8 / uint16 (a view)."""
    info = fmt_info(fmt)
    if info is None:
        raise SourceError(f'pixel format {fmt} cannot be converted to bgr8 (set parameter pixel_format to '
                          f'one of {", ".join(SUPPORTED_FORMATS)})')
    bits, channels, _ = info
    dtype = np.dtype(np.uint8) if bits == 8 else np.dtype('<u2')
    n = width * height * channels
    buf = np.frombuffer(data, dtype=dtype, count=n) if len(data) >= n * dtype.itemsize else None
    if buf is None:
        raise SourceError(f'frame of {len(data)} bytes is short for {width}x{height} {fmt}')
    return buf.reshape((height, width, channels) if channels > 1 else (height, width))


def to_bgr(raw, fmt):
    """A raw frame (as ``raw_array`` gives it) in GenICam pixel format ``fmt`` -> HxWx3 uint8 BGR."""
    bits, channels, code = fmt_info(fmt)
    if bits > 8:                                   # 10/12/14/16-bit samples in 16-bit words
        raw = (raw >> (bits - 8)).astype(np.uint8)
    if code is None:
        return np.ascontiguousarray(raw)
    return cv2.cvtColor(raw, code)


# --- camera clock -> host clock ------------------------------------------------------------------------
class ClockMapper:
    """Maps camera timestamps (ns of the camera's own clock) onto the host clock.

    Each frame gives a pair (c, h): the camera's exposure timestamp and the host time its buffer was
    handed over. h - c = offset + drift * c + delay, with delay >= the frame's transfer time and
    otherwise random (network, scheduling). The fit is a lower envelope over the last ``window_s`` of
    camera time: the drift is the least-squares slope through the smallest h - c of each of ``bins``
    time bins (robust against frames that waited; 0 until ``min_span_s`` of frames are in, as jitter
    swamps it over shorter spans), and the offset puts that line under every pair.
    A stamp is then c mapped by the line: the exposure time on the host clock plus the smallest
    transfer delay seen (which arrival times cannot reveal; ``latency_ns`` subtracts a known one).
    Stamps never run backwards and are never later than the frame's own receive time.
    A camera clock that jumps back (camera reset, another camera) restarts the fit."""

    def __init__(self, window_s=30.0, bins=16, max_samples=4096, latency_ns=0, min_span_s=10.0):
        self.window_ns = int(window_s * 1e9)
        self.min_span_s = min(min_span_s, 0.5 * window_s)   # shorter spans: jitter swamps the drift
        self.bins = bins
        self.latency_ns = int(latency_ns)
        self.samples = collections.deque(maxlen=max_samples)
        self.resets = 0
        self._clear()

    def _clear(self):
        self.samples.clear()
        self.c0 = self.d0 = None
        self.slope = 0.0              # ns of host per s of camera, minus 1e9: drift * 1e9
        self.intercept = 0.0          # ns, relative to d0 at c0
        self.last_c = self.last_stamp = None
        self._since_fit = 0

    def reset(self):
        self._clear()

    def add(self, c, h):
        """Add one (camera ns, host ns) pair and return the frame's stamp on the host clock (int ns)."""
        c, h = int(c), int(h)
        if self.last_c is not None and (c <= self.last_c or c - self.last_c > self.window_ns):
            self.resets += 1
            self._clear()
        if self.c0 is None:
            self.c0, self.d0 = c, h - c
        self.samples.append((c, h))
        self.last_c = c
        while self.samples and self.samples[0][0] < c - self.window_ns:
            self.samples.popleft()
        self._since_fit += 1
        if len(self.samples) < 64 or self._since_fit >= 8:
            self._fit()
        stamp = self.map(c) - self.latency_ns
        stamp = min(stamp, h)
        if self.last_stamp is not None and stamp <= self.last_stamp:
            stamp = self.last_stamp + 1
        self.last_stamp = stamp
        return stamp

    def _fit(self):
        self._since_fit = 0
        a = np.array(self.samples, dtype=np.int64)
        x = (a[:, 0] - self.c0) * 1e-9                         # s of camera time
        y = ((a[:, 1] - a[:, 0]) - self.d0).astype(np.float64)  # ns: h - c relative to the first pair
        span = x[-1] - x[0]
        slope = 0.0
        if len(x) >= 8 and span >= self.min_span_s:
            edges = np.linspace(x[0], x[-1], self.bins + 1)
            idx = np.clip(np.searchsorted(edges, x, side='right') - 1, 0, self.bins - 1)
            bx, by = [], []
            for b in range(self.bins):
                sel = np.flatnonzero(idx == b)
                if sel.size:
                    k = sel[np.argmin(y[sel])]
                    bx.append(x[k])
                    by.append(y[k])
            if len(bx) >= 3:
                slope = float(np.polyfit(bx, by, 1)[0])
        self.slope = slope
        self.intercept = float(np.min(y - slope * x))           # the line under every pair

    def map(self, c):
        """Camera ns -> host ns by the current fit (no clamping)."""
        x = (int(c) - self.c0) * 1e-9
        return int(c) + self.d0 + int(round(self.intercept + self.slope * x))

    @property
    def offset_ns(self):
        """Host minus camera clock now (ns), by the fit."""
        return None if self.last_c is None else self.map(self.last_c) - self.last_c

    @property
    def drift_ppm(self):
        """Host clock rate relative to the camera's, minus 1, in parts per million."""
        return self.slope / 1e3

    def describe(self):
        if self.last_c is None:
            return 'no camera timestamps yet'
        return (f'clock offset {self.offset_ns / 1e9:+.6f} s, drift {self.drift_ppm:+.1f} ppm '
                f'(fit over {len(self.samples)} frames{f", {self.resets} restarts" if self.resets else ""})')

# --- opening and running a camera --------------------------------------------------------------------
class TriggerPacer:
    """Software-trigger timing of both GenICam sources: ``wait()`` returns when the next trigger at
    ``fps`` is due; a trigger that comes late is not made up for (no burst after a stall)."""

    def __init__(self, fps):
        self.fps = fps
        self.next = time.monotonic()

    def wait(self):
        now = time.monotonic()
        if now < self.next:
            time.sleep(self.next - now)
        self.next = max(self.next + 1.0 / self.fps, time.monotonic())


class GenICamSource:
    """What the Aravis and the pylon sources share: a streaming live source (the node runs a grab
    thread), its notes and read-back values, the frame counters and how a frame id gap counts."""
    live = True
    streaming = True           # frames arrive at the camera's pace: the node runs a grab thread
    rate = None

    def _init_source(self, ident, settings, clock_ns):
        self.ident, self.settings, self.clock_ns = ident, settings, clock_ns
        self.notes, self.refused, self.values = [], {}, {}
        # a free-running / software-triggered camera that sends nothing for this long has failed
        self.timeout = max(1.0, 3.0 / settings.fps) if settings.fps else 2.0
        self.lost = False
        self.incomplete = self.timeouts = self.missing = self.received = self.skipped = 0
        self._last_id = None
        self._lock = threading.Lock()    # the software trigger against a change of settings

    def _note(self, text):
        self.notes.append(text)

    def _configure(self, s):
        """Apply the settings in this order (format and ROI, trigger, rate: the rate depends on both;
        exposure, gain, transport, raw features), noting what the camera refused; read back what it
        runs. Each step is the vendor source's."""
        self._configure_format(s)
        self._configure_trigger(s)
        self._configure_rate(s)
        self._configure_auto_exposure(s)
        if s.exposure is not None:
            self.set_exposure(s.exposure)
        if s.gain is not None:
            self.set_gain(s.gain)
        self._configure_transport(s)
        self._features(s.features)
        self._read_back(s)

    def set_exposure(self, us):
        """Set the exposure time (us; auto exposure off unless auto_exposure keeps it) and return what
        the camera reads back."""
        return self._set_control('exposure', us, self.settings.auto_exposure in (None, 1))

    def set_gain(self, db):
        """Set the gain (dB; auto gain off) and return what the camera reads back."""
        return self._set_control('gain', db, True)

    def _set_control(self, name, value, auto_off):
        # the vendor source writes it (_write_control) and says what the camera allows (_read_back_text)
        key, unit, absolute = CONTROLS[name]
        with self._lock:
            got = self._write_control(name, value, auto_off)
        self.values[key] = got
        if not close_enough(value, got, rel=1e-2, absolute=absolute):
            allowed = self._read_back_text(name, got)
            self._note(f'camera refused {name}={value:g} {unit} (reads back {allowed})')
        return got

    def _count_frame(self, frame_id, skipped=0):
        """A frame handed out: frames between it and the last one, beyond the ``skipped`` ones this
        source dropped itself, were lost on the way."""
        self.received += 1
        if self._last_id is not None and frame_id > self._last_id + 1 + skipped:
            self.missing += frame_id - self._last_id - 1 - skipped
        self._last_id = frame_id

    def readback(self):
        """What the camera read back at open and after each change: exposure (us), gain (dB), fps.
        Cached: never a register read from the executor (an unresponsive camera would block it)."""
        return dict(self.values)

    def _source_counters(self):
        return {'received': self.received, 'incomplete': self.incomplete, 'missing': self.missing,
                'skipped': self.skipped, 'timeouts': self.timeouts}


def open_camera(scheme, ident, settings, clock_ns):
    """AravisSource / PylonSource for a parsed ``aravis://`` / ``pylon://`` source (SourceError if not)."""
    settings = dataclasses.replace(settings)            # a source may change its copy (trigger fallback)
    if scheme == 'aravis':
        from .aravis_source import AravisSource
        return AravisSource(ident, settings, clock_ns)
    from .pylon_source import PylonSource
    return PylonSource(ident, settings, clock_ns)


# stream counters worth a place in the rate log line (all of them go to the diagnostics)
LOGGED_STREAM_COUNTERS = ('n_failures', 'n_underruns', 'n_missing_frames', 'n_missing_packets',
                          'n_resent_packets', 'Failed_Buffer_Count', 'Buffer_Underrun_Count',
                          'Missed_Frame_Count', 'Failed_Packet_Count')


class GrabLoop:
    """The body of the node's grab thread: read the (Reopener-wrapped) camera, stamp each frame and
    hand it to ``publish(grab, stamp_ns)``; ``log(level, text)`` gets the camera's notes (refused
    settings), the Reopener's events and the timestamp source. No rclpy: ``step()`` is one read."""

    def __init__(self, reopener, publish, log, stamp_source='camera', clock_window=30.0, idle=0.05):
        self.reopener, self.publish, self.log = reopener, publish, log
        self.stamp_source = stamp_source
        self.mapper = ClockMapper(window_s=clock_window)
        self.idle = idle
        self.published = 0
        self.camera_stamps = None          # True: camera timestamps mapped; False: receive time
        self._seen = None
        self._stop = threading.Event()

    @property
    def camera(self):
        return self.reopener.source

    def _check_source(self):
        cam = self.reopener.source
        if cam is not None and cam is not self._seen:
            self._seen = cam
            self.mapper.reset()
            self.camera_stamps = None
            self.log('info', f'camera open: {cam.describe}')
            for note in cam.notes:
                self.log('warn', note)
            cam.notes.clear()

    def step(self):
        """One read; returns the published Grab or None."""
        item = self.reopener.read()
        for line in self.reopener.events:
            self.log('warn', line)
        self.reopener.events.clear()
        self._check_source()
        cam = self.reopener.source
        if cam is not None:
            for note in cam.notes:                 # e.g. a runtime exposure change refused
                self.log('warn', note)
            cam.notes.clear()
        if not isinstance(item, Grab):
            if cam is None:
                self._stop.wait(self.idle)          # waiting for the next reopen attempt
            return None
        stamp = self.stamp(item)
        self.publish(item, stamp)
        self.published += 1
        return item

    def stamp(self, grab):
        if self.stamp_source == 'camera' and grab.camera_ns > 0:
            if self.camera_stamps is None:
                self.camera_stamps = True
                self.log('info', 'header.stamp = camera exposure timestamps mapped onto the ROS clock')
            return self.mapper.add(grab.camera_ns, grab.host_ns)
        if self.camera_stamps is None:
            self.camera_stamps = False
            self.log('info' if self.stamp_source == 'receive' else 'warn',
                     'header.stamp = receive time' + ('' if self.stamp_source == 'receive' else
                                                      ' (the camera gives no timestamps: TimeStamp 0)'))
        return grab.host_ns

    def run(self):
        while not self._stop.is_set():
            try:
                self.step()
            except Exception as err:  # one bad frame must not end the thread
                if self._stop.is_set():
                    return
                try:
                    self.log('error', f'grab failed: {type(err).__name__}: {err}')
                except Exception:  # logging gone (shutdown): stop quietly
                    return
                self._stop.wait(self.idle)

    def stop(self):
        self._stop.set()

    def status(self):
        """{counters...} of the open camera plus the clock fit, for the rate log and diagnostics."""
        cam = self.reopener.source
        out = dict(cam.counters()) if cam is not None else {}
        if cam is not None and hasattr(cam, 'readback'):
            try:
                out.update(cam.readback())
            except Exception:  # a camera going away mid-read: counters only
                pass
        out.update(published=self.published, reopened=self.reopener.reopened,
                   connected=cam is not None)
        if self.camera_stamps:
            out.update(clock_offset_s=self.mapper.offset_ns / 1e9, clock_drift_ppm=self.mapper.drift_ppm,
                       clock_fit_frames=len(self.mapper.samples))
        return out

    def summary(self):
        """The camera part of the node's periodic log line."""
        s = self.status()
        if not s['connected']:
            return f'camera not connected (reopened {s["reopened"]} times so far)'
        stream = ', '.join(f'{k[7:]} {v}' for k, v in s.items()
                           if k.startswith('stream.') and k[7:] in LOGGED_STREAM_COUNTERS)
        clock = self.mapper.describe() if self.camera_stamps else 'stamps = receive time'
        return (f'camera: received {s["received"]}, incomplete {s["incomplete"]}, dropped (frame id gaps) '
                f'{s["missing"]}, skipped (node behind) {s.get("skipped", 0)}, timeouts {s["timeouts"]}; '
                f'stream: {stream or "-"}; {clock}')


def check_bindings(scheme):
    """SourceError (with the set-up hint) when the vendor bindings for ``scheme`` are not installed."""
    if scheme == 'aravis':
        from .aravis_source import load_aravis
        load_aravis()
    else:
        from .pylon_source import load_pylon
        load_pylon()
