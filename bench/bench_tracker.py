"""Tracker per-frame time, one core: all four steps + camera -> viewport mapping, at 1280x1080 and
640x540 on rendered rig frames (fish_vision.camera_view: 3 real fish + 4 virtual sprites), against
evaluating the trained SVM on every foreground pixel instead of the LUT (same frames, same run), and
on the idtracker.ai footage (test_A.avi, 1160x938, fetched into .cache/ if missing).

  python bench/bench_tracker.py [--frames 100] [--no-footage]
Target: >= 200 frames/s at 1280x1080. Last lines: the figures.
"""

import argparse
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def rig(size):
    from fish_core.calibration import Calibration
    from fish_vision.background import median_background
    from fish_vision.camera_view import CameraView, synthetic_display_frame

    w, h = size
    cal = Calibration(**Calibration.camera_from_boundaries(0.02 * w, 0.98 * w, 0.02 * h, 0.98 * h),
                      camera_size=size, display_size=(1366, 768))
    view = CameraView(cal, seed=1)
    blank = synthetic_display_frame(cal.display_size, None, cal)
    bg = median_background([view.render(blank, None)[0] for _ in range(5)])
    return cal, view, bg, lambda xy, seed: synthetic_display_frame(cal.display_size, xy, cal, n_fish=4,
                                                                   fish_length=0.12, seed=seed)


def train(view, bg, display):
    from fish_vision.classifier import ColourLut, train_svm
    real, virt = [], []
    for k in range(6):
        school = (0.2 + 0.12 * k, 0.5)
        img, _ = view.render(display((0.8 - 0.1 * k, 0.35), k), school)
        d = img.astype(np.int32) - bg.astype(np.int32)
        fg = np.einsum('ijk,ijk->ij', d, d) > 1600
        m = view.fish_mask(school) > 0
        far = cv2.dilate(m.astype(np.uint8), np.ones((5, 5), np.uint8)) == 0
        real.append(img[fg & m])
        virt.append(img[fg & far])
    model, report = train_svm(np.concatenate(real), np.concatenate(virt), max_per_class=1000)
    t0 = time.perf_counter()
    table, _ = model.compile_lut()
    return model, ColourLut(table), report, time.perf_counter() - t0


def time_frames(fn, frames, repeat=1):
    fn(frames[0])
    t0 = time.perf_counter()
    for _ in range(repeat):
        for f in frames:
            fn(f)
    return (time.perf_counter() - t0) / (repeat * len(frames))


def main():
    from fish_vision.pipeline import Tracker
    ap = argparse.ArgumentParser()
    ap.add_argument('--frames', type=int, default=60)
    ap.add_argument('--no-footage', action='store_true')
    args = ap.parse_args()
    cv2.setNumThreads(1)
    lines = []
    model = None
    for size in ((1280, 1080), (640, 540)):
        cal, view, bg, display = rig(size)
        if model is None:
            model, lut, report, t_lut = train(view, bg, display)
            lines.append(f'classifier: {report["support_vectors"]} support vectors, held-out accuracy '
                         f'{100 * report["accuracy"]:.1f} %, exact LUT compiled in {t_lut:.1f} s')
        rng = np.random.default_rng(0)
        frames = []
        for k in range(args.frames):
            school = tuple(rng.uniform(0.15, 0.85, 2))
            view.step_fish()
            frames.append(view.render(display(tuple(rng.uniform(0.15, 0.85, 2)), k), school)[0])
        tracker = Tracker(bg, lut, threshold=40.0, opening_iterations=2, kernel_size=3, calibration=cal)
        t_lut_frame = time_frames(tracker.process, frames, repeat=2)
        fg_mean = np.mean([tracker.process(f).n_foreground for f in frames[:10]])

        class SvmLut:                      # the same pipeline, the SVM evaluated per foreground pixel
            is_real_bgr = staticmethod(model.is_real_bgr)
        slow = Tracker(bg, SvmLut, threshold=40.0, opening_iterations=2, kernel_size=3, calibration=cal)
        few = frames[:max(3, args.frames // 10)]
        t_svm_frame = time_frames(slow.process, few)
        same = all(slow.process(f).centroid == tracker.process(f).centroid for f in few)
        sim_model_path = ROOT / 'config' / 'sim' / 'classifier_model.npz'
        if sim_model_path.exists():      # a harder classifier (virtual sprites with black bars): more SVs
            from fish_vision.classifier import PixelSvm
            sim_model = PixelSvm.load(sim_model_path)

            class SimSvm:
                is_real_bgr = staticmethod(sim_model.is_real_bgr)
            t_sim_svm = time_frames(Tracker(bg, SimSvm, threshold=40.0, calibration=cal).process, few[:3])
            sim_note = (f'; per-pixel SVM of config/sim ({len(sim_model.support_vectors)} SVs) '
                        f'{1e3 * t_sim_svm:.0f} ms/frame = {t_sim_svm / t_lut_frame:.0f}x the LUT')
        else:
            sim_note = ''
        lines.append(f'{size[0]}x{size[1]}: LUT pipeline {1e3 * t_lut_frame:.2f} ms/frame = '
                     f'{1 / t_lut_frame:.0f} frames/s (target >= 200 at 1280x1080); '
                     f'per-pixel SVM {1e3 * t_svm_frame:.1f} ms/frame; '
                     f'ratio {t_svm_frame / t_lut_frame:.0f}x; ~{fg_mean:.0f} foreground px/frame; '
                     f'identical centroids: {same}{sim_note}')
    if not args.no_footage:
        from helpers import footage  # tests/helpers, through the bench/helpers link

        from fish_core.calibration import Calibration
        from fish_vision.background import median_background
        try:
            path = footage.fetch()
            bg = median_background(list(footage.frames(path, every=10)))
            frames = list(footage.frames(path, every=5))
            tracker = Tracker(bg, None, threshold=40.0, opening_iterations=2, kernel_size=3,
                              calibration=Calibration.for_sizes(footage.SIZE))
            t = time_frames(tracker.process, frames)
            lines.append(f'idtracker.ai test_A.avi 1160x938 ({len(frames)} frames): {1e3 * t:.2f} ms/frame = '
                         f'{1 / t:.0f} frames/s')
        except RuntimeError as err:
            lines.append(f'footage: unavailable ({err})')
    print('\n'.join(lines))


if __name__ == '__main__':
    main()
