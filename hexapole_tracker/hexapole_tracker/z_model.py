"""The calibrated axial model and the least-squares z match (paper Sec. III-A, III-B, Fig. 3).

Calibration gives one low-noise radius vector per stage z (200 nm steps, the
average of 100 frames). A cubic spline along z per radius bin makes the
continuous model S(r_b; z). A measured radius vector p (photoelectrons) with
bin counts n_b is matched by weighted least squares
    min_{A, z}  sum_b w_b (p_b - A S_b(z))^2,   w_b = n_b / (p_b + sigma^2),
A absorbing illumination drift: a grid search over the calibration knots (A
solved in closed form per knot), then Gauss-Newton on (A, z) along the spline
(sub-sample refinement) until a z step is below tolerance_m (the steps shrink
15- to 50-fold per iteration: 1-3 iterations from the vertex of the parabola
through the three best knots). z is
confined to the calibrated range; a minimum on its boundary (or within 3 of the
match's own z standard deviations of it, EDGE_SIGMAS) is reported as out
of range, never as a z.

Speed (docs/tracking.md "Latency"): everything per frame works on the valid
bins only, with the knots' profiles, their squares and the spline
coefficients of every segment precomputed as contiguous arrays; bins with too
few pixels in this frame get weight 0 instead of being cut out. The whole
match of a frame is one compiled call (numba, _match: the weights, the grid
search as two matrix-vector products, the Gauss-Newton steps _newton_z, the
robust passes and the misfit), about 25 numpy calls of 1-3 us each fewer.

Acceptance thresholds (format version 2): the calibration measures, per knot,
the residuals of its own frames (the lateral misfit per pixel of the
symmetric fit, which holds any non-radial structure of the microscope's
images, and the z misfit per bin of their radius vectors against the model)
and stores them with the thresholds it derives from them
(hexapole_tracker.calibration.acceptance_thresholds). `thresholds_at(z)`
gives a frame's limits at its z. It also stores the spread of the calibration
frames' radius vectors per bin beyond their shot noise (`bin_variance_e2`):
the misfit chi2 of a match is taken against the shot noise plus that spread
at the matched z, so bins that move with the bead's sub-pixel phase or hold
non-radial structure do not make a good frame look bad; the fit's weights stay
the shot noise's (precision unchanged). Optional fields of version 2: the
angular structure of the inner bins (`angular_orders`, `angular_e`: the
profiles are then those of a uniform sampling of the directions and a
frame's match adds the amplitudes times its own sampling of them,
calibration.angular_amplitudes) and the masking threshold the calibration
chose (`mask_sigma`, non_radial_mask), and the sensor's flat field the calibration measured
(`flat_field_gain`, `flat_field_origin_px`, `flat_field_frames`, flat_field.py); a file without them has none (a flat
field of 1). Version
1 files (no thresholds, and radius vectors by linear splat) are refused with
the reason; recalibrate.
"""

from __future__ import annotations

from dataclasses import dataclass
import json
from pathlib import Path

import numpy as np
from numba import njit
from scipy.interpolate import CubicSpline

from .flat_field import FlatField

FORMAT_VERSION = 2
LEGACY_MAX_LATERAL_CHI2 = 2.0
"""The fixed limits of format version 1 (tuned to the project's radially symmetric renderer): the default of a ZModel built
without measured thresholds (z_model_from_vectors before acceptance_thresholds)."""
LEGACY_MAX_Z_CHI2 = 12.0
SPREAD_WEIGHT_RATIO = 3.0
"""A bin whose calibrated spread exceeds this many times a frame's shot-noise variance gets weight 1 / (shot + spread) in the
z fit (structure that is not radial: rings modulated in angle, astigmatism, dust); below, 1 / shot (the plain bead's
sub-pixel-phase spread stays weighted by the shot noise alone, which keeps its precision at the Cramer-Rao bound)."""
ROBUST_K = 4.0
"""The z match's Huber limit: a bin whose residual after the fit exceeds this many stds of its shot noise is down-weighted
to count as this many, and the fit repeated from there (at most ROBUST_PASSES times). 4 stds leave a frame that the model
fits alone (6e-5 of Gaussian residuals are beyond), like the lateral fit's robust_k."""
ROBUST_PASSES = 2
EDGE_SIGMAS = 3.0
"""A match within this many of its own z standard deviations of either end of the calibrated range is OUT_OF_RANGE."""
RESIDUAL_STATISTICS = ("lateral_chi2_median", "lateral_chi2_max", "z_chi2_median", "z_chi2_max", "frames")
"""Per-knot residual statistics of the calibration frames stored in the file (arrays of the knots' length)."""


