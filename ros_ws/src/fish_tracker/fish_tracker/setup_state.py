"""The tracker's set-up files read as a whole (no rclpy): background, colour LUT, calibration.

A file that does not exist yet is *missing*: with ``wait_for_files`` the node runs without tracking
and reads the files again when they appear; without it (and always for a file that exists but cannot
be read) the load fails with one line ``bad parameter NAME: ...``."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from fish_core.calibration import Calibration, CalibrationError, load_calibration
from fish_core.image import FrameError
from fish_core.paths import resolve_path
from fish_core.setup_files import missing_message
from fish_vision.background import load_background
from fish_vision.classifier import ColourLut, ModelError

FILE_PARAMS = ('background_file', 'lut_file', 'calibration_file')


class BadSetupFile(ValueError):
    """A set-up file that cannot be used; the message is the whole line (``bad parameter NAME: ...``)."""


@dataclass
class SetupFiles:
    background: object = None                 # bgr8 array, None while missing
    lut: ColourLut | None = None
    calibration: Calibration | None = None
    missing: dict[str, str] = field(default_factory=dict)    # parameter -> path, in FILE_PARAMS order

    def messages(self) -> list[str]:
        """One line per missing file: what, where, how to make it."""
        return [missing_message(param, path) for param, path in self.missing.items()]


def missing_files(values: dict, wait: bool) -> dict[str, str]:
    """{parameter: path} of the files named but not there yet ({} unless waiting for them is allowed);
    cheap (one stat per file): the node polls it."""
    if not wait:
        return {}
    return {p: values[p] for p in FILE_PARAMS
            if values.get(p) and not os.path.exists(resolve_path(values[p]))}


def signature(values: dict) -> tuple:
    """(path, mtime, size) of each file named: a failed read is retried only once this changes."""
    out = []
    for param in FILE_PARAMS:
        path = resolve_path(values.get(param) or '')
        try:
            st = os.stat(path)
            out.append((path, st.st_mtime_ns, st.st_size))
        except OSError:
            out.append((path, None, None))
    return tuple(out)


def read_setup_files(values: dict, wait: bool) -> SetupFiles:
    """Read the files the three parameters name. BadSetupFile on a file that cannot be used; a missing
    one is listed in ``missing`` when ``wait``, else refused like a bad one."""
    out = SetupFiles(missing=missing_files(values, wait))
    for param in FILE_PARAMS:
        if param in out.missing:
            continue
        path = resolve_path(values.get(param) or '')
        try:
            if param == 'background_file':
                if not path:
                    raise BadSetupFile('bad parameter background_file: required (a PNG written by '
                                       'tools/background)')
                out.background = load_background(path)
            elif param == 'lut_file' and path:
                out.lut = ColourLut.load(path)
            elif param == 'calibration_file' and path:
                out.calibration = load_calibration(path)
        except (FrameError, ModelError, CalibrationError) as err:
            raise BadSetupFile(f'bad parameter {param}: {err}') from None
    if out.calibration is None and out.background is not None and not values.get('calibration_file'):
        out.calibration = Calibration.for_sizes((out.background.shape[1], out.background.shape[0]))
    return out
