"""Calibration maths of the console (no rclpy): clicked boundaries and points, and the automatic
ArUco calibration.

Paper section 2.3: x_viewport = a u + b, y_viewport = c v + d (camera pixels at camera_size) and
x_display = e x_viewport + f, y_display = g y_viewport + h. The camera -> display map is their
composition, x_display = (e a) u + (e b + f): markers shown at known display pixels and found in a
camera frame measure it directly (every marker gives 4 corners, each one equation per axis; least
squares over all of them). What a "viewport" is must still be said, as in tools/calibrate:

- ``viewport = display`` (default): the viewport is the display's picture (e = W, f = 0, g = H, h = 0),
  so a..d follow from the fit. This is the simulated rig's calibration and the right one when the
  display fills the tank's back wall.
- ``keep camera map``: a..d stay as they are (e.g. the viewport boundaries clicked on a camera frame,
  or the current file) and e..h follow from the fit.

The paper's model is axis-aligned (no rotation, no shear); a full affine fit is made too and its
cross terms reported, so a camera that is turned or a display seen at an angle shows up as a large
``rotation_deg``/residual instead of a silently wrong map.
"""

from __future__ import annotations

import math

import numpy as np

from fish_core.calibration import Calibration, CalibrationError

MODES = ('viewport_is_display', 'keep_camera_map')


def manual(camera_size, display_size, bounds, display_points=None, camera_points=None, base=None):
    """tools/calibrate's procedure from clicks: bounds = (left, right, top, bottom) camera pixels;
    display_points/camera_points: two shown display pixels and where the camera sees them. Without
    the points e..h are kept from ``base`` or the display covers the viewport exactly."""
    left, right, top, bottom = (float(b) for b in bounds)
    cw, ch = camera_size
    for name, b, lim in (('left', left, cw), ('right', right, cw), ('top', top, ch), ('bottom', bottom, ch)):
        if not (math.isfinite(b) and -lim <= b <= 2 * lim):
            raise CalibrationError(f'{name} boundary {b:g} is far outside the {cw}x{ch} frame')
    constants = Calibration.camera_from_boundaries(left, right, top, bottom)
    cam = Calibration(**constants, camera_size=tuple(camera_size), display_size=tuple(display_size))
    notes = {'tool': 'fish_console (clicked)', 'boundaries': [left, right, top, bottom]}
    if display_points or camera_points:
        if not (display_points and camera_points and len(display_points) == 2 and len(camera_points) == 2):
            raise CalibrationError('display points and camera points go together (two each)')
        vp = [cam.camera_to_viewport(float(u), float(v)) for u, v in camera_points]
        constants.update(Calibration.display_from_points([tuple(map(float, p)) for p in display_points], vp))
        notes['camera_points'] = [list(map(float, p)) for p in camera_points]
        notes['display_points'] = [list(map(float, p)) for p in display_points]
    elif base is not None:
        constants.update({k: getattr(base, k) for k in 'efgh'})
    else:
        constants.update(e=float(display_size[0]), f=0.0, g=float(display_size[1]), h=0.0)
    return Calibration(
        **{k: float(v) for k, v in constants.items()},
        camera_size=tuple(map(int, camera_size)),
        display_size=tuple(map(int, display_size)),
        notes=notes,
    )


# --- ArUco --------------------------------------------------------------------------------------
def fit_maps(
    detected: dict[int, np.ndarray],
    layout: list[dict],
    camera_size,
    display_size,
    mode: str = 'viewport_is_display',
    base: Calibration | None = None,
):
    """(Calibration, report) from markers found in a camera frame of ``camera_size`` and the layout
    they were shown at (display pixels). Raises CalibrationError when too little was found."""
    if mode not in MODES:
        raise CalibrationError(f'calibration mode must be one of {", ".join(MODES)}, got {mode!r}')
    shown = {int(m['id']): np.asarray(m['corners'], float) for m in layout}
    ids, cam, disp = _matched_corners(detected, shown)
    (A, B, C, D), err, rotation = _fit_camera_to_display(cam, disp)
    cw, ch = (int(s) for s in camera_size)
    dw, dh = (int(s) for s in display_size)
    constants = _split_maps(mode, (A, B, C, D), (cw, ch), (dw, dh), base)
    notes = {
        'tool': 'fish_console (ArUco)',
        'mode': mode,
        'markers': ids,
        'rms_px': float(np.sqrt(np.mean(err**2))),
        'max_px': float(err.max()),
    }
    cal = Calibration(
        **{k: float(v) for k, v in zip('abcdefgh', constants)},
        camera_size=(cw, ch),
        display_size=(dw, dh),
        notes=notes,
    )
    report = {
        'markers_found': len(ids),
        'markers_shown': len(shown),
        'points': int(len(cam)),
        'rms_px': notes['rms_px'],
        'max_px': notes['max_px'],
        'rotation_deg': float(rotation),
        'camera_to_display': {'A': float(A), 'B': float(B), 'C': float(C), 'D': float(D)},
        'ids': ids,
    }
    report['warnings'] = _fit_warnings(rotation, report['rms_px'], len(shown) - len(ids))
    return cal, report


