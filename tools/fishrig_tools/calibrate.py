r"""tools/calibrate: the rig's one calibration file (paper section 2.3), read by the tracker and the display.

camera -> viewport (a, b, c, d) from the viewport's four boundaries in a camera frame:
  tools/calibrate --frame frame.png --left 40 --right 1240 --top 100 --bottom 980 \
      --out config/calibration.yaml
display <-> viewport (e, f, g, h) from two points shown at known display pixels and found in the camera image:
  tools/calibrate --frame frame.png --left 40 --right 1240 --top 100 --bottom 980 \
      --display-points 200,150 1100,600 --camera-points 300,250 1000,800 --out config/calibration.yaml
only one half: --keep FILE takes the other constants (and sizes) from an existing calibration.
interactively: --interactive opens an OpenCV window on --frame: click left, right, top, bottom boundary,
then the two shown points (needs a display and a GUI OpenCV build; otherwise give coordinates).

Without --frame give --camera-size W H. --display-size defaults to 1366 768 (the paper's display).
The file is written atomically (temp file, fsync, rename); a summary shows every constant and where
the frame's corners and the two points land.
"""

from __future__ import annotations

import argparse

from .vision_common import ToolError, have_gui, parse_xy, read_image, run_main


def build_parser():
    p = argparse.ArgumentParser(prog='tools/calibrate', description=__doc__.split('\n\n')[0],
                                epilog=__doc__.split('\n\n', 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--frame', help='a saved camera frame (gives the camera size; needed for --interactive)')
    p.add_argument('--camera-size', type=int, nargs=2, metavar=('W', 'H'), help='camera frame size in pixels')
    p.add_argument('--display-size', type=int, nargs=2, metavar=('W', 'H'),
                   help='display size (default 1366 768)')
    for side in ('left', 'right', 'top', 'bottom'):
        p.add_argument(f'--{side}', type=float, help=f'{side} viewport boundary in camera pixels')
    p.add_argument('--display-points', nargs=2, metavar='PX,PY',
                   help='two points shown on the display (display pixels)')
    p.add_argument('--camera-points', nargs=2, metavar='U,V',
                   help='where those two points appear in the camera frame')
    p.add_argument('--interactive', action='store_true',
                   help='click boundaries and points in an OpenCV window')
    p.add_argument('--keep', help='existing calibration to take the constants not given here from')
    p.add_argument('--out', required=True, help='calibration YAML to write (e.g. config/calibration.yaml)')
    return p


def click(frame, prompts):
    import cv2
    if not have_gui():
        raise ToolError('--interactive needs a display and a GUI OpenCV build '
                        '(opencv-python-headless has none): '
                        'give --left/--right/--top/--bottom and --camera-points instead')
    points = []
    name = 'tools/calibrate (Esc = abort)'
    cv2.namedWindow(name)
    cv2.setMouseCallback(name, lambda ev, x, y, *_: (points.append((x, y))
                                                     if ev == cv2.EVENT_LBUTTONDOWN else None))
    while len(points) < len(prompts):
        show = frame.copy()
        cv2.putText(show, f'click: {prompts[len(points)]}', (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8,
                    (0, 0, 255), 2)
        for p in points:
            cv2.drawMarker(show, p, (0, 0, 255), cv2.MARKER_CROSS, 15, 1)
        cv2.imshow(name, show)
        if cv2.waitKey(30) & 0xFF == 27:
            cv2.destroyWindow(name)
            raise ToolError('aborted in the window')
    cv2.destroyWindow(name)
    return points


def _sizes(args, frame, base):
    """(camera_size, display_size): the frame's, the options' or the kept calibration's."""
    if frame is not None:
        camera_size = (frame.shape[1], frame.shape[0])
        if args.camera_size and tuple(args.camera_size) != camera_size:
            raise ToolError(f'--camera-size {args.camera_size} differs from the frame '
                            f'({camera_size[0]}x{camera_size[1]})')
    elif args.camera_size:
        camera_size = tuple(args.camera_size)
    elif base is not None:
        camera_size = tuple(base.camera_size)
    else:
        raise ToolError('give --frame or --camera-size (the size a..d are measured at)')
    display_size = tuple(args.display_size) if args.display_size else (
        tuple(base.display_size) if base is not None else (1366, 768))
    return camera_size, display_size


def _clicked(args, frame, bounds, cam_pts):
    """(bounds, camera points) from the window with --interactive, else as given."""
    if not args.interactive:
        return bounds, cam_pts
    if frame is None:
        raise ToolError('--interactive needs --frame')
    prompts = ['left boundary', 'right boundary', 'top boundary', 'bottom boundary']
    if args.display_points:
        prompts += ['shown point 1', 'shown point 2']
    pts = click(frame, prompts)
    bounds = [pts[0][0], pts[1][0], pts[2][1], pts[3][1]]
    return bounds, (pts[4:6] if args.display_points else cam_pts)


def _camera_constants(bounds, camera_size, base):
    """a..d from the four boundaries, or kept from ``base``."""
    from fish_core.calibration import Calibration, CalibrationError

    if any(b is not None for b in bounds):
        if any(b is None for b in bounds):
            raise ToolError('give all four of --left --right --top --bottom')
        for name, b, lim in zip(("left", "right", "top", "bottom"), bounds,
                                (camera_size[0], camera_size[0], camera_size[1], camera_size[1])):
            if not -lim <= b <= 2 * lim:
                raise ToolError(f'--{name} {b:g} is far outside the {camera_size[0]}x{camera_size[1]} frame')
        try:
            return Calibration.camera_from_boundaries(*bounds)
        except CalibrationError as err:
            raise ToolError(str(err)) from None
    if base is not None:
        return {k: getattr(base, k) for k in 'abcd'}
    raise ToolError('give the four viewport boundaries (--left --right --top --bottom), '
                    '--interactive or --keep')


def _display_constants(args, cam, cam_pts, base):
    """e..h from the two shown points and where the camera saw them, kept from ``base``, or the
    display covering the viewport exactly."""
    from fish_core.calibration import Calibration, CalibrationError

    if args.display_points or cam_pts:
        if not (args.display_points and cam_pts):
            raise ToolError('--display-points and --camera-points go together (two each)')
        disp_pts = [parse_xy(p, '--display-points') for p in args.display_points]
        vp = [cam.camera_to_viewport(u, v) for u, v in cam_pts]
        try:
            return Calibration.display_from_points(disp_pts, vp)
        except CalibrationError as err:
            raise ToolError(str(err)) from None
    if base is not None:
        return {k: getattr(base, k) for k in 'efgh'}
    dw, dh = cam.display_size
    print('note: no --display-points: display assumed to cover the viewport exactly (e=W, g=H, f=h=0)')
    return dict(e=float(dw), f=0.0, g=float(dh), h=0.0)


def _summary(args, cal, cam_pts):
    camera_size, display_size = cal.camera_size, cal.display_size
    print(f'camera -> viewport: a={cal.a:.6g} b={cal.b:.6g} c={cal.c:.6g} d={cal.d:.6g} '
          f'(camera {camera_size[0]}x{camera_size[1]})')
    print(f'viewport -> display: e={cal.e:.6g} f={cal.f:.6g} g={cal.g:.6g} h={cal.h:.6g} '
          f'(display {display_size[0]}x{display_size[1]})')
    x0, y0 = cal.camera_to_viewport(0, 0)
    x1, y1 = cal.camera_to_viewport(*camera_size)
    print(f'the camera frame spans viewport x {x0:.3f}..{x1:.3f}, y {y0:.3f}..{y1:.3f}')
    if cam_pts:
        for (u, v), p in zip(cam_pts, args.display_points):
            x, y = cal.camera_to_viewport(u, v)
            px, py = cal.viewport_to_display(x, y)
            print(f'  camera ({u:g}, {v:g}) -> viewport ({x:.4f}, {y:.4f}) '
                  f'-> display ({px:.1f}, {py:.1f}) [shown at {p}]')


def body(args):
    from fish_core.calibration import Calibration, CalibrationError, load_calibration, save_calibration

    base = None
    if args.keep:
        try:
            base = load_calibration(args.keep)
        except CalibrationError as err:
            raise ToolError(str(err)) from None
    frame = read_image(args.frame, '--frame') if args.frame else None
    camera_size, display_size = _sizes(args, frame, base)
    bounds = [getattr(args, s) for s in ('left', 'right', 'top', 'bottom')]
    cam_pts = [parse_xy(p, '--camera-points') for p in args.camera_points] if args.camera_points else None
    bounds, cam_pts = _clicked(args, frame, bounds, cam_pts)
    constants = dict(_camera_constants(bounds, camera_size, base))
    cam = Calibration(**constants, camera_size=camera_size, display_size=display_size)
    constants.update(_display_constants(args, cam, cam_pts, base))
    notes = {'tool': 'tools/calibrate',
             'boundaries': [float(b) for b in bounds] if bounds[0] is not None else None}
    if cam_pts:
        notes['camera_points'] = [list(map(float, p)) for p in cam_pts]
        notes['display_points'] = [list(parse_xy(p)) for p in args.display_points]
    try:
        cal = Calibration(**{k: float(v) for k, v in constants.items()}, camera_size=camera_size,
                          display_size=display_size, notes=notes)
        save_calibration(args.out, cal)
    except CalibrationError as err:
        raise ToolError(str(err)) from None
    _summary(args, cal, cam_pts)
    print(f'wrote {args.out}')
    return 0


def main(argv=None):
    return run_main(body, argv, build_parser())


if __name__ == '__main__':
    raise SystemExit(main())