@dataclass(frozen=True)
class ZMatch:
    """Outcome of one z match."""

    z_m: float  # NaN unless in_range
    scale: float  # A, brightness relative to the calibration
    chi2: float  # weighted residual per degree of freedom (about 1 when the model fits)
    in_range: bool
    sigma_z_m: float = float("nan")  # std of z from the last Gauss-Newton step's normal equations (A free)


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
        tolerance_m: float = 5e-10,
        max_lateral_chi2=None,
        max_z_chi2=None,
        residual_statistics: dict | None = None,
        bin_variance_e2=None,
        angular_orders: tuple = (),
        angular_e=None,
        mask_sigma: float = 0.0,
        radial_terms: int = 0,
        flat_field: FlatField | None = None,
    ) -> None:
        """max_lateral_chi2, max_z_chi2: acceptance thresholds per knot (arrays like z_m) or one number for
        all; None: the fixed limits of format 1. residual_statistics: RESIDUAL_STATISTICS arrays measured by the
        calibration. bin_variance_e2 (knots, bins): variance of a frame's radius vector per bin beyond its shot
        noise (the spread between calibration frames: sub-pixel phase, non-radial structure; and the model's own
        noise), added to the shot noise in the misfit (chi2) of the z match, not in its weights; None: none.
        angular_orders, angular_e (knots, 2 len(angular_orders), inner bins): the angular structure of the bead's
        image in the first inner bins, the amplitudes (e-) of cos n t and sin n t per order n (calibration.py,
        docs/tracking.md "Angular structure"); profiles_e are then the radius vectors of a uniform sampling of the
        directions, and a frame's match adds the amplitudes times its own sampling of them. None: no angular structure.
        mask_sigma: the threshold of non_radial_mask the calibration chose (0: its frames did not need it).
        radial_terms: angular_e's last radial_terms rows are the amplitudes of the pixels' radial offsets from their bin's
        centre (RadialProfiler.radius_vector; docs/tracking.md "Sub-pixel radial sampling"), after the angular orders'.
        flat_field: the sensor's flat field the calibration measured and divided its frames by (flat_field.py), which the
        tracker divides every frame by; None: 1 (a calibration whose bead did not move laterally, files before it)."""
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
        self.tolerance_m = float(tolerance_m)  # a last step of 0.5 nm leaves about 0.02 nm (the steps shrink 15- to 50-fold), 1/30 of the best axial CRB
        self.max_lateral_chi2 = self._per_knot("max_lateral_chi2", LEGACY_MAX_LATERAL_CHI2 if max_lateral_chi2 is None else max_lateral_chi2)
        self.max_z_chi2 = self._per_knot("max_z_chi2", LEGACY_MAX_Z_CHI2 if max_z_chi2 is None else max_z_chi2)
        self.residual_statistics = {}
        for key, values in (residual_statistics or {}).items():
            if key not in RESIDUAL_STATISTICS:
                raise ValueError(f"z model: unknown residual statistic {key!r}")
            values = np.asarray(values, dtype=float)
            if values.shape != z.shape:
                raise ValueError(f"z model: residual statistic {key} has shape {values.shape}, expected {z.shape}")
            self.residual_statistics[key] = values
        if bin_variance_e2 is None:
            self.bin_variance_e2, self._bin_variance = None, None
        else:
            bv = np.asarray(bin_variance_e2, dtype=float)
            if bv.shape != profiles.shape or not np.all(np.isfinite(bv[:, valid]) & (bv[:, valid] >= 0)):
                raise ValueError(f"z model: bin_variance_e2 must be finite, >= 0 and of shape {profiles.shape}, got {bv.shape}")
            self.bin_variance_e2 = bv
            self._bin_variance = np.ascontiguousarray(bv[:, valid])
        if not (np.isfinite(mask_sigma) and mask_sigma >= 0):
            raise ValueError(f"z model: mask_sigma must be finite and >= 0, got {mask_sigma!r}")
        self.mask_sigma = float(mask_sigma)
        if flat_field is not None and flat_field.gain.shape != self.roi_px:
            raise ValueError(f"z model: flat field of {flat_field.gain.shape} px for a {self.roi_px} px ROI")
        self.flat_field = flat_field
        self.angular_orders = tuple(int(n) for n in angular_orders)
        if int(radial_terms) != radial_terms or not 0 <= radial_terms <= 2:
            raise ValueError(f"z model: radial_terms must be 0, 1 or 2, got {radial_terms!r}")
        self.radial_terms = int(radial_terms)
        if angular_e is None or not (self.angular_orders or self.radial_terms):
            self.angular_orders, self.angular_e, self.radial_terms = (), None, 0
            inner = np.zeros(0, dtype=np.intp)
            angular_knots = np.zeros((z.size, 0, 0))
        else:
            ae = np.asarray(angular_e, dtype=float)
            features = 2 * len(self.angular_orders) + self.radial_terms
            if (ae.ndim != 3 or ae.shape[0] != z.size or ae.shape[1] != features
                    or not 0 < ae.shape[2] <= valid.size or not np.all(np.isfinite(ae))):
                raise ValueError(f"z model: angular_e must be finite, of shape ({z.size}, {features}, inner bins), "
                                 f"got {ae.shape}")
            if sorted(set(self.angular_orders)) != list(self.angular_orders) or (self.angular_orders and self.angular_orders[0] < 1):
                raise ValueError(f"z model: angular_orders must be increasing positive integers, got {angular_orders!r}")
            self.angular_e = ae
            inner = np.flatnonzero(valid[: ae.shape[2]])  # the valid inner bins: the first inner.size of the valid bins
            angular_knots = ae[:, :, inner]
        self.angular_bins = 0 if self.angular_e is None else int(self.angular_e.shape[2])
        self._inner = inner
        # Cubic per segment of the angular amplitudes, (K - 1, 4, J, inner valid bins); empty without angular structure.
        self._angular_coefficients = np.ascontiguousarray(
            CubicSpline(z, angular_knots, axis=0, bc_type="not-a-knot").c.transpose(1, 0, 2, 3) if inner.size
            else np.zeros((z.size - 1, 4, angular_knots.shape[1], 0)))
        self._no_angular = np.zeros((self._angular_coefficients.shape[2], 0))
        # _match's arguments for a model without a calibrated spread (an empty array: one compiled signature either way)
        self._bin_variance_or_empty = self._bin_variance if self._bin_variance is not None else np.zeros((0, 0))
        self._spacing = float(np.diff(z).min())
        self._bins = np.flatnonzero(valid)
        self._knots = np.ascontiguousarray(profiles[:, valid])  # (K, V): calibration radius vectors on the V valid bins
        self._knots_squared = self._knots**2
        # Cubic per segment k on [z_k, z_k+1]: S = c0 t^3 + c1 t^2 + c2 t + c3, t = z - z_k.
        self._coefficients = np.ascontiguousarray(
            CubicSpline(z, self._knots, axis=0, bc_type="not-a-knot").c.transpose(1, 0, 2))  # (K - 1, 4, V)

    def _per_knot(self, name: str, values) -> np.ndarray:
        values = np.broadcast_to(np.asarray(values, dtype=float), self.z_m.shape).copy()
        if not np.all(np.isfinite(values) & (values > 0)):
            raise ValueError(f"z model: {name} must be finite and positive at every knot")
        return values

    def knot_index(self, z_m: float) -> int:
        """Index of the knot nearest to z_m (the range's ends beyond it)."""
        return int(_nearest_knot(self.z_m, float(z_m)))

    def thresholds_at(self, z_m: float) -> tuple[float, float]:
        """(max lateral chi2, max z chi2) for a frame at z_m (the nearest knot's)."""
        k = self.knot_index(z_m)
        return float(self.max_lateral_chi2[k]), float(self.max_z_chi2[k])

    @property
    def range_m(self) -> tuple[float, float]:
        return float(self.z_m[0]), float(self.z_m[-1])

    @property
    def valid_bins(self) -> np.ndarray:
        """Indices of the radius bins the model covers (those of evaluate's values)."""
        return self._bins

    @property
    def knot_spacing_m(self) -> float:
        """The smallest spacing of the calibration knots, m."""
        return self._spacing

    def spread_e2(self, z_m: float) -> np.ndarray | None:
        """The calibrated spread beyond shot noise on the valid bins at the knot nearest z_m (e^2); None without one."""
        return None if self._bin_variance is None else self._bin_variance[self.knot_index(z_m)]

    def evaluate(self, z: float, angular: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """S(z) and dS/dz on the valid bins (those of np.flatnonzero(valid)); with a frame's angular sampling
        (RadialProfiler.radius_vector, angular_orders and angular_bins of this model) the prediction for that frame."""
        return _model_at(self._coefficients, self._angular_coefficients, self._frame_angular(angular), self.z_m, float(z))

    def _frame_angular(self, angular: np.ndarray | None) -> np.ndarray:
        """A frame's angular sampling on this model's valid inner bins, (J, inner valid bins); empty when either has none."""
        if angular is None or self.angular_e is None or angular.shape != self.angular_e.shape[1:]:
            return self._no_angular
        return np.ascontiguousarray(angular[:, self._inner])

    def match(self, profile_e: np.ndarray, counts: np.ndarray, extra_variance_e2: float, weight_spread: bool = False,
              angular: np.ndarray | None = None, robust_k: float | None = ROBUST_K) -> ZMatch:
        """Weighted least-squares z of one radius vector (same bins as the model).

        angular: the frame's angular sampling of the inner bins (SymmetricFit.angular); with a model that has
        angular structure the refinement matches the prediction for that sampling (the grid search over the knots,
        which only picks the start, the uniform sampling's).

        weight_spread: bins whose calibrated spread (bin_variance_e2) exceeds SPREAD_WEIGHT_RATIO times the frame's
        shot noise are weighted by 1 / (shot + spread) instead of 1 / shot (docs/tracking.md, "Foreign images")."""
        if profile_e.shape != self.valid.shape or counts.shape != self.valid.shape:
            return ZMatch(float("nan"), float("nan"), float("inf"), False)
        lo, hi = self.range_m
        ok, z, scale, sigma_z, chi2 = _match(
            np.ascontiguousarray(profile_e, dtype=float), np.ascontiguousarray(counts, dtype=float), self._bins, self._knots,
            self._knots_squared, self.z_m, self._coefficients, self._angular_coefficients, self._frame_angular(angular),
            self._bin_variance_or_empty, bool(weight_spread and self._bin_variance is not None), float(extra_variance_e2), lo, hi,
            self._spacing, self.newton_iterations, self.tolerance_m, float(robust_k) if robust_k else 0.0,
            ROBUST_PASSES if robust_k else 0)
        if not ok:
            return ZMatch(float("nan"), float("nan"), float("inf"), False)
        # A z within EDGE_SIGMAS standard deviations of the range's end cannot be told from one just beyond it (whose
        # match can end there, inside by a nm): out of range too.
        edge = max(1e-3 * self._spacing, EDGE_SIGMAS * sigma_z if np.isfinite(sigma_z) else 0.0)
        in_range = bool(lo + edge < z < hi - edge and np.isfinite(z) and np.isfinite(scale) and scale > 0)
        return ZMatch(z if in_range else float("nan"), scale, chi2, in_range, sigma_z)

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
            max_lateral_chi2=self.max_lateral_chi2,
            max_z_chi2=self.max_z_chi2,
            **({} if self.bin_variance_e2 is None else {"bin_variance_e2": self.bin_variance_e2}),
            **({} if self.angular_e is None else {"angular_orders": np.array(self.angular_orders, dtype=np.int64), "angular_e": self.angular_e,
                                                  "radial_terms": self.radial_terms}),
            mask_sigma=self.mask_sigma,
            **({} if self.flat_field is None else {"flat_field_gain": self.flat_field.gain,
                                                   "flat_field_origin_px": np.array(self.flat_field.origin_px, dtype=np.int64),
                                                   "flat_field_frames": self.flat_field.frames}),
            **{f"residual_{key}": values for key, values in self.residual_statistics.items()},
        )

    def with_residuals(self, max_lateral_chi2=None, max_z_chi2=None, residual_statistics: dict | None = None,
                       bin_variance_e2=None) -> "ZModel":
        """The same model with other acceptance thresholds, residual statistics and bin variances (None: this model's)."""
        pick = lambda new, old: old if new is None else new  # noqa: E731
        return ZModel(self.z_m, self.profiles_e, self.valid, self.bin_width_px, self.pixel_size_m, self.roi_px,
                      self.newton_iterations, self.tolerance_m, pick(max_lateral_chi2, self.max_lateral_chi2),
                      pick(max_z_chi2, self.max_z_chi2), pick(residual_statistics, self.residual_statistics),
                      pick(bin_variance_e2, self.bin_variance_e2), self.angular_orders, self.angular_e, self.mask_sigma, self.radial_terms,
                      self.flat_field)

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
        version = int(fields["format_version"])
        if version == 1:
            raise ValueError(f"z model {path}: format version 1, made before the calibration measured its acceptance "
                             "thresholds and with another radius vector (linear splat); it cannot be migrated: make a new "
                             "one with scripts/calibrate-z (--from-stack for recorded frames)")
        if version != FORMAT_VERSION:
            raise ValueError(f"z model {path}: format version {version} is not known (this tracker reads {FORMAT_VERSION}); "
                             "make a new one with scripts/calibrate-z")
        roi = fields["roi_px"]
        if roi.shape != (2,):
            raise ValueError(f"z model {path}: roi_px must have two entries")
        missing = [key for key in ("max_lateral_chi2", "max_z_chi2") if key not in fields]
        if missing:
            raise ValueError(f"z model {path}: format version {version} without its thresholds {missing}")
        thresholds = dict(max_lateral_chi2=fields["max_lateral_chi2"], max_z_chi2=fields["max_z_chi2"],
                          residual_statistics={key[len("residual_"):]: fields[key] for key in fields if key.startswith("residual_")},
                          bin_variance_e2=fields.get("bin_variance_e2"),
                          angular_orders=tuple(int(n) for n in fields.get("angular_orders", ())), angular_e=fields.get("angular_e"),
                          mask_sigma=float(fields.get("mask_sigma", 0.0)), radial_terms=int(fields.get("radial_terms", 0)))
        try:
            if "flat_field_gain" in fields:  # optional (files before it: no flat field, 1)
                thresholds["flat_field"] = FlatField(fields["flat_field_gain"], fields.get("flat_field_origin_px", (0, 0)),
                                                     int(fields.get("flat_field_frames", 0)))
            return cls(fields["z_m"], fields["profiles_e"], fields["valid"], float(fields["bin_width_px"]),
                       float(fields["pixel_size_m"]), (int(roi[0]), int(roi[1])), **thresholds)
        except ValueError as exc:
            raise ValueError(f"z model {path}: {exc}") from exc


