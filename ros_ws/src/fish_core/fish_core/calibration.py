"""The rig's one calibration file: camera -> viewport (a, b, c, d) and viewport -> display (e, f, g, h).

Paper section 2.3:  x_viewport = a x_camera + b,  y_viewport = c y_camera + d
                    x_display  = e x_viewport + f, y_display  = g y_viewport + h
The tracker reads the first pair, the display the second; tools/calibrate writes both. The file is
YAML, written atomically so a crash mid-write never leaves a half calibration behind.
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, TypeVar

import numpy as np
import yaml

from .atomic import atomic_write


class CalibrationError(ValueError):
    """A calibration file that is missing, unreadable or inconsistent (message names the file)."""


#: what every calibration file names (tools/calibrate writes them all; notes are optional)
REQUIRED_KEYS = tuple('abcdefgh') + ('camera_size', 'display_size')

#: largest camera or display side in pixels a calibration may name (a frame of that size is allocated)
MAX_SIDE = 16384


def _size(name: str, size: Any) -> tuple[int, int]:
    """(width, height): two integers in [1, MAX_SIDE] (bool, float, strings refused)."""
    ok = isinstance(size, (list, tuple)) and len(size) == 2 and all(
        isinstance(s, numbers.Integral) and not isinstance(s, bool) and 0 < int(s) <= MAX_SIDE for s in size)
    if not ok:
        raise CalibrationError(f'{name} must be two integers (width, height) in [1, {MAX_SIDE}] pixels, '
                               f'got {size!r}')
    return int(size[0]), int(size[1])


#: a coordinate the maps take: a float, or a numpy array of them (mapped element-wise)
_Coord = TypeVar('_Coord', float, np.ndarray)


@dataclass(frozen=True)
class Calibration:
    # camera pixel -> viewport [0, 1]
    a: float = 1.0 / 1280
    b: float = 0.0
    c: float = 1.0 / 1080
    d: float = 0.0
    # viewport [0, 1] -> display pixel
    e: float = 1366.0
    f: float = 0.0
    g: float = 768.0
    h: float = 0.0
    camera_size: tuple = (1280, 1080)     # (width, height) in pixels the a..d were measured at
    display_size: tuple = (1366, 768)     # (width, height) of the display in pixels
    notes: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in 'abcdefgh':
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
                raise CalibrationError(f'calibration constant {name} must be a finite number, got {value!r}')
            object.__setattr__(self, name, float(value))
        for name in 'aceg':
            if getattr(self, name) == 0:
                raise CalibrationError(f'calibration constant {name} must be non-zero '
                                       '(the map would collapse)')
        for name in ('camera_size', 'display_size'):
            object.__setattr__(self, name, _size(name, getattr(self, name)))
        if self.notes is None:
            object.__setattr__(self, 'notes', {})
        if not isinstance(self.notes, dict):
            raise CalibrationError(f'calibration notes must be a mapping, got {self.notes!r}')

    # --- maps -------------------------------------------------------------------------------
    def camera_to_viewport(self, u: _Coord, v: _Coord) -> tuple[_Coord, _Coord]:
        return self.a * u + self.b, self.c * v + self.d

    def viewport_to_camera(self, x: _Coord, y: _Coord) -> tuple[_Coord, _Coord]:
        return (x - self.b) / self.a, (y - self.d) / self.c

    def viewport_to_display(self, x: _Coord, y: _Coord) -> tuple[_Coord, _Coord]:
        return self.e * x + self.f, self.g * y + self.h

    def display_to_viewport(self, px: _Coord, py: _Coord) -> tuple[_Coord, _Coord]:
        return (px - self.f) / self.e, (py - self.h) / self.g

    # --- constructors from the paper's calibration procedure --------------------------------
    @staticmethod
    def camera_from_boundaries(left: float, right: float, top: float, bottom: float) -> dict[str, float]:
        """a..d from the viewport's four boundaries picked in a camera image (pixels)."""
        if right == left or bottom == top:
            raise CalibrationError('viewport boundaries must enclose an area (left != right, top != bottom)')
        a = 1.0 / (right - left)
        c = 1.0 / (bottom - top)
        return dict(a=a, b=-a * left, c=c, d=-c * top)

    @staticmethod
    def display_from_points(display_pts: Sequence[Sequence[float]],
                            viewport_pts: Sequence[Sequence[float]]) -> dict[str, float]:
        """e..h from two points shown at known display pixels and their measured viewport positions."""
        (px0, py0), (px1, py1) = display_pts
        (x0, y0), (x1, y1) = viewport_pts
        if x1 == x0 or y1 == y0:
            raise CalibrationError('the two calibration points must differ in both x and y')
        e = (px1 - px0) / (x1 - x0)
        g = (py1 - py0) / (y1 - y0)
        return dict(e=e, f=px0 - e * x0, g=g, h=py0 - g * y0)

    @classmethod
    def for_sizes(cls, camera_size: Sequence[int] = (1280, 1080),
                  display_size: Sequence[int] = (1366, 768)) -> Calibration:
        """Camera and display both exactly covering the viewport (the simulated rig)."""
        cw, ch = camera_size
        dw, dh = display_size
        return cls(a=1.0 / cw, b=0.0, c=1.0 / ch, d=0.0, e=float(dw), f=0.0, g=float(dh), h=0.0,
                   camera_size=(int(cw), int(ch)), display_size=(int(dw), int(dh)))

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out['camera_size'] = list(self.camera_size)
        out['display_size'] = list(self.display_size)
        return out


def load_calibration(path: str | os.PathLike[str]) -> Calibration:
    """Read a calibration file; a clear CalibrationError naming the file on any problem (unreadable,
    not YAML, unknown or missing keys, values Calibration refuses)."""
    try:
        with open(path, encoding='utf-8') as fh:
            data = yaml.safe_load(fh)
    except OSError as err:
        raise CalibrationError(f'cannot read calibration file {path}: {err.strerror or err}') from None
    except (yaml.YAMLError, UnicodeDecodeError, RecursionError) as err:
        raise CalibrationError(f'calibration file {path} is not valid YAML: {err}') from None
    if not isinstance(data, dict):
        raise CalibrationError(f'calibration file {path} must hold a mapping of constants a..h')
    unknown = set(map(str, data)) - set(Calibration.__dataclass_fields__)
    if unknown or not all(isinstance(k, str) for k in data):
        raise CalibrationError(f'calibration file {path} has unknown keys: {", ".join(sorted(unknown))}')
    try:
        calibration = Calibration(**data)
    except CalibrationError as err:
        raise CalibrationError(f'calibration file {path}: {err}') from None
    except TypeError as err:
        raise CalibrationError(f'calibration file {path}: {err}') from None
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:     # defaults would stand in silently for the lost half of a truncated file
        raise CalibrationError(f'calibration file {path} lacks {", ".join(missing)} (truncated? '
                               'tools/calibrate writes every constant)')
    return calibration


def save_calibration(path: str | os.PathLike[str], calibration: Calibration) -> None:
    """Write atomically: temp file in the same folder, fsync, rename over the old file."""
    def write(fh):
        fh.write('# fishrig calibration (paper section 2.3); written by tools/calibrate\n')
        yaml.safe_dump(calibration.to_dict(), fh, sort_keys=False)
    atomic_write(path, write, binary=False)
