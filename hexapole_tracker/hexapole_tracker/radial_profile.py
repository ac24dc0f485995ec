"""Radial projection of the bead image into a "radius vector" (paper Sec. III-A, Fig. 4).

Each pixel is projected by its distance r from the bead centre onto bins at
radii b h (h = bin_width_px, sub-pixel) with linear weights: a pixel at
r = (i + f) h adds (1 - f) to bin i and f to bin i + 1. The profile value of a
bin is the weighted mean of its pixels, its count the sum of weights. The same
weights interpolate the profile back onto the pixels (the radially symmetric
model image used by the lateral refinement).

Cost (it runs twice per frame, docs/tracking.md "Latency"): the distances
come from one broadcast of the squared row and column offsets (the ROI is a
grid, so only rows + cols differences are computed); the profile needs three
weighted bincounts and one plain one (the pixel values and their upper-bin
parts, the pixel counts and their upper-bin parts), the back interpolation two
gathers. Per-pixel arrays are float32 (PIXEL_DTYPE); bin sums and profiles
float64.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PIXEL_DTYPE = np.float32
"""dtype of the per-pixel arrays (distances, weights, model image, residuals): 7 digits are far finer
than the shot noise, and than 1e-4 of a bin even at the ROI corner (3e-5); half the memory traffic of float64
makes a refinement step 1.7-2x faster. Centres, bin sums and the normal equations stay float64."""


@dataclass(frozen=True)
class PixelGeometry:
    """Radial coordinates of the ROI's pixels about one centre.

    dy_px and dx_px are the offsets of each row and each column (the pixel at
    [row, col] is at (dy_px[row], dx_px[col]) from the centre); r_px, index
    and frac are per pixel, flattened in the image's row-major order.
    """

    dy_px: np.ndarray  # (rows,) row - centre row, float64
    dx_px: np.ndarray  # (cols,) column - centre column, float64
    r_px: np.ndarray  # (rows * cols,) distance from the centre, pixels (PIXEL_DTYPE)
    index: np.ndarray  # (rows * cols,) lower bin
    frac: np.ndarray  # (rows * cols,) weight of the upper bin (PIXEL_DTYPE)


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

    def geometry(self, centre_rc: tuple, window: tuple | None = None) -> PixelGeometry:
        """Radial coordinates of every pixel about centre (row, col) in pixels.

        window: (first row, end row, first column, end column) to cover only
        that block of the ROI (its pixels flattened row-major in turn).
        Radii are clamped to [1e-6 px, last bin] (the lower end so that 1 / r
        is finite for a pixel on the centre; the upper end only matters for a
        centre far outside the ROI).
        """
        h = self.bin_width_px
        rows, cols = (self._rows, self._cols) if window is None else (self._rows[window[0]:window[1]], self._cols[window[2]:window[3]])
        dy = rows - centre_rc[0]
        dx = cols - centre_rc[1]
        scaled = (dy * dy / h**2).astype(PIXEL_DTYPE)[:, None] + (dx * dx / h**2).astype(PIXEL_DTYPE)[None, :]  # (r / h)^2
        np.sqrt(scaled, out=scaled)
        scaled = scaled.ravel()
        if 0 <= centre_rc[0] <= self.roi_px[0] - 1 and 0 <= centre_rc[1] <= self.roi_px[1] - 1:
            np.maximum(scaled, PIXEL_DTYPE(1e-6 / h), out=scaled)  # inside the ROI no radius reaches the last bin
        else:
            np.clip(scaled, 1e-6 / h, self.n_bins - 2, out=scaled)
        index = scaled.astype(np.intp)  # floor: truncation of a positive number
        return PixelGeometry(dy, dx, scaled * PIXEL_DTYPE(h), index, np.subtract(scaled, index, dtype=PIXEL_DTYPE, casting="unsafe"))

    def profile(self, image_flat: np.ndarray, geometry: PixelGeometry) -> tuple[np.ndarray, np.ndarray]:
        """(values, counts) per bin, float64; values are 0 where counts are 0."""
        n, i, f = self.n_bins, geometry.index, geometry.frac
        # A pixel gives (1 - f) of itself to bin i and f to bin i + 1: per bin,
        # everything binned at i minus its upper parts, plus the upper parts binned at i - 1.
        upper = np.bincount(i, weights=f * image_flat, minlength=n)
        sums = np.bincount(i, weights=image_flat, minlength=n) - upper
        sums[1:] += upper[:-1]
        upper = np.bincount(i, weights=f, minlength=n)
        counts = np.bincount(i, minlength=n) - upper
        counts[1:] += upper[:-1]
        values = np.divide(sums, counts, out=np.zeros(n), where=counts > 1e-9)
        return values, counts

    def radius_vector(self, image_flat: np.ndarray, centre_rc: tuple, clip_sigma: float | None = None,
                      extra_variance_e2: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(values, counts) per bin over the whole ROI about centre_rc, each pixel in the bin nearest to its radius.

        The radius vector of the z match (paper Fig. 4). Nearest-bin instead of
        the linear splat of profile(): two scatters (sums and counts) instead of
        four and no clipping, half the cost over the whole ROI
        (docs/tracking.md "Latency"); with 0.25 px bins the rounding moves a
        pixel's radius by at most 1/8 px, the same for the calibration
        (whose vectors come from here too) as for the frames tracked.
        """
        h = self.bin_width_px
        dy = (self._rows - centre_rc[0]) * (1.0 / h)
        dx = (self._cols - centre_rc[1]) * (1.0 / h)
        scaled = (dy * dy).astype(PIXEL_DTYPE)[:, None] + (dx * dx).astype(PIXEL_DTYPE)[None, :]  # (r / h)^2
        np.sqrt(scaled, out=scaled)
        scaled += PIXEL_DTYPE(0.5)
        index = scaled.astype(np.intp).ravel()  # round(r / h): truncation of a non-negative number
        if not (0 <= centre_rc[0] <= self.roi_px[0] - 1 and 0 <= centre_rc[1] <= self.roi_px[1] - 1):
            np.minimum(index, self.n_bins - 1, out=index)  # a centre outside the ROI (never tracked: the edge check)
        n = self.n_bins
        counts = np.bincount(index, minlength=n).astype(float)
        sums = np.bincount(index, weights=image_flat, minlength=n)
        values = np.divide(sums, counts, out=np.zeros(n), where=counts > 0)
        if clip_sigma is None:
            return values, counts
        # One pass of sigma clipping: pixels beyond clip_sigma shot-noise stds of their bin's mean (a hot pixel, dust,
        # the image of another bead in part of the annulus) are left out and the bins recomputed.
        limit = (clip_sigma * np.sqrt(np.maximum(values, 0.0) + extra_variance_e2)).astype(PIXEL_DTYPE)
        keep = np.abs(image_flat - values.astype(PIXEL_DTYPE).take(index)) <= limit.take(index)
        if keep.all():  # nothing to leave out (a clean frame): the bins stand
            return values, counts
        counts = np.bincount(index, weights=keep, minlength=n)
        sums = np.bincount(index, weights=image_flat * keep, minlength=n)
        return np.divide(sums, counts, out=np.zeros(n), where=counts > 0), counts

    def interpolate(self, values: np.ndarray, geometry: PixelGeometry) -> tuple[np.ndarray, np.ndarray]:
        """Profile interpolated onto the pixels and its radial derivative d/dr (per pixel, PIXEL_DTYPE)."""
        i = geometry.index  # at most n_bins - 2, so every pixel has a next bin
        values = values.astype(PIXEL_DTYPE)
        step = np.diff(values).take(i)  # value of the next bin minus this one's
        model = values.take(i)
        model += geometry.frac * step
        return model, step * PIXEL_DTYPE(1.0 / self.bin_width_px)
