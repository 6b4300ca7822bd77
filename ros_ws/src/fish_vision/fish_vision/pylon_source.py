"""Basler cameras (GigE, USB3, and pylon's camera emulation) through pypylon. No rclpy.

``PylonSource(ident, settings, clock_ns)`` opens the camera whose serial number, user-defined name,
friendly/full name or IP address is ``ident`` (None = the first camera pylon finds), applies the
settings through the GenICam node map with the SFNC names and the older Basler ones (``...Abs``),
reads every one back (a difference is a line in ``notes``) and grabs one frame after the other
(``GrabStrategy_LatestImageOnly``: when the node falls behind it gets the newest frame and counts the
skipped ones). ``read(timeout)`` -> ``Grab`` | ``NO_FRAME`` | None as in
aravis_source. Camera timestamps are the grab result's ``TimeStamp`` in ticks of
``GevTimestampTickFrequency`` (GigE) or ns (USB3 / SFNC cameras); the emulation gives 0 (none).
"""

from __future__ import annotations

import time

from .genicam import NO_FRAME, GenICamSource, Grab, TriggerPacer, close_enough, to_bgr
from .sources import SourceError


def load_pylon():
    try:
        from pypylon import genicam, pylon
    except ImportError as err:
        raise SourceError(f'parameter source: pylon:// needs pypylon ({err}); install it with '
                          '`scripts/setup --cameras`') from None
    return pylon, genicam


def _describe_device(d):
    ip = ''
    try:
        if d.IsIpAddressAvailable():
            ip = f', {d.GetIpAddress()}'
    except Exception:  # not every transport layer has addresses
        pass
    user = f' "{d.GetUserDefinedName()}"' if d.GetUserDefinedName() else ''
    return f'{d.GetModelName()} serial {d.GetSerialNumber()}{user} ({d.GetDeviceClass()}{ip})'


def list_cameras():
    pylon, _ = load_pylon()
    return [_describe_device(d) for d in pylon.TlFactory.GetInstance().EnumerateDevices()]


def _matches(d, ident):
    names = [d.GetSerialNumber(), d.GetUserDefinedName(), d.GetFriendlyName(), d.GetFullName()]
    try:
        if d.IsIpAddressAvailable():
            names.append(d.GetIpAddress())
    except Exception:
        pass
    return ident in [n for n in names if n]


# the GenICam nodes of each control: its auto node, then its value (SFNC name, the older Abs one)
_CONTROL_NODES = {'exposure': ('ExposureAuto', ('ExposureTime', 'ExposureTimeAbs')),
                  'gain': ('GainAuto', ('Gain', 'GainAbs'))}


