"""The tracker pipeline's step 1 as it was before the byte pre-test (commit 18e6f09): the reference the
faster pipeline is held to (tests/vision/test_pipeline_fast.py) and timed against (bench/bench_tracker.py)."""

import cv2
import numpy as np

from fish_vision.pipeline import Tracker


class ReferenceTracker(Tracker):
    """Step 1 as it was before the byte pre-test (commit 18e6f09): L1 pre-test, exact test in numpy."""

    def foreground_points(self, frame):
        diff = cv2.absdiff(frame, self.background)
        ones = np.ones((1, 3), np.float32)
        if self.threshold < 255:
            cand = cv2.compare(cv2.transform(diff, ones), self.threshold, cv2.CMP_GT)
        else:
            sq = cv2.transform(cv2.multiply(diff, diff, dtype=cv2.CV_16U), ones)
            cand = cv2.compare(sq, min(self.threshold ** 2, 65534.0), cv2.CMP_GT)
        pts = cv2.findNonZero(cand)
        if pts is None:
            return np.empty((0, 2), np.int32), np.empty((0, 3), np.uint8)
        pts = pts.reshape(-1, 2)
        flat = pts[:, 1] * self.width + pts[:, 0]
        d = np.take(diff.reshape(-1, 3), flat, axis=0).astype(np.int32)
        keep = np.einsum('ij,ij->i', d, d) > self.threshold ** 2
        pts, flat = pts[keep], flat[keep]
        return pts, np.take(frame.reshape(-1, 3), flat, axis=0)
