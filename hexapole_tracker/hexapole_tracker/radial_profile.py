"""Radial projection of the bead image into a "radius vector" (paper Sec. III-A, Fig. 4).

Each pixel is projected by its distance r from the bead centre onto bins at
radii b h (h = bin_width_px, sub-pixel) with linear weights: a pixel at
r = (i + f) h adds (1 - f) to bin i and f to bin i + 1. The profile value of a
bin is the weighted mean of its pixels, its count the sum of weights. The same
weights interpolate the profile back onto the pixels (the radially symmetric
model image used by the lateral refinement).

Cost (docs/tracking.md "Latency"): the per-pixel loops are compiled
(radial_kernels.py): one pass per profile, none of numpy's temporaries.
"""

from __future__ import annotations

import functools

import numpy as np

from . import radial_kernels


class RadialProfiler:
    """Sub-pixel radial profiles on a fixed ROI shape."""

    def __init__(self, roi_px: tuple, bin_width_px: float = 0.25) -> None:
        rows, cols = int(roi_px[0]), int(roi_px[1])
        if rows < 8 or cols < 8:
            raise ValueError(f"roi_px too small: {roi_px!r}")
        if not (np.isfinite(bin_width_px) and 0 < bin_width_px <= 2):
            raise ValueError(f"bin_width_px must be in (0, 2], got {bin_width_px!r}")
        self.roi_px = (rows, cols)
        self.bin_width_px = float(bin_width_px)
        self._rows = np.arange(rows, dtype=float)
        self._cols = np.arange(cols, dtype=float)
        self.n_bins = int(np.ceil(np.hypot(rows, cols) / self.bin_width_px)) + 2
        self.radii_px = np.arange(self.n_bins) * self.bin_width_px

    def profile(self, image: np.ndarray, centre_rc: tuple, window: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(values, counts) per bin by linear splat about centre (row, col) px, float64; values are 0 where counts are 0.

        image: the ROI, (rows, cols) or flattened. window: (first row, end row, first column, end
        column) to use only that block of the ROI. Radii are clamped to [1e-6 px, last bin - 1].
        """
        image = np.asarray(image).reshape(self.roi_px)
        r0, r1, c0, c1 = (0, self.roi_px[0], 0, self.roi_px[1]) if window is None else window
        return radial_kernels.splat_profile(image, r0, r1, c0, c1, float(centre_rc[0]), float(centre_rc[1]),
                                            self.bin_width_px, self.n_bins)

    def radius_vector(self, image: np.ndarray, centre_rc: tuple, clip_sigma: float | None = None,
                      extra_variance_e2: float = 0.0, angular_orders: tuple = (),
                      angular_bins: int = 0, radial_terms: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(values, counts, angular) per bin over the whole ROI about centre_rc, each pixel in the bin nearest to its radius.

        The radius vector of the z match (paper Fig. 4). Nearest-bin instead of
        the linear splat of profile(): half the cost over the whole ROI; with
        0.25 px bins the rounding moves a pixel's radius by at most 1/8 px, the
        same for the calibration (whose vectors come from here too) as for the
        frames tracked.

        clip_sigma: one pass of sigma clipping: pixels beyond clip_sigma shot-noise stds of their
        bin's mean (a hot pixel, dust, the image of another bead in part of the annulus) are left
        out and the bins recomputed; None: all pixels.

        angular (2 len(angular_orders), angular_bins): the angular sampling of the first angular_bins
        bins, the means over each bin's (kept) pixels of cos n t and sin n t for every n of
        angular_orders, t the pixel's direction from the centre (atan2 of its row and column offsets):
        0 for a uniform sampling of the directions, far from 0 in the inner bins, whose few pixels
        sample the directions unevenly and differently at every sub-pixel position of the bead. The
        z model corrects its prediction with it (ZModel.match, docs/tracking.md "Angular structure").
        radial_terms (0, 1 or 2) more rows follow: the means of the first and second Legendre polynomial of
        each pixel's radial offset from its bin's centre, 2 (r / h - b) in [-1, 1] (radial_kernels._angular_sums):
        the nearest-bin rounding, which in a few-pixel inner bin of a steep profile moves the bin's mean with the
        bead's sub-pixel position (docs/tracking.md "Sub-pixel radial sampling").
        """
        image = np.asarray(image).reshape(self.roi_px)
        values, counts, angular, _, _ = radial_kernels.radius_vector(
            image, float(centre_rc[0]), float(centre_rc[1]), self.bin_width_px, self.n_bins,
            0.0 if clip_sigma is None else float(clip_sigma), float(extra_variance_e2), _orders(tuple(angular_orders)),
            _radial_terms(radial_terms), int(angular_bins), False)
        return values, counts, angular

    def angular_moments(self, image: np.ndarray, centre_rc: tuple, clip_sigma: float | None, extra_variance_e2: float,
                        angular_orders: tuple, angular_bins: int, radial_terms: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(scatter, cross, angular) of the first angular_bins bins over their kept pixels (the same pixels as radius_vector):
        scatter (bins, J, J) the sums over each bin's pixels of (f - fbar)(f - fbar)^T, cross (bins, J) those of
        (v - vbar)(f - fbar), f the J = 2 len(angular_orders) + radial_terms angular (and radial-offset) features of a pixel (radius_vector's), v its value,
        bars the bin's means; angular the means fbar. The normal equations of the least-squares fit, within each bin, of
        the pixels' values by their bin's mean plus a sum of angular harmonics (the calibration's, calibration.py)."""
        image = np.asarray(image).reshape(self.roi_px)
        values, counts, angular, ff, vf = radial_kernels.radius_vector(
            image, float(centre_rc[0]), float(centre_rc[1]), self.bin_width_px, self.n_bins,
            0.0 if clip_sigma is None else float(clip_sigma), float(extra_variance_e2), _orders(tuple(angular_orders)),
            _radial_terms(radial_terms), int(angular_bins), True)
        n, mean_f = counts[:angular_bins], angular
        scatter = ff - n[:, None, None] * mean_f.T[:, :, None] * mean_f.T[:, None, :]
        cross = vf - (n * values[:angular_bins])[:, None] * mean_f.T
        return scatter, cross, mean_f


@functools.lru_cache(maxsize=16)
def _orders(angular_orders: tuple) -> np.ndarray:
    """The orders as the kernel's ascending int64 array (cached: no allocation per frame)."""
    orders = np.asarray(sorted(int(n) for n in angular_orders), dtype=np.int64)
    if np.any(orders < 1):
        raise ValueError(f"angular orders must be positive integers, got {angular_orders!r}")
    return orders


def _radial_terms(radial_terms: int) -> int:
    """The number of radial-offset features (0, 1 or 2), checked."""
    if int(radial_terms) != radial_terms or not 0 <= radial_terms <= 2:
        raise ValueError(f"radial_terms must be 0, 1 or 2, got {radial_terms!r}")
    return int(radial_terms)
