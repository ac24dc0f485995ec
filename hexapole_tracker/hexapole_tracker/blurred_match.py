"""The z match of a motion-blurred bead: the radius vector of a bead that moved during the exposure.

A bead that moves during the exposure is the average of its image along its path. For a path whose weight is
symmetric about its centre (the centre the lateral fit finds) with covariance Sigma (px^2), a Taylor expansion of
the image to second order in the displacement gives

    I_blurred(r) = I(r) + 1/2 sum_ij Sigma_ij d_i d_j I(r) + O(|b|^4),

and its angular mean, the radius vector the z match reads, is

    S_blurred(r; z) = S(r; z) + beta lap S(r; z),   lap S = S'' + S' / r,   beta = tr(Sigma) / 4   (1)

whatever the path's shape: beta = b^2 / 16 for two exposures b apart (the simulator's two sub-steps per frame),
L^2 / 48 for a uniform streak of length L (a real camera's continuous exposure), and beta grows with the
Brownian spread within the exposure too. Without the term the blur reads as a mismatch: a bead at 50 um/s (125 nm
between the simulator's two sub-steps, 1.25 px at 100 nm per pixel) fails the z model's chi2 threshold at the focus,
and the loop then loses every frame of a fast correction.

The image itself keeps, besides (1), the anisotropic part of the blur: for a path along a line at angle theta,
beta (S'' - S'/r) cos 2(phi - theta) (2), which the lateral fit's symmetric model leaves in its misfit: two
exposures 250 nm apart raise the lateral chi2 at the focus from 1.0 to about 4. `lateral_chi2_blurred` fits the
two amplitudes of (2) (cos 2 phi, sin 2 phi) to the symmetric fit's normalised residual over the fit's window,
with S', S'' of the fit's own radius vector (Savitzky-Golay, BLUR_SMOOTHING_BINS), and returns the misfit per
pixel after it, with the symmetric fit's Huber limit; the tracker uses it for a frame whose symmetric misfit
fails the lateral threshold. A second bead, dust or a defect is not of the form (2) and stays in the misfit.

`match_blurred` fits (1) by weighted least squares, min over (A, B >= 0, z) of sum_b w_b (p_b - A S_b(z) - B
lap S_b(z))^2 with the z match's weights (z_model._match: w_b = n_b / (p_b + sigma^2)), A and B in closed form for
each z and z by a bounded scalar search about the plain match's z; the misfit is taken against the shot noise plus
the calibrated spread as in the plain match, per degree of freedom of three parameters. The tracker calls it only
for a frame whose plain match fails its threshold (a static bead almost never does), so the precision of a bead at
rest is the plain match's. beta = B / A is reported in px^2; the second-order model holds to about 150 nm of
two-point blur at 100 nm per pixel (docs/tracking.md, "Motion blur").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.signal import savgol_filter

from .centroid import SymmetricFit
from .radial_kernels import symmetric_image
from .z_model import EDGE_SIGMAS, ZModel

MAX_BLUR_PX2 = 1.0
"""Largest beta = tr(Sigma) / 4 accepted (px^2): two exposures 4 px apart, a 7 px streak; beyond, the second-order
model (1) no longer describes the image and the frame stays LOST."""
SEARCH_KNOTS = 3.0
"""The z search spans this many knot spacings either side of the plain match's z."""
BLUR_SMOOTHING_BINS = 9
"""Savitzky-Golay window (radius bins, cubic) for S' and S'' of a frame's radius vector in (2): 2.25 px at 0.25 px bins."""


@dataclass(frozen=True)
class BlurredMatch:
    z_m: float  # NaN unless in_range
    scale: float  # A
    blur_px2: float  # beta = B / A = tr(Sigma) / 4, px^2
    chi2: float  # misfit per degree of freedom (n - 3)
    in_range: bool
    sigma_z_m: float = float("nan")  # std of z from the normal equations of (A, B, z)


def laplacian(values: np.ndarray, radii_px: np.ndarray) -> np.ndarray:
    """lap S = S'' + S' / r of a radius vector on increasing radii (px), by central differences (one-sided at the ends)."""
    first = np.gradient(values, radii_px)
    return np.gradient(first, radii_px) + first / np.maximum(radii_px, radii_px[1] - radii_px[0])


