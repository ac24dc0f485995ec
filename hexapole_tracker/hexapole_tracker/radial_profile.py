"""Radial projection of the bead image into a "radius vector" (paper Sec. III-A, Fig. 4).

Each pixel is projected by its distance r from the bead centre onto bins at
radii b h (h = bin_width_px, sub-pixel) with linear weights: a pixel at
r = (i + f) h adds (1 - f) to bin i and f to bin i + 1. The profile value of a
bin is the weighted mean of its pixels, its count the sum of weights. The same
weights interpolate the profile back onto the pixels (the radially symmetric
model image used by the lateral refinement). Pixel geometry is precomputed;
per frame the work is two bincounts and a few vector operations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PixelGeometry:
    """Per-pixel radial coordinates about one centre (flattened ROI)."""

    dx_px: np.ndarray  # column - centre column
    dy_px: np.ndarray  # row - centre row
    r_px: np.ndarray
    index: np.ndarray  # lower bin
    frac: np.ndarray  # weight of the upper bin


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
        self._row = np.repeat(np.arange(rows, dtype=float), cols)
        self._col = np.tile(np.arange(cols, dtype=float), rows)
        self.n_bins = int(np.ceil(np.hypot(rows, cols) / self.bin_width_px)) + 2
        self.radii_px = np.arange(self.n_bins) * self.bin_width_px

    def geometry(self, centre_rc: tuple) -> PixelGeometry:
        """Radial coordinates of every pixel about centre (row, col) in pixels."""
        dy = self._row - centre_rc[0]
        dx = self._col - centre_rc[1]
        r = np.sqrt(dx * dx + dy * dy)
        scaled = r / self.bin_width_px
        index = scaled.astype(np.intp)
        np.minimum(index, self.n_bins - 2, out=index)
        return PixelGeometry(dx, dy, r, index, scaled - index)

    def profile(self, image_flat: np.ndarray, geometry: PixelGeometry) -> tuple[np.ndarray, np.ndarray]:
        """(values, counts) per bin; values are 0 where counts are 0."""
        n, i, f = self.n_bins, geometry.index, geometry.frac
        upper = f * image_flat
        sums = np.bincount(i, weights=image_flat - upper, minlength=n)
        sums[1:] += np.bincount(i, weights=upper, minlength=n)[:-1]
        counts = np.bincount(i, weights=1.0 - f, minlength=n)
        counts[1:] += np.bincount(i, weights=f, minlength=n)[:-1]
        values = np.divide(sums, counts, out=np.zeros(n), where=counts > 1e-9)
        return values, counts

    def interpolate(self, values: np.ndarray, geometry: PixelGeometry) -> tuple[np.ndarray, np.ndarray]:
        """Profile interpolated onto the pixels and its radial derivative d/dr (per pixel)."""
        i, f = geometry.index, geometry.frac
        lower, upper = values[i], values[i + 1]
        slope = upper - lower
        return lower + f * slope, slope / self.bin_width_px