def read_metadata(path) -> dict:
    """The metadata saved with a z model ({} when there is none)."""
    with np.load(Path(path), allow_pickle=False) as data:
        return json.loads(str(data["metadata_json"])) if "metadata_json" in data.files else {}


@njit(cache=True, nogil=True)
def _nearest_knot(knots_z, z):
    """Index of the knot nearest to z (the range's ends beyond it; a tie goes to the lower knot)."""
    k = np.searchsorted(knots_z, z)  # the first knot >= z
    if k <= 0:
        return 0
    if k >= knots_z.size:
        return knots_z.size - 1
    return k if knots_z[k] - z < z - knots_z[k - 1] else k - 1


@njit(cache=True, nogil=True)
def _match(profile_e, counts, bins, knots, knots_squared, knots_z, coefficients, angular_coefficients, g, bin_variance,
           weight_spread, extra_variance_e2, lo, hi, spacing, iterations, tolerance_m, robust_k, robust_passes):
    """ZModel.match of one radius vector, compiled: (ok, z, A, sigma_z, chi2); ok False with fewer than 8 usable bins.

    On the V valid bins (bins): p_b, n_b the frame's values and pixel counts; bins with n_b <= 0.5 get weight 0.
    w_b = 1 / var_b, var_b = (max(p_b, 0) + sigma^2) / max(n_b, 0.5) the variance of the bin's mean (shot plus
    extra_variance_e2). Grid search over the knots k: cost_k = sum w p^2 - (sum w p S_k)^2 / sum w S_k^2 (A in closed
    form: A_k = sum w p S_k / sum w S_k^2), the minimum refined by the vertex of the parabola through its neighbours;
    with weight_spread, bins whose calibrated spread s_b at that knot exceeds SPREAD_WEIGHT_RATIO var_b get
    w_b = 1 / (var_b + s_b). Then Gauss-Newton (_newton_z), and up to robust_passes Huber passes: bins whose residual
    exceeds robust_k stds (|r_b| sqrt(w_b)) are down-weighted by robust_k / (|r_b| sqrt(w_b)) and the fit repeated.
    chi2 = sum_b r_b^2 / (var_b + s_b(z)) / max(n - 2, 1), s the spread at the knot nearest to z (0 without
    bin_variance, an empty array), n the usable bins. The same operations in the same order as the numpy code it
    replaced (dot products and the matrix-vector products through BLAS, as numpy's), so the same result."""
    v = bins.size
    p = np.empty(v)
    n_b = np.empty(v)
    for i in range(v):
        p[i] = profile_e[bins[i]]
        n_b[i] = counts[bins[i]]
    use = n_b > 0.5
    n = np.count_nonzero(use)
    if n < 8:
        return False, np.nan, np.nan, np.nan, np.inf
    shot = (np.maximum(p, 0.0) + extra_variance_e2) / np.maximum(n_b, 0.5)
    w = np.where(use, 1.0 / shot, 0.0)
    wp = w * p
    num = np.dot(knots, wp)
    den = np.dot(knots_squared, w)
    cost = np.dot(wp, p) - num * num / den
    k = np.argmin(cost)
    z, scale = knots_z[k], num[k] / den[k]
    if weight_spread:
        spread = bin_variance[k]
        w = np.where(use, 1.0 / np.where(spread > SPREAD_WEIGHT_RATIO * shot, shot + spread, shot), 0.0)
    if 0 < k < cost.size - 1:  # the vertex of the parabola through the three knots about the best: Newton starts nm away
        left, right = cost[k - 1] - cost[k], cost[k + 1] - cost[k]
        if left + right > 0:
            z += 0.5 * (left - right) / (left + right) * (0.5 * (knots_z[k + 1] - knots_z[k - 1]))
    z, scale, sigma_z = _newton_z(p, w, coefficients, angular_coefficients, g, knots_z, z, scale, lo, hi, spacing, iterations,
                                  tolerance_m)
    residual = p - scale * _model_at(coefficients, angular_coefficients, g, knots_z, z)[0]
    # misfit against the shot noise plus the spread the calibration measured at this z
    has_spread = bin_variance.shape[0] > 0
    misfit_w = np.where(use, 1.0 / (shot + bin_variance[_nearest_knot(knots_z, z)]), 0.0) if has_spread else w
    for _ in range(robust_passes):
        # Huber: a bin whose residual exceeds robust_k stds of its shot noise counts as if it were robust_k stds off
        # (refit from this z; docs/tracking.md "Robust z match")
        deviation = np.abs(residual) * np.sqrt(w)
        if not np.any(deviation > robust_k):
            break
        z, scale, sigma_z = _newton_z(p, w * np.minimum(1.0, robust_k / np.maximum(deviation, 1e-300)), coefficients,
                                      angular_coefficients, g, knots_z, z, scale, lo, hi, spacing, iterations, tolerance_m)
        residual = p - scale * _model_at(coefficients, angular_coefficients, g, knots_z, z)[0]
        if has_spread:
            misfit_w = np.where(use, 1.0 / (shot + bin_variance[_nearest_knot(knots_z, z)]), 0.0)
    chi2 = np.dot(residual * misfit_w, residual) / max(n - 2, 1)
    return True, z, scale, sigma_z, chi2