def _matched_corners(detected, shown):
    """(ids, camera corners, display corners) of the markers both shown and found (at least 2,
    spanning the frame in x and y)."""
    ids = sorted(set(shown) & set(detected))
    if len(ids) < 2:
        raise CalibrationError(
            f'found {len(ids)} of the {len(shown)} markers shown (need at least 2): is the '
            "pattern on the display and the display in the camera's view?"
        )
    cam = np.concatenate([detected[i] for i in ids])
    disp = np.concatenate([shown[i] for i in ids])
    if np.ptp(cam[:, 0]) < 10 or np.ptp(cam[:, 1]) < 10:
        raise CalibrationError('the markers found do not span the frame in both x and y')
    return ids, cam, disp


def _fit_camera_to_display(cam, disp):
    """((A, B, C, D) of the axis-aligned least-squares map X = A u + B, Y = C v + D, each corner's
    error in display pixels, the camera's rotation against the display in degrees from a full affine fit)."""
    u, v = cam[:, 0], cam[:, 1]
    ones = np.ones_like(u)
    (A, B), *_ = np.linalg.lstsq(np.column_stack([u, ones]), disp[:, 0], rcond=None)
    (C, D), *_ = np.linalg.lstsq(np.column_stack([v, ones]), disp[:, 1], rcond=None)
    pred = np.column_stack([A * u + B, C * v + D])
    err = np.hypot(*(pred - disp).T)
    full, *_ = np.linalg.lstsq(np.column_stack([u, v, ones]), disp, rcond=None)  # 3x2 affine
    # the display's x axis as the camera sees it (camera pixels): 0 deg unless the camera is turned
    # against the display (a mirrored axis is no rotation)
    lin = full[:2, :].T  # [[dX/du, dX/dv], [dY/du, dY/dv]]
    try:
        xdir = np.linalg.solve(lin, [1.0, 0.0])
        rotation = (math.degrees(math.atan2(xdir[1], xdir[0])) + 90.0) % 180.0 - 90.0
    except np.linalg.LinAlgError:
        rotation = 90.0
    return (A, B, C, D), err, rotation


def _split_maps(mode, camera_to_display, camera_size, display_size, base):
    """(a, b, c, d, e, f, g, h): the camera -> display map split into camera -> viewport and
    viewport -> display as ``mode`` says (see the module docstring)."""
    A, B, C, D = camera_to_display
    if mode == 'viewport_is_display':
        e, f, g, h = float(display_size[0]), 0.0, float(display_size[1]), 0.0
        a, b, c, d = A / e, B / e, C / g, D / g
    else:
        if base is None:
            raise CalibrationError('keep_camera_map needs the current camera -> viewport map (a..d)')
        k = camera_size[0] / base.camera_size[0], camera_size[1] / base.camera_size[1]
        a, b, c, d = base.a / k[0], base.b, base.c / k[1], base.d  # a..d at this frame's size
        e, g = A / a, C / c
        f, h = B - e * b, D - g * d
    return a, b, c, d, e, f, g, h


def _fit_warnings(rotation, rms_px, missing):
    warnings = []
    if abs(rotation) > 1.0:
        warnings.append(
            f"the camera is turned {rotation:.1f} deg against the display: the paper's maps have "
            'no rotation; align the camera'
        )
    if rms_px > 3.0:
        warnings.append(f'residual {rms_px:.1f} display px rms: perspective or lens distortion?')
    if missing:
        warnings.append(f'{missing} marker(s) not found (hidden by fish or out of view)')
    return warnings


def compare(new: Calibration, old: Calibration | None) -> dict:
    """Per-constant old/new values and the largest map change in pixels (for the confirm dialog)."""
    rows = {k: {'new': getattr(new, k), 'old': None if old is None else getattr(old, k)} for k in 'abcdefgh'}
    out = {'constants': rows, 'camera_size': list(new.camera_size), 'display_size': list(new.display_size)}
    if old is not None:
        # where the corners of the new camera frame land in viewport units, old vs new map
        cw, ch = new.camera_size
        k = old.camera_size[0] / cw, old.camera_size[1] / ch
        shifts = []
        for u, v in ((0, 0), (cw, 0), (0, ch), (cw, ch)):
            xo, yo = old.camera_to_viewport(u * k[0], v * k[1])
            xn, yn = new.camera_to_viewport(u, v)
            shifts.append(max(abs(xo - xn), abs(yo - yn)))
        out['max_viewport_shift'] = float(max(shifts))
    return out
