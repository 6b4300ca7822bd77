"""GenICam cameras (GigE Vision, USB3 Vision: FLIR, Basler, Allied Vision, ...) through Aravis 0.8
and its GObject bindings (PyGObject + the gir1.2-aravis-0.8 typelib; `scripts/setup --cameras`).
No rclpy.

``AravisSource(ident, settings, clock_ns)`` opens the camera ``ident`` (an Aravis device id such as
``Basler-21234567``, a serial number, a user-defined name, a MAC or an IP address; None = the first
camera), applies the settings and reads them back (every difference is a line in ``notes``), and
streams: ``read(timeout)`` -> ``Grab`` | ``NO_FRAME`` (nothing yet, not a fault: incomplete frame or
hardware trigger not fired) | None (a failed read: no frame in time, or the camera is gone).
A camera that cannot be found raises SourceError naming the cameras that are there.
"""

from __future__ import annotations

import re
import time

from .genicam import NO_FRAME, GenICamSource, Grab, TriggerPacer, close_enough, raw_array, to_bgr
from .sources import SourceError

_ARV = None


def load_aravis():
    """The Aravis module (gi.repository.Aravis 0.8), or SourceError saying how to install it."""
    global _ARV
    if _ARV is None:
        try:
            import gi
            gi.require_version('Aravis', '0.8')
            from gi.repository import Aravis
        except (ImportError, ValueError) as err:
            raise SourceError(f'parameter source: aravis:// needs the Aravis GObject bindings ({err}); '
                              'install them with `scripts/setup --cameras`') from None
        _ARV = Aravis
    return _ARV


def _glib_error():
    from gi.repository import GLib
    return GLib.Error


def list_cameras():
    """One line per camera Aravis finds (GigE Vision discovery + USB3 Vision enumeration)."""
    arv = load_aravis()
    arv.update_device_list()
    out = []
    for i in range(arv.get_n_devices()):
        out.append(f'{arv.get_device_id(i)} ({arv.get_device_vendor(i)} {arv.get_device_model(i)}, serial '
                   f'{arv.get_device_serial_nbr(i)}, {arv.get_device_protocol(i)} '
                   f'{arv.get_device_address(i)})')
    return out


def resolve(ident):
    """An Aravis device id for ``ident`` when it names a listed camera by serial number or address
    (Aravis itself knows ids, vendor-serial, user names, MACs and addresses); else ``ident``."""
    if ident is None or re.fullmatch(r'[0-9.]+', ident):        # first camera / an IP: no discovery
        return ident
    arv = load_aravis()
    arv.update_device_list()
    for i in range(arv.get_n_devices()):
        if ident in (arv.get_device_serial_nbr(i), arv.get_device_address(i), arv.get_device_id(i)):
            return arv.get_device_id(i)
    return ident


def missing_message(ident, why):
    try:
        found = list_cameras()
    except Exception as err:  # the listing is a hint; never hide the real error
        found = [f'(listing failed: {err})']
    there = ('cameras found: ' + '; '.join(found)) if found else \
        'no GenICam camera found (GigE: camera and host NIC on one subnet, MTU; USB3: udev rules, cable)'
    return f'parameter source: cannot open Aravis camera {ident or "(first found)"} ({why}); {there}'


# Aravis.Camera's calls of each control: auto available, set auto, set, get, bounds
_CONTROL_CALLS = {
    'exposure': ('is_exposure_auto_available', 'set_exposure_time_auto', 'set_exposure_time',
                 'get_exposure_time', 'get_exposure_time_bounds'),
    'gain': ('is_gain_auto_available', 'set_gain_auto', 'set_gain', 'get_gain', 'get_gain_bounds'),
}