def match_blurred(model: ZModel, profile_e: np.ndarray, counts: np.ndarray, extra_variance_e2: float,
                  angular: np.ndarray | None, z_start_m: float) -> BlurredMatch:
    """The z of a blurred bead's radius vector (profile_e, counts on the model's bins) by the fit of (1) (module doc)."""
    bins = model.valid_bins
    radii = bins * model.bin_width_px
    p = np.asarray(profile_e, dtype=float)[bins]
    n_b = np.asarray(counts, dtype=float)[bins]
    use = n_b > 0.5
    n = int(np.count_nonzero(use))
    failed = BlurredMatch(float("nan"), float("nan"), float("nan"), float("inf"), False)
    if n < 8 or not np.isfinite(z_start_m):
        return failed
    shot = (np.maximum(p, 0.0) + extra_variance_e2) / np.maximum(n_b, 0.5)
    w = np.where(use, 1.0 / shot, 0.0)

    def fit(z: float):
        """(cost, A, B, S, dS/dz, lap S, residual) at z."""
        s, ds = model.evaluate(z, angular)
        basis = np.stack([s, laplacian(s, radii)])
        normal = (basis * w) @ basis.T
        rhs = basis @ (w * p)
        try:
            a, b = np.linalg.solve(normal, rhs)
        except np.linalg.LinAlgError:
            return np.inf, np.nan, 0.0, s, ds, basis[1], p
        if not 0.0 <= b <= MAX_BLUR_PX2 * a:  # the blur at a bound: A alone, or B at its limit
            b = min(max(b, 0.0), MAX_BLUR_PX2 * max(a, 0.0))
            a = (rhs[0] - normal[0, 1] * b) / normal[0, 0]
        residual = p - a * basis[0] - b * basis[1]
        return float(np.dot(w * residual, residual)), a, b, s, ds, basis[1], residual

    lo, hi = model.range_m
    spacing = model.knot_spacing_m
    low, high = max(lo, z_start_m - SEARCH_KNOTS * spacing), min(hi, z_start_m + SEARCH_KNOTS * spacing)
    if not low < high:
        return failed
    best = minimize_scalar(lambda z: fit(z)[0], bounds=(low, high), method="bounded", options={"xatol": 1e-11})
    z = float(best.x)
    cost, a, b, s, ds, lap_s, residual = fit(z)
    if not (np.isfinite(cost) and np.isfinite(a) and a > 0):
        return failed
    spread = model.spread_e2(z)  # misfit against the shot noise plus the calibration's spread, as the plain match
    misfit_w = w if spread is None else np.where(use, 1.0 / (shot + spread), 0.0)
    chi2 = float(np.dot(misfit_w * residual, residual) / max(n - 3, 1))
    jacobian = np.stack([s, lap_s, a * ds + b * laplacian(ds, radii)])
    try:
        sigma_z = float(np.sqrt(np.linalg.inv((jacobian * w) @ jacobian.T)[2, 2]))
    except np.linalg.LinAlgError:
        sigma_z = float("nan")
    edge = max(1e-3 * spacing, EDGE_SIGMAS * sigma_z if np.isfinite(sigma_z) else 0.0)
    in_range = bool(lo + edge < z < hi - edge)
    return BlurredMatch(z if in_range else float("nan"), float(a), float(b / a), chi2, in_range, sigma_z)


def lateral_chi2_blurred(image_e: np.ndarray, fit: SymmetricFit, bin_width_px: float, window_px: float, extra_variance_e2: float,
                         robust_k: float = 4.0) -> tuple[float, float]:
    """(misfit per pixel, amplitude px^2) of the symmetric fit's residual over the window_px half-width about its centre
    after the anisotropic blur term (2) (module doc) is fitted out; NaN pixels (masked) are left out. The misfit is the
    symmetric fit's: the mean of min(z^2, robust_k |z|), z the residual in noise stds."""
    rows, cols = image_e.shape
    centre_r, centre_c = fit.centre_rc
    r0, r1 = max(int(centre_r - window_px), 0), min(int(centre_r + window_px) + 1, rows)
    c0, c1 = max(int(centre_c - window_px), 0), min(int(centre_c + window_px) + 1, cols)
    if r0 >= r1 or c0 >= c1:
        return float("nan"), float("nan")
    counts = np.asarray(fit.counts, dtype=float)
    profile = np.asarray(fit.profile, dtype=float)
    filled = np.where(counts > 0, profile, np.interp(np.arange(profile.size), np.flatnonzero(counts > 0), profile[counts > 0]))
    h = float(bin_width_px)
    first = savgol_filter(filled, BLUR_SMOOTHING_BINS, 3, deriv=1, delta=h)
    second = savgol_filter(filled, BLUR_SMOOTHING_BINS, 3, deriv=2, delta=h)
    radii_bins = np.arange(profile.size) * h
    anisotropic = second - first / np.maximum(radii_bins, h)  # S'' - S'/r per bin, e- / px^2
    model = symmetric_image(r1 - r0, c1 - c0, centre_r - r0, centre_c - c0, h, profile, counts)
    dy = (np.arange(r0, r1) - centre_r)[:, None]
    dx = (np.arange(c0, c1) - centre_c)[None, :]
    r = np.hypot(dy, dx)
    shape = np.interp(r, radii_bins, anisotropic)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos2 = np.where(r > 0, (dx * dx - dy * dy) / (r * r), 0.0)
        sin2 = np.where(r > 0, 2 * dx * dy / (r * r), 0.0)
    std = np.sqrt(np.maximum(model, 0.0) + extra_variance_e2)
    block = image_e[r0:r1, c0:c1]
    use = np.isfinite(block)
    z = ((block - model) / std)[use]
    basis = np.stack([(shape * cos2 / std)[use], (shape * sin2 / std)[use]])
    try:
        amplitudes = np.linalg.solve(basis @ basis.T, basis @ z)
    except np.linalg.LinAlgError:
        return float("nan"), float("nan")
    z = np.abs(z - amplitudes @ basis)
    misfit = np.where(z <= robust_k, z * z, robust_k * z)
    return float(misfit.mean()), float(np.hypot(*amplitudes))