@njit(cache=True, nogil=True)
def _model_at(coefficients, angular_coefficients, g, knots_z, z):
    """(S(z), dS/dz) on the valid bins, the first g.shape[1] with the angular term of the frame's sampling g (_newton_z's model)."""
    k = min(max(np.searchsorted(knots_z, z, side="right") - 1, 0), knots_z.size - 2)
    t = z - knots_z[k]
    c = coefficients[k]
    h = angular_coefficients[k]
    n = c.shape[1]
    s = np.empty(n)
    ds = np.empty(n)
    for b in range(n):
        s[b] = ((c[0, b] * t + c[1, b]) * t + c[2, b]) * t + c[3, b]
        ds[b] = (3.0 * c[0, b] * t + 2.0 * c[1, b]) * t + c[2, b]
        if b < g.shape[1]:
            for j in range(g.shape[0]):
                s[b] += g[j, b] * (((h[0, j, b] * t + h[1, j, b]) * t + h[2, j, b]) * t + h[3, j, b])
                ds[b] += g[j, b] * ((3.0 * h[0, j, b] * t + 2.0 * h[1, j, b]) * t + h[2, j, b])
    return s, ds


@njit(cache=True, nogil=True)
def _newton_z(p, w, coefficients, angular_coefficients, g, knots_z, z, scale, lo, hi, spacing, iterations, tolerance_m):
    """Gauss-Newton on (A, z) of min sum_b w_b (p_b - A S_b(z))^2 from (scale, z) (ZModel.match; compiled: a few
    passes over the bins instead of a dozen numpy calls per step). coefficients (K - 1, 4, V): the spline per segment.
    The first g.shape[1] bins' S_b(z) gain sum_j g[j, b] H_jb(z), H the angular amplitudes' spline (angular_coefficients,
    (K - 1, 4, J, g.shape[1])): the prediction for the frame's angular sampling g.
    Steps in z are limited to +-spacing, z to [lo, hi]; stops after a z step below tolerance_m. Returns (z, A, sigma_z)."""
    sigma_z = np.nan
    segments = knots_z.size - 1
    for _ in range(iterations):
        k = min(max(np.searchsorted(knots_z, z, side="right") - 1, 0), segments - 1)
        t = z - knots_z[k]
        c = coefficients[k]
        h = angular_coefficients[k]
        a11 = a12 = a22 = b1 = b2 = 0.0
        for b in range(p.size):
            s = ((c[0, b] * t + c[1, b]) * t + c[2, b]) * t + c[3, b]
            ds = (3.0 * c[0, b] * t + 2.0 * c[1, b]) * t + c[2, b]
            if b < g.shape[1]:
                for j in range(g.shape[0]):
                    s += g[j, b] * (((h[0, j, b] * t + h[1, j, b]) * t + h[2, j, b]) * t + h[3, j, b])
                    ds += g[j, b] * ((3.0 * h[0, j, b] * t + 2.0 * h[1, j, b]) * t + h[2, j, b])
            r = p[b] - scale * s
            j2 = scale * ds
            ws, wj2 = w[b] * s, w[b] * j2
            a11 += ws * s
            a12 += ws * j2
            a22 += wj2 * j2
            b1 += ws * r
            b2 += wj2 * r
        det = a11 * a22 - a12 * a12
        if not (np.isfinite(det) and det > 0):
            break
        sigma_z = np.sqrt(a11 / det)
        d_scale, d_z = (a22 * b1 - a12 * b2) / det, (a11 * b2 - a12 * b1) / det
        d_z = min(max(d_z, -spacing), spacing)
        scale += d_scale
        z_new = min(max(z + d_z, lo), hi)
        done = abs(z_new - z) < tolerance_m
        z = z_new
        if done:
            break
    return z, scale, sigma_z