class AravisSource(GenICamSource):
    kind = 'aravis'

    def __init__(self, ident, settings, clock_ns=time.time_ns):
        self.arv = arv = load_aravis()
        self._init_source(ident, settings, clock_ns)
        GLibError = _glib_error()
        try:
            self.cam = arv.Camera.new(resolve(ident))
        except GLibError as err:
            raise SourceError(missing_message(ident, err.message)) from None
        if self.cam is None:
            raise SourceError(missing_message(ident, 'not found'))
        try:
            self.name = (f'{self.cam.get_vendor_name()} {self.cam.get_model_name()} '
                         f'(id {self.cam.get_device_id()})')
            self._configure(settings)
            self._start()
        except GLibError as err:
            self.close()
            raise SourceError(f'parameter source: Aravis camera {self.name}: {err.message}') from None

    # --- settings --------------------------------------------------------------------------------
    def _try(self, what, fn, *args):
        try:
            fn(*args)
            return True
        except _glib_error() as err:
            self._note(f'camera refused {what}: {err.message}')
            return False

    # the steps of GenICamSource._configure, in its order
    def _configure_format(self, s):
        """Pixel format, then the region."""
        cam = self.cam
        if s.pixel_format:
            offered = list(cam.dup_available_pixel_formats_as_strings() or [])
            if s.pixel_format in offered:
                self._try(f'pixel_format={s.pixel_format}', cam.set_pixel_format_from_string, s.pixel_format)
            got = cam.get_pixel_format_as_string()
            if got != s.pixel_format:
                self._note(f'camera refused pixel_format={s.pixel_format} (runs {got}; offers '
                           f'{", ".join(offered)})')
        if any(v is not None for v in (s.width, s.height, s.offset_x, s.offset_y)):
            x, y, w, h = cam.get_region()
            want = (s.offset_x if s.offset_x is not None else 0, s.offset_y if s.offset_y is not None else 0,
                    s.width or w, s.height or h)
            self._try(f'region {want[2]}x{want[3]}+{want[0]}+{want[1]}', cam.set_region, *want)
            got = tuple(cam.get_region())
            if got != want:
                wb, hb = cam.get_width_bounds(), cam.get_height_bounds()
                self._note(f'camera refused region {want[2]}x{want[3]}+{want[0]}+{want[1]} (runs '
                           f'{got[2]}x{got[3]}+{got[0]}+{got[1]}; width {wb.min}..{wb.max} step '
                           f'{cam.get_width_increment()}, height {hb.min}..{hb.max} step '
                           f'{cam.get_height_increment()})')

    def _configure_trigger(self, s):
        """Free run, or a software / hardware trigger when the camera offers it (else free, noted)."""
        cam = self.cam
        if s.trigger == 'free':
            self._try('trigger_mode=free', cam.clear_triggers)
        else:
            source = 'Software' if s.trigger == 'software' else s.trigger_source
            offered = list(cam.dup_available_trigger_sources() or [])
            if source not in offered:
                self._note(f'camera refused trigger_source={source} (offers {", ".join(offered)}); '
                           'running free')
                self._try('trigger_mode=free', cam.clear_triggers)
                s.trigger = 'free'
            else:
                self._try(f'trigger {source}', cam.set_trigger, source)

    def _configure_rate(self, s):
        cam = self.cam
        if s.fps and s.trigger == 'free' and cam.is_frame_rate_available():
            if self._try(f'fps={s.fps:g}', cam.set_frame_rate, float(s.fps)):
                got = cam.get_frame_rate()
                if not close_enough(s.fps, got, rel=1e-2):
                    b = cam.get_frame_rate_bounds()
                    self._note(f'camera refused fps={s.fps:g} (runs {got:g}; {b.min:g}..{b.max:g})')

    def _configure_auto_exposure(self, s):
        cam = self.cam
        if s.auto_exposure is not None and cam.is_exposure_auto_available():
            mode = self.arv.Auto.OFF if s.auto_exposure == 1 else self.arv.Auto.CONTINUOUS
            self._try(f'auto_exposure={s.auto_exposure}', cam.set_exposure_time_auto, mode)

    def _configure_transport(self, s):
        """The GigE packet size asked for, else the automatic one."""
        cam = self.cam
        if cam.is_gv_device():
            if s.packet_size:
                self._try(f'packet_size={s.packet_size}', cam.gv_set_packet_size, int(s.packet_size))
                got = cam.gv_get_packet_size()
                if got != s.packet_size:
                    self._note(f'camera refused packet_size={s.packet_size} (runs {got})')
            else:
                self._try('automatic packet size', cam.gv_auto_packet_size)

    def _read_back(self, s):
        """What the camera runs: format, read-back values, size, its description."""
        cam = self.cam
        self.pixel_format = cam.get_pixel_format_as_string()
        if cam.is_exposure_time_available():
            self.values['exposure_us'] = cam.get_exposure_time()
        if cam.is_gain_available():
            self.values['gain_db'] = cam.get_gain()
        if cam.is_frame_rate_available():
            self.values['camera_fps'] = cam.get_frame_rate()
        x, y, w, h = cam.get_region()
        self.size = (w, h)
        self.describe = (f'{self.name}: {w}x{h}+{x}+{y} {self.pixel_format}, trigger {s.trigger}'
                         + (f' ({s.trigger_source})' if s.trigger == 'hardware' else '')
                         + (f', {cam.get_frame_rate():.3g} fps' if cam.is_frame_rate_available() else '')
                         + (f', exposure {cam.get_exposure_time():g} us'
                            if cam.is_exposure_time_available() else '')
                         + (f', gain {cam.get_gain():g} dB' if cam.is_gain_available() else '')
                         + (f', packet size {cam.gv_get_packet_size()} B' if cam.is_gv_device() else ''))

    def _features(self, features):
        device = self.cam.get_device()
        for name, value in features:
            node = device.get_feature(name)
            if node is None or not hasattr(node, 'set_value_from_string'):
                self._note(f'camera refused feature {name}={value}: no such feature with a value')
                continue
            if self._try(f'feature {name}={value}', node.set_value_from_string, value):
                got = node.get_value_as_string()
                if got != value:
                    self._note(f'camera changed feature {name}={value} (reads back {got})')

    def _write_control(self, name, value, auto_off):
        """ExposureTime or Gain (GenICamSource.set_exposure / set_gain); what the camera reads back."""
        cam = self.cam
        has_auto, set_auto, set_value, get_value, _ = _CONTROL_CALLS[name]
        if getattr(cam, has_auto)() and auto_off:
            self._try(f'{name} auto off', getattr(cam, set_auto), self.arv.Auto.OFF)
        self._try(f'{name}={value:g}', getattr(cam, set_value), float(value))
        return getattr(cam, get_value)()

    def _read_back_text(self, name, got):
        b = getattr(self.cam, _CONTROL_CALLS[name][4])()
        return f'{got:g}; {b.min:g}..{b.max:g}'

    # --- streaming ---------------------------------------------------------------------------------
    def _start(self):
        cam, arv = self.cam, self.arv
        device = cam.get_device()
        if cam.is_gv_device():
            self._lost_handler = (device, device.connect('control-lost', self._on_lost))
        self.stream = cam.create_stream(None, None)
        payload = cam.get_payload()
        for _ in range(max(2, self.settings.buffers)):
            self.stream.push_buffer(arv.Buffer.new_allocate(payload))
        cam.set_acquisition_mode(arv.AcquisitionMode.CONTINUOUS)
        cam.start_acquisition()
        self._acquiring = True
        self._pacer = TriggerPacer(self.settings.fps)

    def _on_lost(self, *_):
        self.lost = True

    def _trigger(self):
        self._pacer.wait()
        with self._lock:
            self.cam.software_trigger()

    def read(self, timeout=None):
        timeout = self.timeout if timeout is None else timeout
        if self.lost or self.stream is None:
            return None
        try:
            if self.settings.trigger == 'software':
                self._trigger()
            buf = self.stream.timeout_pop_buffer(int(timeout * 1e6))
        except _glib_error():
            self.lost = True
            return None
        host = self.clock_ns()
        if buf is None:
            self.timeouts += 1
            return NO_FRAME if self.settings.trigger == 'hardware' and not self.lost else None
        while True:                        # fallen behind: keep the newest frame, count the older
            newer = self.stream.try_pop_buffer()
            if newer is None:
                break
            if buf.get_status() == self.arv.BufferStatus.SUCCESS:
                self._last_id = buf.get_frame_id()      # a skipped frame is not a frame lost on the way
            self.stream.push_buffer(buf)
            self.skipped += 1
            buf = newer
            host = self.clock_ns()
        try:
            if buf.get_status() != self.arv.BufferStatus.SUCCESS:
                self.incomplete += 1
                return NO_FRAME
            w, h = buf.get_image_width(), buf.get_image_height()
            data = buf.get_data()                    # a copy: the buffer goes back to the stream below
            camera_ns, frame_id = buf.get_timestamp(), buf.get_frame_id()
        finally:
            self.stream.push_buffer(buf)
        image = to_bgr(raw_array(data, w, h, self.pixel_format), self.pixel_format)
        self._count_frame(frame_id)
        return Grab(image, int(camera_ns), host, int(frame_id))

    def counters(self):
        """This source's and the stream's own counters (Aravis stream infos, e.g. n_missing_packets)."""
        out = self._source_counters()
        stream = getattr(self, 'stream', None)
        if stream is not None:
            from gi.repository import GObject
            for i in range(stream.get_n_infos()):
                if stream.get_info_type(i) == GObject.TYPE_UINT64:
                    out[f'stream.{stream.get_info_name(i)}'] = int(stream.get_info_uint64(i))
        return out

    def close(self):
        cam = getattr(self, 'cam', None)
        if cam is not None and not self.lost and getattr(self, '_acquiring', False):
            try:
                cam.stop_acquisition()
            except _glib_error():
                pass
        handler = getattr(self, '_lost_handler', None)
        if handler is not None:
            handler[0].disconnect(handler[1])
            self._lost_handler = None
        self.stream = None
        self.cam = None
