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
     c minimise the noise-weighted misfit until converged. For a symmetric
     bead image the fixed point is the true centre whatever the background,
     rings or ROI truncation; no calibration is needed.
Centres are (row, col) in pixels of the ROI array.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from . import radial_kernels
from .radial_profile import RadialProfiler


CLIP_SIGMA = 6.0
"""The radius vector leaves out pixels beyond this many shot-noise stds of their bin's mean (refine_symmetric's clip_sigma)."""


def naive_centroid(image: np.ndarray) -> tuple[float, float]:
    """Intensity-weighted centroid (row, col) of the whole image."""
    image = np.asarray(image, dtype=float)
    total = image.sum()
    rows, cols = image.shape
    return float(image.sum(axis=1) @ np.arange(rows) / total), float(image.sum(axis=0) @ np.arange(cols) / total)


def thresholded_centroid(deviation: np.ndarray, threshold: float) -> tuple[float, float] | None:
    """Centroid (row, col) of |deviation| over pixels where it exceeds threshold; None if there are none."""
    weights = np.abs(deviation)
    weights *= weights > threshold  # (a multiply: boolean-mask assignment is 10x slower)
    rows, cols = deviation.shape
    per_row = weights @ np.array((np.ones(cols), np.arange(cols)), dtype=weights.dtype).T  # sums of w and of w col
    total = per_row[:, 0].sum()
    if total <= 0:
        return None
    return float(np.arange(rows) @ per_row[:, 0] / total), float(per_row[:, 1].sum() / total)


@dataclass(frozen=True)
class SymmetricFit:
    """Result of the symmetric refinement."""

    centre_rc: tuple  # (row, col) pixels
    profile: np.ndarray  # radial profile (e-) about the centre of the last iteration
    counts: np.ndarray
    chi2: float  # weighted misfit per pixel of the symmetric model (about 1 for a clean single bead)
    iterations: int
    converged: bool
    sigma_rc: tuple = (float("nan"), float("nan"))  # (row, col) std of the centre from the last step's normal equations, px
    angular: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # angular sampling of the inner bins (RadialProfiler.radius_vector)


def coarse_centre(binned: np.ndarray, block_px: int = 4, background: float = 0.0) -> tuple[float, float] | None:
    """First estimate (row, col) in full-resolution pixels of a radially symmetric bead, from a block-binned image.

    binned: the image binned in blocks of block_px x block_px pixels (Tracker
    uses 4 x 4); g = binned - background is the bead's departure from its
    background. A point-symmetric pattern g about c has its autoconvolution
    (g * g)(s) = sum_p g(p) g(s - p) largest at s = 2 c (Cauchy-Schwarz),
    whatever the rings look like, so the peak of the autoconvolution (one
    zero-padded real FFT and its inverse, OpenCV's DFT), refined by a parabola
    through its neighbours, gives c to a fraction of a block anywhere in the
    ROI: the capture range is the whole ROI, with no model and no threshold.
    Before it, g is tapered by (1 - (d / R)^2)+, d the distance from the ROI
    centre and R the half width of the ROI, so that a second bead or debris
    near the ROI corners cannot pull the peak (the cross term of two beads
    peaks at their midpoint). None when g is all zero. The loops before and
    after the FFT are compiled (radial_kernels.tapered_padded,
    autoconvolution_peak).
    """
    g = np.asarray(binned, dtype=np.float32)
    rows, cols = g.shape
    padded = radial_kernels.tapered_padded(g, float(background))
    spectrum = cv2.dft(padded, nonzeroRows=rows)  # OpenCV's real FFT (packed spectrum): a quarter of numpy's time at 64 x 64
    auto = cv2.idft(cv2.mulSpectrums(spectrum, spectrum, 0), flags=cv2.DFT_REAL_OUTPUT)
    found, row, col = radial_kernels.autoconvolution_peak(auto, 2 * rows - 1, 2 * cols - 1, int(block_px))
    return (row, col) if found else None


def _window(centre: np.ndarray, half_width_px: float, rows: int, cols: int) -> tuple[int, int, int, int]:
    """(first row, end row, first column, end column) of the pixels within half_width_px of centre, inside the ROI."""
    r, c, w = float(centre[0]), float(centre[1]), float(half_width_px)
    return max(int(r - w), 0), min(int(r + w) + 1, rows), max(int(c - w), 0), min(int(c + w) + 1, cols)