class PylonSource(GenICamSource):
    kind = 'pylon'

    def __init__(self, ident, settings, clock_ns=time.time_ns):
        pylon, genicam = load_pylon()
        self.pylon, self.genicam = pylon, genicam
        self._init_source(ident, settings, clock_ns)
        self.cam = None
        tlf = pylon.TlFactory.GetInstance()
        devices = list(tlf.EnumerateDevices())
        chosen = devices[0] if devices and ident is None else \
            next((d for d in devices if ident is not None and _matches(d, ident)), None)
        if chosen is None:
            there = ('cameras found: ' + '; '.join(_describe_device(d) for d in devices)) if devices else \
                'no Basler camera found (GigE: same subnet, pylon IP Configurator; USB3: udev rules from ' \
                'the pylon package, USB 3 port)'
            raise SourceError(f'parameter source: no Basler camera {ident or "(first found)"}; {there}')
        try:
            self.cam = pylon.InstantCamera(tlf.CreateDevice(chosen))
            self.cam.Open()
            self.nodes = self.cam.GetNodeMap()
            self.name = f'Basler {_describe_device(chosen)}'
            self._configure(settings)
            self._start()
        except genicam.GenericException as err:
            self.close()
            raise SourceError(f'parameter source: Basler camera {ident or "(first found)"}: '
                              f'{str(err).splitlines()[0]}') from None

    # --- node map helpers ------------------------------------------------------------------------
    def _node(self, *names):
        for name in names:
            node = self.nodes.GetNode(name)
            if node is not None and self.genicam.IsAvailable(node):
                return node
        return None

    def _get(self, *names):
        node = self._node(*names)
        if node is None or not self.genicam.IsReadable(node):
            return None
        return node.ToString() if isinstance(node, self.genicam.IEnumeration) else node.GetValue()

    def _set(self, what, names, value):
        """Write the first available feature of ``names``; return True when it took the value."""
        node = self._node(*names)
        if node is None or not self.genicam.IsWritable(node):
            self._note(f'camera refused {what}: {"/".join(names)} not writable on this camera')
            return False
        try:
            if isinstance(node, self.genicam.IEnumeration):
                node.FromString(str(value))
            elif isinstance(node, self.genicam.IInteger):
                lo, hi, inc = node.GetMin(), node.GetMax(), max(1, node.GetInc())
                v = min(max(int(value), lo), hi)
                node.SetValue(lo + (v - lo) // inc * inc)
            else:
                node.SetValue(value)
            return True
        except self.genicam.GenericException as err:
            self._note(f'camera refused {what}: {str(err).splitlines()[0]}')
            return False

    def _entries(self, name):
        node = self._node(name)
        if node is None:
            return []
        return [e.GetSymbolic() for e in node.GetEntries() if self.genicam.IsAvailable(e)]

    # --- settings --------------------------------------------------------------------------------
    # the steps of GenICamSource._configure, in its order
    def _configure_format(self, s):
        """Pixel format, then the ROI (offsets to 0 first, so any width and height fit)."""
        if s.pixel_format:
            self._set(f'pixel_format={s.pixel_format}', ('PixelFormat',), s.pixel_format)
            got = self._get('PixelFormat')
            if got != s.pixel_format:
                self._note(f'camera refused pixel_format={s.pixel_format} (runs {got}; offers '
                           f'{", ".join(self._entries("PixelFormat"))})')
        if any(v is not None for v in (s.width, s.height, s.offset_x, s.offset_y)):
            for off in ('OffsetX', 'OffsetY'):
                if self._node(off) is not None and self.genicam.IsWritable(self._node(off)):
                    self._node(off).SetValue(0)
            for what, names, v in (('width', ('Width',), s.width), ('height', ('Height',), s.height),
                                   ('offset_x', ('OffsetX',), s.offset_x),
                                   ('offset_y', ('OffsetY',), s.offset_y)):
                if v is None:
                    continue
                self._set(f'{what}={v}', names, v)
                got = self._get(*names)
                if got != v:
                    node = self._node(*names)
                    self._note(f'camera refused {what}={v} (runs {got}; {node.GetMin()}..{node.GetMax()} '
                               f'step {node.GetInc()})')

    def _configure_trigger(self, s):
        """Free run, or a software / hardware trigger when the camera offers it (else free, noted)."""
        selector = next((t for t in ('FrameStart', 'FrameBurstStart', 'AcquisitionStart')
                         if t in self._entries('TriggerSelector')), None)
        if selector is not None:
            self._set('TriggerSelector', ('TriggerSelector',), selector)
        if s.trigger == 'free':
            if selector is not None:
                self._set('trigger_mode=free', ('TriggerMode',), 'Off')
        else:
            source = 'Software' if s.trigger == 'software' else s.trigger_source
            offered = self._entries('TriggerSource')
            if selector is None or source not in offered:
                self._note(f'camera refused trigger_source={source} (offers {", ".join(offered)}); '
                           'running free')
                s.trigger = 'free'
            else:
                self._set('TriggerMode', ('TriggerMode',), 'On')
                self._set(f'trigger_source={source}', ('TriggerSource',), source)

    def _configure_rate(self, s):
        """The frame rate of a free-running camera, and a note when it runs slower."""
        if s.fps and s.trigger == 'free':
            if self._node('AcquisitionFrameRateEnable') is not None:
                self._set('AcquisitionFrameRateEnable', ('AcquisitionFrameRateEnable',), True)
            names = ('AcquisitionFrameRate', 'AcquisitionFrameRateAbs')
            if self._set(f'fps={s.fps:g}', names, float(s.fps)):
                got = self._get(*names)
                if not close_enough(s.fps, got, rel=1e-2):
                    self._note(f'camera refused fps={s.fps:g} (runs {got:g})')
                result = self._get('ResultingFrameRate', 'ResultingFrameRateAbs')
                if result is not None and result < 0.99 * s.fps:
                    self._note(f'camera runs at {result:g} fps, below fps={s.fps:g} (exposure or bandwidth)')

    def _configure_auto_exposure(self, s):
        if s.auto_exposure is not None:
            self._set(f'auto_exposure={s.auto_exposure}', ('ExposureAuto',),
                      'Off' if s.auto_exposure == 1 else 'Continuous')

    def _configure_transport(self, s):
        if s.packet_size:
            if self._set(f'packet_size={s.packet_size}', ('GevSCPSPacketSize',), s.packet_size):
                got = self._get('GevSCPSPacketSize')
                if got != s.packet_size:
                    self._note(f'camera refused packet_size={s.packet_size} (runs {got})')

    def _features(self, features):
        """Raw GenICam features (name, value as text), each read back."""
        for name, value in features:
            node = self._node(name)
            if node is None or not hasattr(node, 'FromString'):
                self._note(f'camera refused feature {name}={value}: no such feature with a value')
                continue
            try:
                node.FromString(value)
            except self.genicam.GenericException as err:
                self._note(f'camera refused feature {name}={value}: {str(err).splitlines()[0]}')
            else:
                got = node.ToString()
                if got != value:
                    self._note(f'camera changed feature {name}={value} (reads back {got})')

    def _read_back(self, s):
        """What the camera runs: format, tick length, size, the values the node reports, its description."""
        self.pixel_format = self._get('PixelFormat')
        freq = self._get('GevTimestampTickFrequency')
        self.tick_ns = 1e9 / freq if freq else 1.0
        w, h = self._get('Width'), self._get('Height')
        self.size = (w, h)
        fps = self._get('ResultingFrameRate', 'ResultingFrameRateAbs')
        exposure = self._get('ExposureTime', 'ExposureTimeAbs')
        gain = self._get('Gain', 'GainAbs')
        self.values = {k: v for k, v in (('exposure_us', exposure), ('gain_db', gain), ('camera_fps', fps))
                       if v is not None}
        packet = self._get('GevSCPSPacketSize')
        self.describe = (f'{self.name}: {w}x{h}+{self._get("OffsetX")}+{self._get("OffsetY")} '
                         f'{self.pixel_format}, trigger {s.trigger}'
                         + (f' ({s.trigger_source})' if s.trigger == 'hardware' else '')
                         + (f', {fps:.3g} fps' if fps else '')
                         + (f', exposure {exposure:g} us' if exposure is not None else '')
                         + (f', gain {gain:g} dB' if gain is not None else '')
                         + (f', packet size {packet} B' if packet else ''))

    def _write_control(self, name, value, auto_off):
        """ExposureTime or Gain (GenICamSource.set_exposure / set_gain); what the camera reads back."""
        auto, names = _CONTROL_NODES[name]
        if auto_off and self._node(auto) is not None:
            self._set(f'{name} auto off', (auto,), 'Off')
        self._set(f'{name}={value:g}', names, float(value))
        return self._get(*names)

    def _read_back_text(self, name, got):
        return f'{got}'

    # --- streaming ---------------------------------------------------------------------------------
    def _start(self):
        self.cam.MaxNumBuffer.Value = max(2, self.settings.buffers)
        # fallen behind: the newest frame is handed out, the older ones are counted as skipped
        self.cam.StartGrabbing(self.pylon.GrabStrategy_LatestImageOnly)
        self._pacer = TriggerPacer(self.settings.fps)

    def _trigger(self):
        self._pacer.wait()
        with self._lock:
            self.cam.ExecuteSoftwareTrigger()

    def read(self, timeout=None):
        timeout = self.timeout if timeout is None else timeout
        pylon = self.pylon
        if self.lost or self.cam is None:
            return None
        try:
            if self.cam.IsCameraDeviceRemoved():
                self.lost = True
                return None
            if self.settings.trigger == 'software':
                self._trigger()
            result = self.cam.RetrieveResult(max(1, int(timeout * 1000)), pylon.TimeoutHandling_Return)
        except self.genicam.GenericException:
            self.lost = True
            return None
        host = self.clock_ns()
        if result is None or not result.IsValid():
            self.timeouts += 1
            return NO_FRAME if self.settings.trigger == 'hardware' else None
        try:
            if not result.GrabSucceeded():
                self.incomplete += 1
                return NO_FRAME
            skipped = result.GetNumberOfSkippedImages()
            self.skipped += skipped
            raw = result.GetArray()                        # a copy
            camera_ns, frame_id = int(result.TimeStamp * self.tick_ns), int(result.BlockID)
        finally:
            result.Release()
        image = to_bgr(raw, self.pixel_format)
        self._count_frame(frame_id, skipped)         # skipped ones are not lost
        return Grab(image, camera_ns, host, frame_id)

    def counters(self):
        """This source's and the stream grabber's own counters (pylon's Statistic_* nodes)."""
        out = self._source_counters()
        if self.cam is not None:
            nodes = self.cam.GetStreamGrabberNodeMap()
            for name in ('Statistic_Total_Buffer_Count', 'Statistic_Failed_Buffer_Count',
                         'Statistic_Buffer_Underrun_Count', 'Statistic_Missed_Frame_Count',
                         'Statistic_Resynchronization_Count', 'Statistic_Failed_Packet_Count',
                         'Statistic_Resend_Packet_Count'):
                node = nodes.GetNode(name)
                if node is not None and self.genicam.IsReadable(node):
                    out[f'stream.{name[10:]}'] = int(node.GetValue())
        return out

    def close(self):
        cam, self.cam = self.cam, None
        if cam is None:
            return
        for step in (cam.StopGrabbing, cam.Close, cam.DestroyDevice):
            try:
                step()
            except Exception:  # a removed camera throws on every call
                pass
