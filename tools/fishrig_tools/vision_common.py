"""Shared helpers of tools/background, tools/train_classifier and tools/calibrate (tracker set-up)."""

from __future__ import annotations

import os

from .cli import UsageError, run_tool

#: bad input of the set-up tools: the tools' one usage error (exit code 2)
ToolError = UsageError


def run_main(body, argv, parser):
    return run_tool(parser.prog, parser, body, argv)


def parse_xy(text, what='point'):
    try:
        x, y = (float(v) for v in str(text).split(','))
    except ValueError:
        raise ToolError(f'{what} {text!r} must be X,Y (two numbers separated by a comma)') from None
    return x, y


def parse_colour(text, what='colour'):
    try:
        vals = [int(v) for v in str(text).split(',')]
    except ValueError:
        vals = []
    if len(vals) != 3 or any(v < 0 or v > 255 for v in vals):
        raise ToolError(f'{what} {text!r} must be R,G,B with values 0..255')
    return tuple(vals)


def read_image(path, what='image'):
    import cv2
    if not os.path.isfile(path):
        raise ToolError(f'{what} {path} does not exist')
    img = cv2.imread(path, cv2.IMREAD_COLOR)
    if img is None:
        raise ToolError(f'{what} {path} is not an image OpenCV can read')
    return img


def frames_from_source(spec, count, every=1, progress=True):
    """Up to `count` bgr8 frames from a video file, an image folder or an image file (every `every`-th)."""
    import cv2
    from tqdm import tqdm

    from fish_vision.sources import EndOfSource, SourceError, as_bgr, open_source

    if os.path.isfile(spec) and spec.lower().endswith(('.png', '.jpg', '.jpeg', '.bmp', '.tif', '.tiff')):
        img = cv2.imread(spec, cv2.IMREAD_UNCHANGED)
        if img is None:
            raise ToolError(f'--source {spec} is not a readable image')
        return [as_bgr(img)]
    try:
        src = open_source(spec, 'file' if os.path.isfile(spec) else 'auto')
    except SourceError as err:
        raise ToolError(str(err).replace('parameter source', '--source')) from None
    if getattr(src, 'live', False):
        raise ToolError('--source must be a video file or an image folder (use --topic for a live camera)')
    frames, k = [], 0
    bar = tqdm(total=count, desc='frames', unit='frame', disable=not progress, leave=False)
    try:
        while len(frames) < count:
            try:
                f = src.read()
            except EndOfSource:
                break
            if k % every == 0:
                frames.append(f)
                bar.update(1)
            k += 1
    finally:
        bar.close()
        src.close()
    return frames


def frames_from_topic(topic, count, every=1, timeout=30.0, progress=True):
    """`count` frames from a live sensor_msgs/Image topic (bgr8), through rclpy."""
    import time

    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image
    from tqdm import tqdm

    from fish_core.image import image_to_bgr
    from fish_node.dds import apply_policy
    from fish_vision.pipeline import FrameError

    apply_policy()          # this process's DDS participant stays on loopback, as the graph's
    rclpy.init()
    node = rclpy.create_node('fishrig_capture')
    frames, seen = [], [0]
    errors = []

    def on_image(msg):
        seen[0] += 1
        if (seen[0] - 1) % every:
            return
        try:
            frames.append(image_to_bgr(msg).copy())
        except FrameError as err:
            errors.append(str(err))

    node.create_subscription(Image, topic, on_image, qos_profile_sensor_data)
    bar = tqdm(total=count, desc=topic, unit='frame', disable=not progress, leave=False)
    deadline = time.monotonic() + timeout
    try:
        while len(frames) < count and time.monotonic() < deadline:
            n = len(frames)
            rclpy.spin_once(node, timeout_sec=0.1)
            bar.update(len(frames) - n)
            if len(frames) > n:
                deadline = time.monotonic() + timeout
    finally:
        bar.close()
        node.destroy_node()
        rclpy.try_shutdown()
    if errors and not frames:
        raise ToolError(f'{topic}: {errors[0]}')
    if len(frames) < count:
        raise ToolError(f'{topic}: got {len(frames)} of {count} frames (no publisher for {timeout:g} s?)')
    return frames


def have_gui():
    """Whether an OpenCV window can be opened (GUI-enabled OpenCV build and a display)."""
    if not (os.environ.get('DISPLAY') or os.environ.get('WAYLAND_DISPLAY')):
        return False
    import cv2
    try:
        cv2.namedWindow('fishrig-probe')
        cv2.destroyWindow('fishrig-probe')
        return True
    except cv2.error:
        return False


def sim_rig(calibration_path, camera_size=None, seed=0, display_params=None):
    """(calibration, CameraView, display Renderer) of the simulated rig, from its calibration file."""
    from fish_core.calibration import CalibrationError, load_calibration
    from fish_vision.camera_view import CameraView
    from fish_vision.renderer import Renderer

    try:
        cal = load_calibration(calibration_path)
    except CalibrationError as err:
        raise ToolError(str(err)) from None
    view = CameraView(cal, size=camera_size, seed=seed)
    renderer = Renderer(cal, **(display_params or {}))
    return cal, view, renderer