def refine_symmetric(
    image_e: np.ndarray,
    profiler: RadialProfiler,
    start_rc: tuple,
    extra_variance_e2: float,
    max_iterations: int = 8,
    tolerance_px: float = 2e-3,
    first_window_px: float | None = None,
    window_px: float | None = None,
    cycle_tolerance_px: float = 0.02,
    robust_k: float | None = 4.0,
    clip_sigma: float | None = CLIP_SIGMA,
    angular_orders: tuple = (),
    angular_bins: int = 0,
    radial_terms: int = 0,
) -> SymmetricFit:
    """Gauss-Newton refinement of the centre; image_e is the flattened frame in photoelectrons.

    Each step takes the image's radial profile about the current centre as the
    model (its interpolated value and slope at every pixel, weights 1 / (model
    + extra variance)) and solves the 2 x 2 normal equations for the centre.

    window_px: every step uses only the pixels within this many of the
    current centre (a square window, clipped to the ROI): the inner rings hold
    most of the lateral information at a fraction of the cost. None: the whole
    ROI. first_window_px: the first step only uses this window (the others
    window_px). The profile returned (the radius vector for the z match) is
    always taken over the whole ROI about the final centre; chi2 is the misfit
    per pixel of the last step's pixels.

    Convergence: the steps of this fixed-point iteration shrink geometrically
    (by a factor kappa of about 0.02 near focus to 0.2 at |z| = 9 um), so
    after step s_k the centre is still about |s_k| kappa / (1 - kappa) from the
    fixed point, kappa estimated as |s_k| / |s_k-1|. The fit has converged when
    that estimate, or the step itself, is below tolerance_px (a first windowed
    step never ends the fit). Where the fixed point is not attractive (a bead
    exactly on a pixel centre: the radii of the pixels next to it have a kink
    there, and the iteration hops between two points about 0.004 px apart) the
    steps stop shrinking (kappa >= 1): once such a step is below
    cycle_tolerance_px the fit stops at the midpoint of the last two centres
    (within half a step, at most 0.01 px, of the fixed point). So the fit
    ends after at most max_iterations steps, converged unless it was still
    moving by more than cycle_tolerance_px.

    robust_k: Huber weights (a pixel whose residual exceeds robust_k noise
    stds is weighted as if its residual were robust_k stds): a hot pixel,
    a speck of dust or the edge of another bead cannot pull the centre. With
    4 stds a clean image loses nothing (0.006 % of Gaussian residuals are
    beyond). None: plain least squares. chi2 is then the Huber misfit per pixel,
    the mean of min(z^2, k |z|) (z: residual in noise stds), so that a few
    outlying pixels raise it by little.

    clip_sigma: the radius vector leaves out pixels beyond clip_sigma shot-noise
    stds of their bin's mean (RadialProfiler.radius_vector); None: all pixels.
    angular_orders, angular_bins: the angular sampling of the radius vector's
    first angular_bins bins returned with it (RadialProfiler.radius_vector), with radial_terms rows of
    their radial-offset sampling.

    The model derivative with respect to the centre is -q (pixel - centre),
    q = slope / r, so the normal equations need sums of w q^2 dy^2, w q^2 dy dx,
    ... over the window's pixels: one compiled pass (radial_kernels.symmetric_step),
    after the one that builds the profile.
    """
    rows, cols = profiler.roi_px
    image_2d = np.asarray(image_e).reshape(rows, cols)
    h, n_bins = profiler.bin_width_px, profiler.n_bins
    k = 0.0 if robust_k is None else float(robust_k)
    centre_r, centre_c = float(start_rc[0]), float(start_rc[1])
    converged, iterations, previous_step = False, 0, math.inf
    step_row = step_col = 0.0
    sigma_rc = (float("nan"), float("nan"))
    misfit, pixels = float("nan"), 1
    for iterations in range(1, max_iterations + 1):
        first = iterations == 1 and first_window_px is not None
        half_width = first_window_px if first else window_px
        if not (math.isfinite(centre_r) and math.isfinite(centre_c)):
            break
        window = (0, rows, 0, cols) if half_width is None else _window((centre_r, centre_c), half_width, rows, cols)
        if window[0] >= window[1] or window[2] >= window[3]:
            break
        a11, a12, a22, b1, b2, misfit, pixels = radial_kernels.symmetric_step(
            image_2d, *window, centre_r, centre_c, h, n_bins, float(extra_variance_e2), k)
        det = a11 * a22 - a12 * a12
        if not (math.isfinite(det) and det > 0):
            break
        sigma_rc = (math.sqrt(a22 / det), math.sqrt(a11 / det))  # the inverse of the information matrix
        new_row, new_col = -(a22 * b1 - a12 * b2) / det, -(a11 * b2 - a12 * b1) / det
        if not (math.isfinite(new_row) and math.isfinite(new_col)):
            break
        step_row, step_col = min(max(new_row, -2.0), 2.0), min(max(new_col, -2.0), 2.0)  # trust region while far from the centre
        centre_r, centre_c = centre_r + step_row, centre_c + step_col
        step = max(abs(step_row), abs(step_col))
        kappa = step / previous_step  # 0 on the first iteration: no estimate yet
        if not first and (step < tolerance_px or (0 < kappa < 1 and step * kappa / (1 - kappa) < tolerance_px)):
            converged = True
            break
        if not first and kappa >= 1 and step < cycle_tolerance_px:  # a limit cycle about the fixed point
            centre_r, centre_c = centre_r - 0.5 * step_row, centre_c - 0.5 * step_col
            converged = True
            break
        previous_step = step
    # chi2: the misfit per pixel of the last step's pixels (with robust_k the Huber misfit, min(z^2, k |z|) per pixel)
    chi2 = float(misfit) / pixels if iterations else float("nan")
    if not converged and max(abs(step_row), abs(step_col)) < cycle_tolerance_px and iterations == max_iterations:
        centre_r, centre_c = centre_r - 0.5 * step_row, centre_c - 0.5 * step_col  # still hopping by a hundredth of a pixel at the end: the midpoint
        converged = True
    if math.isfinite(centre_r) and math.isfinite(centre_c):
        profile, counts, angular = profiler.radius_vector(image_2d, (centre_r, centre_c), clip_sigma, extra_variance_e2,
                                                          angular_orders, angular_bins, radial_terms)
    else:
        profile, counts = np.zeros(profiler.n_bins), np.zeros(profiler.n_bins)
        angular = np.zeros((2 * len(angular_orders) + radial_terms, angular_bins))
    return SymmetricFit((centre_r, centre_c), profile, counts, chi2, iterations, converged, sigma_rc, angular)
