"""tools/background: the tracker's background image p~ = per-pixel median of N frames, taken while the
display shows its background only (no virtual fish) and, ideally, while the fish move about.

  tools/background --topic /camera/image_raw --frames 50 --every 5 --out config/rig/background.png
  tools/background --source tank.avi --frames 30 --every 10 --out background.png
  tools/background --source frames/ --frames 20 --out background.png
  tools/background --render-sim config/calibration.yaml --out config/sim/background.png

--render-sim renders the simulated rig's camera view of the display's background-only frame
(fish_vision.camera_view, noise included) instead of capturing, for the sim-image graph.
Writes a PNG atomically; prints size, frames used and the per-pixel spread of the frames.
"""

from __future__ import annotations

import argparse

import numpy as np

from .vision_common import ToolError, frames_from_source, frames_from_topic, parse_colour, run_main, sim_rig


def build_parser():
    p = argparse.ArgumentParser(prog='tools/background', description=__doc__.split('\n\n')[0],
                                epilog=__doc__.split('\n\n', 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument('--topic', help='live sensor_msgs/Image topic (bgr8), e.g. /camera/image_raw')
    src.add_argument('--source', help='video file, image folder or one image file')
    src.add_argument('--render-sim', metavar='CALIBRATION',
                     help='render the simulated rig (calibration file)')
    p.add_argument('--frames', type=int, default=30, help='frames in the median (default 30)')
    p.add_argument('--every', type=int, default=1, help='use every K-th frame (default 1)')
    p.add_argument('--timeout', type=float, default=30.0,
                   help='--topic: give up after this many s without a frame')
    p.add_argument('--camera-size', type=int, nargs=2, metavar=('W', 'H'), help='--render-sim: frame size')
    p.add_argument('--display-color', default='220,230,240', help='--render-sim: display background R,G,B '
                   '(the display node\'s background_color; default 220,230,240)')
    p.add_argument('--out', required=True, help='output image (PNG recommended)')
    return p


def body(args):
    from fish_vision.background import median_background, save_background
    from fish_vision.pipeline import FrameError

    if args.frames < 1 or args.every < 1:
        raise ToolError('--frames and --every must be >= 1')
    if args.topic:
        frames = frames_from_topic(args.topic, args.frames, args.every, args.timeout)
    elif args.source:
        frames = frames_from_source(args.source, args.frames, args.every)
        if not frames:
            raise ToolError(f'--source {args.source} gave no frames')
    else:
        rgb = parse_colour(args.display_color, '--display-color')
        _, view, renderer = sim_rig(args.render_sim, tuple(args.camera_size) if args.camera_size else None,
                                    display_params=dict(stimulus='dots', background_color=rgb))
        blank = renderer.render(None).copy()
        frames = [view.render(blank, None)[0] for _ in range(args.frames)]
    try:
        bg = median_background(frames)
        save_background(args.out, bg)
    except FrameError as err:
        raise ToolError(str(err)) from None
    spread = (np.median(np.abs(np.stack(frames[:20]).astype(np.int16) - bg.astype(np.int16)))
              if len(frames) > 1 else 0)
    print(f'background: {bg.shape[1]}x{bg.shape[0]} median of {len(frames)} frames -> {args.out} '
          f'(median |frame - background| = {float(spread):.1f} levels)')
    return 0


def main(argv=None):
    return run_main(body, argv, build_parser())


if __name__ == '__main__':
    raise SystemExit(main())
