"""The calibrated axial model and the least-squares z match (paper Sec. III-A, III-B, Fig. 3).

Calibration gives one low-noise radius vector per stage z (200 nm steps, the
average of 100 frames). A cubic spline along z per radius bin makes the
continuous model S(r_b; z). A measured radius vector p (photoelectrons) with
bin counts n_b is matched by weighted least squares
    min_{A, z}  sum_b w_b (p_b - A S_b(z))^2,   w_b = n_b / (p_b + sigma^2),
A absorbing illumination drift: a grid search over the calibration knots (A
solved in closed form per knot), then Gauss-Newton on (A, z) along the spline
(sub-sample refinement) until a z step is below tolerance_m (the steps shrink
15- to 50-fold per iteration: 3-4 iterations from the best knot). z is
confined to the calibrated range; a minimum on its boundary is reported as out
of range, never as a z.

Speed (docs/tracking.md "Latency"): everything per frame works on the valid
bins only, with the knots' profiles, their squares and the spline
coefficients of every segment precomputed as contiguous arrays; bins with too
few pixels in this frame get weight 0 instead of being cut out. One spline
evaluation (value and slope of every bin) is one small matrix product.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass
import json
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

FORMAT_VERSION = 1


@dataclass(frozen=True)
class ZMatch:
    """Outcome of one z match."""

    z_m: float  # NaN unless in_range
    scale: float  # A, brightness relative to the calibration
    chi2: float  # weighted residual per degree of freedom (about 1 when the model fits)
    in_range: bool


class ZModel:
    """Spline model of the radius vector along z; immutable after construction."""

    def __init__(
        self,
        z_m,
        profiles_e,
        valid,
        bin_width_px: float,
        pixel_size_m: float,
        roi_px: tuple,
        newton_iterations: int = 6,
        tolerance_m: float = 1e-10,
    ) -> None:
        z = np.asarray(z_m, dtype=float)
        profiles = np.asarray(profiles_e, dtype=float)
        valid = np.asarray(valid, dtype=bool)
        if z.ndim != 1 or z.size < 4 or not np.all(np.isfinite(z)) or np.any(np.diff(z) <= 0):
            raise ValueError("z model: z_m must be at least 4 finite, strictly increasing values")
        if profiles.ndim != 2 or profiles.shape[0] != z.size or valid.shape != (profiles.shape[1],):
            raise ValueError(f"z model: profiles {profiles.shape} / valid {valid.shape} do not match {z.size} z values")
        if valid.sum() < 8 or not np.all(np.isfinite(profiles[:, valid])) or np.any(profiles[:, valid] <= 0):
            raise ValueError("z model: need >= 8 valid bins with finite, positive calibration values")
        if not (np.isfinite(bin_width_px) and bin_width_px > 0 and np.isfinite(pixel_size_m) and pixel_size_m > 0):
            raise ValueError("z model: bin_width_px and pixel_size_m must be positive")
        self.z_m, self.profiles_e, self.valid = z, profiles, valid
        self.bin_width_px, self.pixel_size_m = float(bin_width_px), float(pixel_size_m)
        self.roi_px = (int(roi_px[0]), int(roi_px[1]))
        self.newton_iterations = int(newton_iterations)
        self.tolerance_m = float(tolerance_m)  # a last step of 0.1 nm leaves under 0.01 nm, 1/70 of the best axial CRB
        self._spacing = float(np.diff(z).min())
        self._knot_list = z.tolist()
        self._bins = np.flatnonzero(valid)
        self._knots = np.ascontiguousarray(profiles[:, valid])  # (K, V): calibration radius vectors on the V valid bins
        self._knots_squared = self._knots**2
        # Cubic per segment k on [z_k, z_k+1]: S = c0 t^3 + c1 t^2 + c2 t + c3, t = z - z_k.
        self._coefficients = np.ascontiguousarray(
            CubicSpline(z, self._knots, axis=0, bc_type="not-a-knot").c.transpose(1, 0, 2))  # (K - 1, 4, V)

    @property
    def range_m(self) -> tuple[float, float]:
        return float(self.z_m[0]), float(self.z_m[-1])

    def evaluate(self, z: float) -> tuple[np.ndarray, np.ndarray]:
        """S(z) and dS/dz on the valid bins (those of np.flatnonzero(valid))."""
        k = min(max(bisect.bisect_right(self._knot_list, z) - 1, 0), len(self._knot_list) - 2)  # segment
        t = z - self._knot_list[k]
        powers = np.array([[t**3, t * t, t, 1.0], [3 * t * t, 2 * t, 1.0, 0.0]])  # value, d/dz
        s, ds = powers @ self._coefficients[k]
        return s, ds

    def match(self, profile_e: np.ndarray, counts: np.ndarray, extra_variance_e2: float) -> ZMatch:
        """Weighted least-squares z of one radius vector (same bins as the model)."""
        if profile_e.shape != self.valid.shape:
            return ZMatch(float("nan"), float("nan"), float("inf"), False)
        p, n_b = profile_e[self._bins], counts[self._bins]
        use = n_b > 0.5  # bins with under half a pixel in this frame are left out (weight 0)
        n = int(np.count_nonzero(use))
        if n < 8:
            return ZMatch(float("nan"), float("nan"), float("inf"), False)
        w = np.where(use, n_b / (np.maximum(p, 0.0) + extra_variance_e2), 0.0)
        wp = w * p
        num = self._knots @ wp
        den = self._knots_squared @ w
        cost = wp @ p - num * num / den
        k = int(np.argmin(cost))
        z, scale = float(self.z_m[k]), float(num[k] / den[k])
        lo, hi = self.range_m
        spacing = self._spacing
        for _ in range(self.newton_iterations):
            s, ds = self.evaluate(z)
            r = p - scale * s
            jacobian = np.array([s, scale * ds])  # d model / d (A, z)
            jw = jacobian * w
            (a11, a12), (_, a22) = jw @ jacobian.T
            b1, b2 = jw @ r
            det = a11 * a22 - a12 * a12
            if not (np.isfinite(det) and det > 0):
                break
            d_scale, d_z = (a22 * b1 - a12 * b2) / det, (a11 * b2 - a12 * b1) / det
            d_z = float(min(max(d_z, -spacing), spacing))
            scale += float(d_scale)
            z_new = min(max(z + d_z, lo), hi)
            done = abs(z_new - z) < self.tolerance_m
            z = z_new
            if done:
                break
        s, _ = self.evaluate(z)
        residual = p - scale * s
        chi2 = float(residual * w @ residual / max(n - 2, 1))
        edge = 1e-3 * spacing
        in_range = bool(lo + edge < z < hi - edge and np.isfinite(z) and np.isfinite(scale) and scale > 0)
        return ZMatch(z if in_range else float("nan"), scale, chi2, in_range)

    def save(self, path, metadata: dict | None = None) -> None:
        """Write the model as .npz (format version, knots, profiles, bins, geometry, optional JSON metadata)."""
        extra = {"metadata_json": np.array(json.dumps(metadata, sort_keys=True, default=str))} if metadata else {}
        np.savez(
            Path(path),
            **extra,
            format_version=FORMAT_VERSION,
            z_m=self.z_m,
            profiles_e=self.profiles_e,
            valid=self.valid,
            bin_width_px=self.bin_width_px,
            pixel_size_m=self.pixel_size_m,
            roi_px=np.array(self.roi_px),
        )

    @classmethod
    def load(cls, path) -> "ZModel":
        """Read a model written by save(); any corrupt or inconsistent file raises ValueError."""
        try:
            with np.load(Path(path), allow_pickle=False) as data:
                fields = {key: data[key] for key in data.files}
        except Exception as exc:  # zip, header or value errors from a damaged file
            raise ValueError(f"z model {path}: cannot read ({exc})") from exc
        required = ("format_version", "z_m", "profiles_e", "valid", "bin_width_px", "pixel_size_m", "roi_px")
        missing = [key for key in required if key not in fields]
        if missing:
            raise ValueError(f"z model {path}: missing fields {missing}")
        if int(fields["format_version"]) != FORMAT_VERSION:
            raise ValueError(f"z model {path}: format version {int(fields['format_version'])}, expected {FORMAT_VERSION}")
        roi = fields["roi_px"]
        if roi.shape != (2,):
            raise ValueError(f"z model {path}: roi_px must have two entries")
        try:
            return cls(fields["z_m"], fields["profiles_e"], fields["valid"], float(fields["bin_width_px"]),
                       float(fields["pixel_size_m"]), (int(roi[0]), int(roi[1])))
        except ValueError as exc:
            raise ValueError(f"z model {path}: {exc}") from exc


def read_metadata(path) -> dict:
    """The metadata saved with a z model ({} when there is none)."""
    with np.load(Path(path), allow_pickle=False) as data:
        return json.loads(str(data["metadata_json"])) if "metadata_json" in data.files else {}
