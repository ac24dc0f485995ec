"""Precomputed pixel-averaged radial intensity of the bead over (z, r): the fast path of the simulated camera.

The reference renderer (BeadCamera.expected_image_supersampled_e) evaluates the
optics' I(r; z) (hexapole_sim.optics, two Hankel transforms per z) and averages
it over s x s point samples of every pixel, at every sub-step: about 4 ms per
128 px frame. Both steps are precomputed here, once per optics, pixel size and
supersampling:

  - Pixel average. The s x s samples of a pixel sit at offsets d_j from its
    centre. For a radially symmetric I, the average over the samples of a pixel
    at distance R from the bead depends on R and on the direction of R; its mean
    over the direction is
        P(R; z) = (1 / s^2) sum_j (1 / 2 pi) int I(|R + d_j(phi)|; z) dphi,
    which needs only |d_j| (three distinct values for s = 3). The direction-
    dependent remainder is of 4th order in (pixel / ring period): below 1e-4 of
    the background here (the test compares the two renderers).
  - z. P is tabulated at z knots (200 nm apart by default, over +-16 um) and
    interpolated by a cubic spline along z: the intensity's axial frequencies are
    below (n - sqrt(n^2 - NA^2)) / lambda = 0.33 cycles/um, so the spline's error
    is of order (2 pi 0.33 um^-1 200 nm)^4 / 384, about 1e-5.

A frame is then one spline evaluation per sub-step (a few thousand radii) and a
linear interpolation of P at every pixel's distance from the bead: about 16 k
look-ups instead of 147 k samples and two matrix products.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline

from .optics import BeadOptics

ANGLES = 12  # directions of the angular mean (a periodic, smooth integrand: the trapezoid rule converges geometrically)


class PixelProfileTable:
    """P(R; z) of pixels of pixel_size_m sampled s x s, as cubic-spline coefficients along z on the optics' radial grid."""

    def __init__(self, optics: BeadOptics, pixel_size_m: float, supersampling: int, half_range_m: float = 16e-6,
                 knot_spacing_m: float = 200e-9) -> None:
        if not (pixel_size_m > 0 and supersampling >= 1 and half_range_m > 0 and knot_spacing_m > 0):
            raise ValueError("pixel_size_m, supersampling, half_range_m and knot_spacing_m must be positive")
        radii = optics.radii_m
        self.radial_step_m = step = float(radii[1] - radii[0])
        if not np.allclose(np.diff(radii), step, rtol=1e-9, atol=0.0):
            raise ValueError("the optics' radial grid must be uniform")
        self.first_radius_steps = float(radii[0] / step)
        count = int(round(2 * half_range_m / knot_spacing_m)) + 1
        self.z_knots_m = np.linspace(-half_range_m, half_range_m, count)
        self.knot_spacing_m = float(self.z_knots_m[1] - self.z_knots_m[0])
        intensity = optics.intensity(self.z_knots_m)  # (K, n_r)
        # Distinct sample offsets |d_j| of the s x s grid and their multiplicities.
        sub = ((np.arange(supersampling) + 0.5) / supersampling - 0.5) * pixel_size_m
        offsets, weights = np.unique(np.round(np.hypot(sub[:, None], sub[None, :]).ravel(), 15), return_counts=True)
        phi = 2 * np.pi * np.arange(ANGLES) / ANGLES
        averaged = np.zeros_like(intensity)
        for d, w in zip(offsets, weights):
            # r(R, phi) = |R + d e^{i phi}| in radial steps, minus the first radius: indices into each profile
            r = np.sqrt(radii[:, None] ** 2 + d**2 + 2 * radii[:, None] * d * np.cos(phi)[None, :]) / step - self.first_radius_steps
            r = np.clip(r, 0.0, radii.size - 1)
            lower = np.minimum(np.floor(r).astype(np.intp), radii.size - 2)
            frac = r - lower
            for k in range(intensity.shape[0]):
                profile = intensity[k]
                values = profile[lower] * (1 - frac) + profile[lower + 1] * frac
                averaged[k] += w * values.mean(axis=1)
        averaged /= supersampling**2
        spline = CubicSpline(self.z_knots_m, averaged, axis=0)
        self._coefficients = np.ascontiguousarray(spline.c)  # (4, K - 1, n_r): c0 t^3 + c1 t^2 + c2 t + c3
        self.n_radii = radii.size

    @property
    def range_m(self) -> tuple[float, float]:
        return float(self.z_knots_m[0]), float(self.z_knots_m[-1])

    def covers(self, z_m) -> bool:
        z = np.asarray(z_m, dtype=float)
        lo, hi = self.range_m
        return bool(np.all((z >= lo) & (z <= hi)))

    def profile(self, z_m: float, n_radii: int | None = None) -> np.ndarray:
        """P(r; z) on the first n_radii radii of the optics' grid (relative to the background); z within range_m."""
        n = self.n_radii if n_radii is None else min(int(n_radii), self.n_radii)
        k = min(int((z_m - self.z_knots_m[0]) / self.knot_spacing_m), self.z_knots_m.size - 2)
        k = max(k, 0)
        t = z_m - self.z_knots_m[k]
        c = self._coefficients[:, k, :n]
        return ((c[0] * t + c[1]) * t + c[2]) * t + c[3]


_TABLES: dict = {}


def pixel_profile_table(optics: BeadOptics, pixel_size_m: float, supersampling: int, half_range_m: float = 16e-6) -> PixelProfileTable:
    """The table of these optics, built once per process (about 1 s) and shared by every camera.

    Plain BeadOptics are identified by their (frozen) config, so every camera of the default optics
    shares one table; any other optics object (a subclass with its own intensity) by itself.
    """
    key = (optics.config if type(optics) is BeadOptics else optics, float(pixel_size_m), int(supersampling), float(half_range_m))
    if key not in _TABLES:
        if len(_TABLES) >= 8:
            _TABLES.pop(next(iter(_TABLES)))
        _TABLES[key] = PixelProfileTable(optics, pixel_size_m, supersampling, half_range_m)
    return _TABLES[key]
