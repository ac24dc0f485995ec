"""The pixels of a frame that do not belong to one radially symmetric bead: dust, hot pixels, a second bead
(docs/tracking.md "Masking what is not the bead").

The symmetric fit's radius vector, interpolated linearly between its bin centres, is the image of one radially
symmetric bead about its centre. The image's departure from it in shot-noise stds (white noise of std 1 for a
clean frame), averaged over box x box pixels (S, std 1 / box), shows structure far below one pixel's noise: a speck
of dust darkening the background by 2 % (1.7 stds of one pixel at 7000 e-) is 8 stds of the average over 5 x 5.

Not all of it is foreign: astigmatism and angular modulation of the rings are the bead's own structure, fixed to it
and point-symmetric about its centre (cos 2t, cos 4t, cos 8t are even under t -> t + pi), which the z model's
angular structure describes; masking it would only cost pixels (and bias the lateral fit by the noise of the mask).
Dust, hot pixels and another bead have no twin at the mirror point 2 c - p. So a pixel is masked where both S and
the antisymmetric part A = (S(p) - S(2 c - p)) / sqrt(2) (the mirror by OpenCV's warpAffine, bilinear; std 1 / box
again) exceed sigma / box: structure that is there and not at the mirror point (whose own S, the clean side of the
pair, stays below), dilated by the box. Masked pixels are left out of the lateral refit and the radius vector (Tracker.lateral).
Detection and refit cost about a frame's time again, so a tracker masks only where its calibration found it needed (ZModel.mask_sigma).
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from . import radial_kernels
from .centroid import SymmetricFit

DEFAULT_MASK_SIGMA = 6.0
"""The threshold a calibration uses (TrackerConfig.mask_sigma None): 6 stds of the box average, never reached by the noise of
a clean frame (2e-9 per box) and not by the residual of the interpolated profile next to the bead's centre in most frames."""
MASK_FRAME_FRACTION = 0.5
"""A calibration whose frames are masked in at least this fraction stores its threshold in the z model (the tracker then
masks every frame); below, it stores 0 (no masking: a clean microscope's frames pay nothing)."""
MAX_MASKED_FRACTION = 0.5
"""A frame with more than this fraction of its pixels masked is not one bead (LOST)."""


@functools.lru_cache(maxsize=8)
def _box(box_px: int) -> np.ndarray:
    return np.ones((box_px, box_px), dtype=np.uint8)


def non_radial_mask(image_e: np.ndarray, fit: SymmetricFit, bin_width_px: float, extra_variance_e2: float, sigma: float,
                    box_px: int) -> np.ndarray | None:
    """Boolean (rows, cols) mask of the pixels in structure that is not the symmetric bead of fit (module doc); None when
    there is none. image_e: the frame in photoelectrons (rows, cols), float32."""
    residual = radial_kernels.normalised_residual(image_e, float(fit.centre_rc[0]), float(fit.centre_rc[1]), float(bin_width_px),
                                                  fit.profile, fit.counts, float(extra_variance_e2))
    smoothed = cv2.blur(residual, (box_px, box_px), borderType=cv2.BORDER_REFLECT)
    rows, cols = smoothed.shape
    row, col = float(fit.centre_rc[0]), float(fit.centre_rc[1])
    reflection = np.array([[-1.0, 0.0, 2.0 * col], [0.0, -1.0, 2.0 * row]])  # p -> 2 c - p (its own inverse)
    mirror = cv2.warpAffine(smoothed, reflection, (cols, rows), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    limit = sigma / box_px
    flagged = (np.abs(smoothed) > limit) & (np.abs(smoothed - mirror) > limit)
    if not flagged.any():
        return None
    return cv2.dilate(flagged.view(np.uint8), _box(box_px)) > 0
