"""Finding the bead in a frame larger than the tracking ROI (a search frame, a camera's first frame); pure numpy and OpenCV."""

from __future__ import annotations

import cv2
import numpy as np


def find_bead_rc(frame: np.ndarray, window_px: int) -> tuple[float, float]:
    """(row, col) of the bead: the most contrasted spot of the frame.

    Contrast = |frame - median|, less its own median (the noise floor): a
    bright-field bead is a dark disc in focus and a bright centre with rings
    out of focus, and the absolute deviation catches both. Start at the
    maximum of the contrast averaged over a window_px / 4 box, then move to
    the contrast centroid of the window_px square around it, three times
    (the centroid of a symmetric pattern is its centre).
    """
    contrast = np.abs(frame.astype(np.float32) - np.float32(np.median(frame)))
    contrast = np.maximum(contrast - np.median(contrast), 0.0)
    box = max(3, int(window_px) // 4)
    row, col = np.unravel_index(int(np.argmax(cv2.blur(contrast, (box, box)))), contrast.shape)
    row, col = float(row), float(col)
    half = max(1, int(window_px) // 2)
    for _ in range(3):
        r0, c0 = max(0, int(round(row)) - half), max(0, int(round(col)) - half)
        patch = contrast[r0:int(round(row)) + half + 1, c0:int(round(col)) + half + 1]
        total = float(patch.sum())
        if total <= 0:
            break
        rows, cols = np.indices(patch.shape)
        row, col = r0 + float((rows * patch).sum()) / total, c0 + float((cols * patch).sum()) / total
    return row, col
