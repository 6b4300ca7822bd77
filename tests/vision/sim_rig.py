"""The simulated rig of the vision tests: calibration, camera view, background and labelled pixels."""

import cv2
import numpy as np

from fish_core.calibration import Calibration
from fish_vision.background import median_background
from fish_vision.camera_view import CameraView, synthetic_display_frame
from fish_vision.classifier import ColourLut, train_svm


class SimRig:
    def __init__(self, size=(640, 540), seed=1):
        # camera sees the viewport with a margin: at 640x540 the viewport spans pixels 20..620 x 15..525
        sx, sy = size[0] / 640, size[1] / 540
        cal_kw = Calibration.camera_from_boundaries(20 * sx, 620 * sx, 15 * sy, 525 * sy)
        self.cal = Calibration(**cal_kw, e=1366.0, f=0.0, g=768.0, h=0.0, camera_size=size,
                               display_size=(1366, 768))
        self.view = CameraView(self.cal, seed=seed)
        self.blank = synthetic_display_frame(self.cal.display_size, None, self.cal)
        self.background = median_background([self.view.render(self.blank, None)[0] for _ in range(5)])

    def display(self, virtual_xy, seed=0):
        return synthetic_display_frame(self.cal.display_size, virtual_xy, self.cal, seed=seed)

    def labelled_pixels(self, n_frames=6, threshold=40.0):
        real, virt = [], []
        for k in range(n_frames):
            school = (0.2 + 0.1 * k, 0.5)
            img, _ = self.view.render(self.display((0.8 - 0.1 * k, 0.35), seed=k), school)
            diff = img.astype(np.int32) - self.background.astype(np.int32)
            fg = np.einsum('ijk,ijk->ij', diff, diff) > threshold ** 2
            m = self.view.fish_mask(school) > 0
            far = cv2.dilate(m.astype(np.uint8), np.ones((5, 5), np.uint8)) == 0
            real.append(img[fg & m])
            virt.append(img[fg & far])
        return np.concatenate(real), np.concatenate(virt)


def trained_on(rig):
    """(model, LUT, report, stats): the classifier trained on ``rig``'s labelled pixels (renders 6
    frames on it)."""
    real, virt = rig.labelled_pixels()
    model, report = train_svm(real, virt, max_per_class=1500)
    table, stats = model.compile_lut()
    return model, ColourLut(table, model_digest=model.digest()), report, stats
