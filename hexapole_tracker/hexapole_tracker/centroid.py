"""Lateral bead position (paper Sec. III-A: "centroid method").

A plain intensity centroid of a bright-field image is biased: the background
pulls it to the ROI centre, and truncated rings pull it further. Here:
  1. naive_centroid: the plain intensity-weighted centroid (kept to measure
     that bias, tests/tracker/test_centroid.py and docs/tracking.md);
  2. thresholded_centroid: centroid of |I - background| over pixels that
     differ from the background by more than k noise stds (the start);
  3. refine_symmetric: iterative symmetric refinement. The image is modelled
     as a radially symmetric function about the centre c, the function being
     the image's own sub-pixel radial profile about c; Gauss-Newton steps on
     c minimise the noise-weighted misfit until the step is below tol. For a
     symmetric bead image the fixed point is the true centre whatever the
     background, rings or ROI truncation; no calibration is needed.
Centres are (row, col) in pixels of the ROI array.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .radial_profile import PixelGeometry, RadialProfiler


def naive_centroid(image: np.ndarray) -> tuple[float, float]:
    """Intensity-weighted centroid (row, col) of the whole image."""
    image = np.asarray(image, dtype=float)
    total = image.sum()
    rows, cols = image.shape
    return float(image.sum(axis=1) @ np.arange(rows) / total), float(image.sum(axis=0) @ np.arange(cols) / total)


def thresholded_centroid(deviation: np.ndarray, threshold: float) -> tuple[float, float] | None:
    """Centroid (row, col) of |deviation| over pixels where it exceeds threshold; None if there are none."""
    weights = np.abs(deviation)
    weights = np.where(weights > threshold, weights, 0.0)
    total = weights.sum()
    if total <= 0:
        return None
    rows, cols = deviation.shape
    return float(weights.sum(axis=1) @ np.arange(rows) / total), float(weights.sum(axis=0) @ np.arange(cols) / total)


@dataclass(frozen=True)
class SymmetricFit:
    """Result of the symmetric refinement."""

    centre_rc: tuple  # (row, col) pixels
    profile: np.ndarray  # radial profile (e-) about the centre of the last iteration
    counts: np.ndarray
    chi2: float  # weighted misfit per pixel of the symmetric model (about 1 for a clean single bead)
    iterations: int
    converged: bool


def refine_symmetric(
    image_e: np.ndarray,
    profiler: RadialProfiler,
    start_rc: tuple,
    extra_variance_e2: float,
    max_iterations: int = 8,
    tolerance_px: float = 2e-3,
) -> SymmetricFit:
    """Gauss-Newton refinement of the centre; image_e is the flattened frame in photoelectrons."""
    centre = np.array(start_rc, dtype=float)
    converged, iterations = False, 0
    for iterations in range(1, max_iterations + 1):
        geometry: PixelGeometry = profiler.geometry(centre)
        profile, counts = profiler.profile(image_e, geometry)
        model, slope = profiler.interpolate(profile, geometry)
        weight = 1.0 / (np.maximum(model, 0.0) + extra_variance_e2)
        residual = image_e - model
        q = slope / np.maximum(geometry.r_px, 1e-6)  # d model / d centre = -q * d (d = pixel - centre)
        sy, sx = q * geometry.dy_px, q * geometry.dx_px
        wsy, wsx = weight * sy, weight * sx
        a11, a12, a22 = wsy @ sy, wsy @ sx, wsx @ sx
        b1, b2 = wsy @ residual, wsx @ residual
        det = a11 * a22 - a12 * a12
        if not (np.isfinite(det) and det > 0):
            break
        step = -np.array([a22 * b1 - a12 * b2, a11 * b2 - a12 * b1]) / det
        if not np.all(np.isfinite(step)):
            break
        step = np.clip(step, -2.0, 2.0)  # trust region while far from the centre
        centre = centre + step
        if np.max(np.abs(step)) < tolerance_px:
            converged = True
            break
    chi2 = float(residual * residual @ weight / residual.size)
    return SymmetricFit((float(centre[0]), float(centre[1])), profile, counts, chi2, iterations, converged)
