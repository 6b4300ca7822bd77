"""The real-vs-virtual pixel classifier from clicks on a camera frame (no rclpy): tools/train_classifier's
procedure in the page. Pixels within ``radius`` of a click are labelled (real fish / virtual fish);
with the background, only labelled pixels that pass background subtraction are kept (the tracker only
ever classifies those); the RBF SVM (fish_vision.classifier.train_svm) is trained and compiled into
the exact colour LUT the tracker reads. Nothing is written here."""

from __future__ import annotations

import cv2
import numpy as np

from fish_vision.classifier import ColourLut, ModelError, train_svm
from fish_vision.pipeline import Tracker


def disc_mask(shape, points, radius):
    """bool mask (h, w) of the pixels within ``radius`` of any of ``points`` ((u, v) pixels)."""
    mask = np.zeros(shape[:2], np.uint8)
    for u, v in points:
        cv2.circle(mask, (int(round(u)), int(round(v))), int(radius), 1, -1)
    return mask.astype(bool)


def foreground(frame, background, threshold):
    """bool mask of step 1 (||p - p~|| > threshold) with the tracker's own code."""
    if background is None:
        return np.ones(frame.shape[:2], bool)
    if background.shape != frame.shape:
        raise ModelError(
            f'background is {background.shape[1]}x{background.shape[0]}, the frame '
            f'{frame.shape[1]}x{frame.shape[0]}'
        )
    pts, _ = Tracker(background, threshold=threshold, opening_iterations=0).foreground_points(frame)
    fg = np.zeros(frame.shape[:2], bool)
    fg[pts[:, 1], pts[:, 0]] = True
    return fg


def training_pixels(frame, real_points, virtual_points, radius=3, background=None, threshold=40.0):
    """(real BGR pixels, virtual BGR pixels) labelled by clicks; a pixel marked both counts as real."""
    fg = foreground(frame, background, threshold)
    real = disc_mask(frame.shape, real_points, radius) & fg
    virt = disc_mask(frame.shape, virtual_points, radius) & fg & ~real
    return frame[real], frame[virt]


def train(
    frame,
    real_points,
    virtual_points,
    radius=3,
    background=None,
    threshold=40.0,
    max_per_class=800,
    C=1.0,
    seed=0,
):
    """(PixelSvm, ColourLut, report) -- ModelError with the reason when the labels cannot train it."""
    if not real_points or not virtual_points:
        raise ModelError('click at least one real fish and one virtual fish')
    real_px, virt_px = training_pixels(frame, real_points, virtual_points, radius, background, threshold)
    model, report = train_svm(real_px, virt_px, C=C, max_per_class=max_per_class, seed=seed)
    table, stats = model.compile_lut()
    lut = ColourLut(table, model_digest=model.digest())
    report = {
        **report,
        'pixels_real': int(len(real_px)),
        'pixels_virtual': int(len(virt_px)),
        'real_colour_fraction': float(stats['real_fraction']),
    }
    return model, lut, report


def preview(frame, lut, background=None, threshold=40.0):
    """The frame with its foreground pixels painted as the new classifier sees them: real fish red,
    virtual fish blue (the tracker's step 2)."""
    fg = foreground(frame, background, threshold)
    out = (frame * 0.6).astype(np.uint8)
    ys, xs = np.nonzero(fg)
    real = lut.is_real_bgr(frame[ys, xs])
    out[ys[real], xs[real]] = (0, 0, 255)
    out[ys[~real], xs[~real]] = (255, 128, 0)
    return out
