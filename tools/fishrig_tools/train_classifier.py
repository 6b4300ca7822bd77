r"""tools/train_classifier: the tracker's real-vs-virtual pixel classifier (paper 5.1 step 2). Builds a
pixel training set, trains an RBF SVM on scaled RGB (scikit-learn), reports accuracy on held-out
pixels, and writes the model (.npz: support vectors, dual coefficients, intercept, gamma, scaler) and
the exact 2^24-colour lookup table (.npz) the tracker loads.

  # from frames and label masks (mask PNG: real-fish pixels one colour, virtual-fish pixels another)
  tools/train_classifier --frames f1.png f2.png --masks m1.png m2.png --out-dir config/rig
  # from a few clicks given on the command line (x,y in frame pixels, a disc of --radius around each)
  tools/train_classifier --frames f1.png --real 412,300 420,310 --virtual 800,420 --radius 3 \
      --out-dir config/rig
  # clicking in an OpenCV window (left = real fish, right = virtual fish, n = next frame, q = done)
  tools/train_classifier --frames f1.png f2.png --interactive --out-dir config/rig
  # the simulated rig (fish_vision.camera_view + fish_vision.renderer; masks are known)
  tools/train_classifier --render-sim config/calibration.yaml --background config/sim/background.png \
      --out-dir config/sim

With --background (and --threshold), only labelled pixels that pass background subtraction are used
(the SVM only ever sees foreground pixels). Writes OUT_DIR/classifier_model.npz and
OUT_DIR/classifier_lut.npz.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from .vision_common import ToolError, have_gui, parse_colour, parse_xy, read_image, run_main, sim_rig


def build_parser():
    p = argparse.ArgumentParser(prog='tools/train_classifier', description=__doc__.split('\n\n')[0],
                                epilog=__doc__.split('\n\n', 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--frames', nargs='+', default=[], help='camera frames (images)')
    p.add_argument('--masks', nargs='+', default=[], help='label masks, one per frame')
    p.add_argument('--real-color', default='255,0,0',
                   help='mask colour of real-fish pixels R,G,B (default red)')
    p.add_argument('--virtual-color', default='0,0,255',
                   help='mask colour of virtual-fish pixels R,G,B (default blue)')
    p.add_argument('--real', nargs='+', default=[], metavar='X,Y',
                   help='real-fish points in the (first) frame')
    p.add_argument('--virtual', nargs='+', default=[], metavar='X,Y',
                   help='virtual-fish points in the (first) frame')
    p.add_argument('--radius', type=int, default=3,
                   help='disc radius around each point in pixels (default 3)')
    p.add_argument('--interactive', action='store_true', help='click points in an OpenCV window')
    p.add_argument('--render-sim', metavar='CALIBRATION', help='render labelled frames of the simulated rig')
    p.add_argument('--sim-frames', type=int, default=8, help='--render-sim: frames to render (default 8)')
    p.add_argument('--background', help='background image: keep only foreground labelled pixels')
    p.add_argument('--threshold', type=float, default=40.0, help='background subtraction theta (default 40)')
    p.add_argument('--C', type=float, default=1.0, help='SVM C (default 1)')
    p.add_argument('--gamma', default='scale', help="RBF gamma on standardised RGB (default 'scale')")
    p.add_argument('--max-per-class', type=int, default=1000,
                   help='training pixels per class (default 1000; the LUT compile time grows with the '
                        'support vectors)')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--out-dir', required=True, help='folder for classifier_model.npz and classifier_lut.npz')
    return p


def disc_pixels(frame, points, radius):
    import cv2
    mask = np.zeros(frame.shape[:2], np.uint8)
    for x, y in points:
        if not (0 <= x < frame.shape[1] and 0 <= y < frame.shape[0]):
            raise ToolError(f'point {x:g},{y:g} lies outside the {frame.shape[1]}x{frame.shape[0]} frame')
        cv2.circle(mask, (int(round(x)), int(round(y))), max(0, radius), 255, -1)
    return mask > 0


def click_points(frames):
    import cv2
    if not have_gui():
        raise ToolError('--interactive needs a display and a GUI OpenCV build (opencv-python-headless has '
                        'none): give --real/--virtual coordinates or --masks instead')
    picks = []
    for k, frame in enumerate(frames):
        real, virt = [], []

        def on_mouse(event, x, y, flags, param):
            if event == cv2.EVENT_LBUTTONDOWN:
                real.append((x, y))
            elif event == cv2.EVENT_RBUTTONDOWN:
                virt.append((x, y))

        name = (f'frame {k + 1}/{len(frames)}: left click = real fish, right click = virtual fish, '
                'n/q = next/done')
        cv2.namedWindow(name)
        cv2.setMouseCallback(name, on_mouse)
        done = False
        while True:
            show = frame.copy()
            for p in real:
                cv2.circle(show, p, 4, (0, 0, 255), 1)
            for p in virt:
                cv2.circle(show, p, 4, (255, 0, 0), 1)
            cv2.imshow(name, show)
            key = cv2.waitKey(30) & 0xFF
            if key in (ord('n'), 13):
                break
            if key in (ord('q'), 27):
                done = True
                break
        cv2.destroyWindow(name)
        picks.append((real, virt))
        if done:
            break
    return picks


def sim_training_set(args):
    """Rendered frames of the simulated rig with exact labels (real = drawn fish mask)."""
    import cv2

    from fish_vision.renderer import DEFAULT_OFFSETS, load_sprite
    from fish_vision.sprite import default_sprite_path

    cal, view, renderer = sim_rig(args.render_sim, display_params=dict(
        stimulus='fish', sprite=load_sprite(default_sprite_path())))
    offsets = np.array(DEFAULT_OFFSETS, float).reshape(-1, 2)
    rng = np.random.default_rng(args.seed)
    frames, labels = [], []
    for k in range(args.sim_frames):
        school = rng.uniform(0.1, 0.9, 2)
        virtual = np.clip(school + rng.uniform(-0.15, 0.15, 2), 0.1, 0.9)
        disp = renderer.render(virtual + offsets, 1 if k % 2 else -1).copy()
        view.step_fish(1.0)
        img, _ = view.render(disp, tuple(school))
        real = view.fish_mask(tuple(school)) > 0
        near = cv2.dilate(real.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        frames.append(img)
        labels.append((real, ~near))          # everything else not near a real fish is "virtual"
    return frames, labels


def labelled_frames(args):
    """(frames, [(real mask, virtual mask)] per frame) from --render-sim, --masks, --interactive or
    --real/--virtual points."""
    if args.render_sim:
        return sim_training_set(args)
    if not args.frames:
        raise ToolError('give --frames (with --masks, --real/--virtual or --interactive) or --render-sim')
    frames = [read_image(f, 'frame') for f in args.frames]
    labels = []
    if args.masks:
        if len(args.masks) != len(frames):
            raise ToolError(f'{len(args.masks)} masks for {len(frames)} frames: give one mask per frame')
        rc = np.array(parse_colour(args.real_color, '--real-color')[::-1])
        vc = np.array(parse_colour(args.virtual_color, '--virtual-color')[::-1])
        for f, m in zip(frames, args.masks):
            mask = read_image(m, 'mask')
            if mask.shape != f.shape:
                raise ToolError(f'mask {m} is {mask.shape[1]}x{mask.shape[0]}, '
                                f'its frame {f.shape[1]}x{f.shape[0]}')
            labels.append(((mask == rc).all(axis=2), (mask == vc).all(axis=2)))
    elif args.interactive:
        picks = click_points(frames)
        frames = frames[:len(picks)]
        labels = [(disc_pixels(f, r, args.radius), disc_pixels(f, v, args.radius))
                  for f, (r, v) in zip(frames, picks)]
    elif args.real or args.virtual:
        real = [parse_xy(p, '--real point') for p in args.real]
        virt = [parse_xy(p, '--virtual point') for p in args.virtual]
        labels = [(disc_pixels(frames[0], real, args.radius), disc_pixels(frames[0], virt, args.radius))]
        frames = frames[:1]
    else:
        raise ToolError('no labels: give --masks, --real/--virtual points, or --interactive')
    return frames, labels


def training_pixels(args, frames, labels):
    """(real BGR pixels, virtual BGR pixels); with --background only those passing step 1."""
    from fish_vision.background import load_background
    from fish_vision.pipeline import FrameError, Tracker

    if args.background:
        try:
            bg = load_background(args.background)
            tracker = Tracker(bg, threshold=args.threshold, opening_iterations=0)
        except (FrameError, ValueError) as err:
            raise ToolError(str(err)) from None
    real_px, virt_px = [], []
    for f, (r, v) in zip(frames, labels):
        if args.background:
            if f.shape != bg.shape:
                raise ToolError(f'frame is {f.shape[1]}x{f.shape[0]}, background {bg.shape[1]}x{bg.shape[0]}')
            pts, _ = tracker.foreground_points(f)
            fg = np.zeros(f.shape[:2], bool)
            fg[pts[:, 1], pts[:, 0]] = True
            r, v = r & fg, v & fg
        real_px.append(f[r])
        virt_px.append(f[v & ~r])
    return np.concatenate(real_px), np.concatenate(virt_px)


def body(args):
    from fish_vision.classifier import ColourLut, train_svm

    gamma = args.gamma if args.gamma in ('scale', 'auto') else _positive(args.gamma, '--gamma')
    frames, labels = labelled_frames(args)
    real_px, virt_px = training_pixels(args, frames, labels)
    print(f'training set: {len(real_px)} real-fish pixels, {len(virt_px)} virtual-fish pixels '
          f'from {len(frames)} frames')
    t0 = time.perf_counter()
    try:
        model, report = train_svm(real_px, virt_px, C=args.C, gamma=gamma, max_per_class=args.max_per_class,
                                  seed=args.seed)
    except ValueError as err:
        raise ToolError(str(err)) from None
    t1 = time.perf_counter()
    table, stats = model.compile_lut()
    t2 = time.perf_counter()
    lut = ColourLut(table, model_digest=model.digest())
    os.makedirs(args.out_dir, exist_ok=True)
    model_path = os.path.join(args.out_dir, 'classifier_model.npz')
    lut_path = os.path.join(args.out_dir, 'classifier_lut.npz')
    model.save(model_path)
    lut.save(lut_path)
    print(f'SVM: RBF C={args.C:g} gamma={model.gamma:.4g}, {report["support_vectors"]} support vectors, '
          f'trained on {report["train_real"]}+{report["train_virtual"]} pixels in {t1 - t0:.1f} s')
    print(f'held-out accuracy: {100 * report["accuracy"]:.2f} % ({report["test_real"]} real: '
          f'{100 * report["accuracy_real"]:.2f} %, {report["test_virtual"]} virtual: '
          f'{100 * report["accuracy_virtual"]:.2f} %)')
    print(f'LUT: exact over 2^24 colours, {stats["colours_evaluated"] + stats["centres_evaluated"]} SVM '
          f'evaluations in {t2 - t1:.1f} s; {100 * stats["real_fraction"]:.1f} % of colours are "real"')
    print(f'wrote {model_path} and {lut_path}')
    return 0


def _positive(text, what):
    try:
        v = float(text)
    except ValueError:
        v = -1
    if not v > 0:
        raise ToolError(f'{what} must be a positive number, scale or auto (got {text!r})')
    return v


def main(argv=None):
    return run_main(body, argv, build_parser())


if __name__ == '__main__':
    raise SystemExit(main())
