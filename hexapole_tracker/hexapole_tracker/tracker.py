"""One-frame 3-D bead tracker (paper Sec. III): frame checks, symmetric lateral
centre, radius vector, z match against the calibrated model, and a status.

Status: TRACKING (x, y, z finite), OUT_OF_RANGE (the z match sits on the edge
of the calibrated range: x, y finite, z NaN) or LOST (everything NaN, with a
reason: wrong encoding or size, saturated, too dark, no bead, the image is not
one symmetric bead (a second bead, debris), no convergence, or a radius vector
that the model does not explain). Positions are metres relative to the ROI
centre, x along columns and y along rows (hexapole_sim.camera's convention);
the node maps them into the measurement frame.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import Enum
import math

import numpy as np

from .centroid import SymmetricFit, coarse_centre, refine_symmetric
from hexapole_common.sensor_geometry import SensorGeometry
from . import radial_kernels
from .flat_field import FlatField
from .non_radial_mask import DEFAULT_MASK_SIGMA, MAX_MASKED_FRACTION, non_radial_mask
from .radial_profile import RadialProfiler
from .blurred_match import lateral_chi2_blurred, match_blurred
from .z_model import ZMatch, ZModel


class TrackStatus(Enum):
    TRACKING = 0
    LOST = 1
    OUT_OF_RANGE = 2


def _from_sensor(name: str) -> property:
    """A read-only attribute of TrackerConfig that is its sensor's attribute of the same name."""
    return property(lambda config: getattr(config.sensor, name), doc=f"The sensor's {name} (SensorGeometry.{name}).")


@dataclass(frozen=True)
class TrackerConfig:
    """The camera (a SensorGeometry: pixel size, bit depth, gain, offset, read noise, full well), the ROI tracked and
    the tracker's thresholds. Every camera value is the sensor's (read-only properties below), defined once there."""

    sensor: SensorGeometry = SensorGeometry()
    roi_px: tuple | None = None  # rows, cols of the frames tracked (the z model's ROI); None: the sensor's tracking ROI
    bin_width_px: float = 0.25
    min_background_e: float = 300.0  # darker than this: LOST
    max_saturated_fraction: float = 0.0  # any clipped pixel makes the frame unusable
    detection_sigma: float = 6.0  # bead pixels of the 4x4-binned image differ from the background by this many stds
    min_bead_bins: int = 4
    edge_margin_px: float = 8.0  # the centre must be this far inside the ROI
    # Acceptance thresholds (docs/tracking.md "Acceptance thresholds"). None: the z model's, measured by its calibration
    # at each knot, times threshold_scale (without a z model: no lateral limit). A number: that limit at every z.
    max_lateral_chi2: float | None = None  # symmetric-model misfit per pixel (about 1 for one clean, radially symmetric bead)
    max_z_chi2: float | None = None  # radius-vector misfit per bin against the z model
    threshold_scale: float = 1.0  # multiplies the z model's thresholds
    motion_blur: bool = True  # a frame failing its lateral or z threshold is fitted again as a motion-blurred bead (blurred_match.py)
    weight_by_calibrated_spread: bool = False  # z fit: down-weight bins the calibration found spread (ZModel.match, docs/tracking.md)
    # Angular structure (docs/tracking.md "Angular structure"): a calibration measures the amplitudes of these angular
    # orders of the bead's image within this radius, and the z match predicts each frame's inner bins for its own sampling
    # of the directions. Used when calibrating; a tracker with a z model uses the model's. (): none.
    angular_orders: tuple = (2, 4, 8)
    angular_radius_px: float = 10.0
    # Sub-pixel radial sampling (docs/tracking.md): the same for the pixels' radial offsets from their bin's centre, this
    # many Legendre terms (0: none; 2: the slope and the curvature of the profile across a bin). Used when calibrating.
    radial_offset_terms: int = 2
    # Masking what is not the bead (docs/tracking.md; non_radial_mask.py): pixels where the departure from the symmetric
    # bead, averaged over mask_box_px x mask_box_px, exceeds mask_sigma stds of that average are left out and the frame
    # refitted. None: the z model's (its calibration's choice: 6 where most calibration frames needed it, else 0); 0: never.
    mask_sigma: float | None = None
    mask_box_px: int = 5
    max_iterations: int = 8  # lateral Gauss-Newton steps at most
    first_step_half_width_px: float = 24.0  # the first lateral step uses the 49 x 49 pixels about the coarse estimate
    lateral_half_width_px: float = 32.0  # the next ones the 65 x 65 pixels about the centre (inner rings; docs/tracking.md)

    def __post_init__(self) -> None:
        if not isinstance(self.sensor, SensorGeometry):
            raise ValueError(f"TrackerConfig.sensor must be a SensorGeometry, got {type(self.sensor).__name__}")
        roi = self.sensor.roi_px if self.roi_px is None else tuple(self.roi_px)
        if len(roi) != 2 or any(int(v) != v for v in roi) or int(roi[0]) < 32 or int(roi[1]) < 32:
            raise ValueError(f"roi_px must be two integers of at least 32 (rows, cols), got {self.roi_px!r}")
        object.__setattr__(self, "roi_px", (int(roi[0]), int(roi[1])))
        for name in ("bin_width_px", "first_step_half_width_px", "lateral_half_width_px", "threshold_scale"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"TrackerConfig.{name} must be finite and positive, got {value!r}")
        for name in ("max_lateral_chi2", "max_z_chi2"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and value > 0):
                raise ValueError(f"TrackerConfig.{name} must be None (the z model's) or finite and positive, got {value!r}")
        orders = tuple(self.angular_orders)
        if any(int(n) != n or n < 1 for n in orders) or len(set(orders)) != len(orders):
            raise ValueError(f"TrackerConfig.angular_orders must be distinct positive integers, got {self.angular_orders!r}")
        object.__setattr__(self, "angular_orders", tuple(sorted(int(n) for n in orders)))
        if int(self.radial_offset_terms) != self.radial_offset_terms or not 0 <= self.radial_offset_terms <= 2:
            raise ValueError(f"TrackerConfig.radial_offset_terms must be 0, 1 or 2, got {self.radial_offset_terms!r}")
        if not (np.isfinite(self.angular_radius_px) and self.angular_radius_px >= 0):
            raise ValueError(f"TrackerConfig.angular_radius_px must be finite and non-negative, got {self.angular_radius_px!r}")
        if self.mask_sigma is not None and not (np.isfinite(self.mask_sigma) and self.mask_sigma >= 0):
            raise ValueError(f"TrackerConfig.mask_sigma must be None (the z model's), 0 (off) or positive, got {self.mask_sigma!r}")
        if int(self.mask_box_px) != self.mask_box_px or not 1 <= self.mask_box_px <= 31:
            raise ValueError(f"TrackerConfig.mask_box_px must be an integer in [1, 31], got {self.mask_box_px!r}")
        if int(self.max_iterations) < 1:
            raise ValueError(f"TrackerConfig.max_iterations must be at least 1, got {self.max_iterations!r}")
        if int(self.min_bead_bins) < 1:
            raise ValueError(f"TrackerConfig.min_bead_bins must be at least 1, got {self.min_bead_bins!r}")
        for name in ("min_background_e", "edge_margin_px", "detection_sigma"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"TrackerConfig.{name} must be finite and non-negative, got {value!r}")
        if not 0 <= self.max_saturated_fraction <= 1:
            raise ValueError(f"TrackerConfig.max_saturated_fraction must be in [0, 1], got {self.max_saturated_fraction!r}")

    # The camera, read from the sensor (one definition: sensor_geometry.SensorGeometry).
    pixel_size_m = _from_sensor("pixel_size_m")
    bit_depth = _from_sensor("bit_depth")
    gain_e_per_adu = _from_sensor("gain_e_per_adu")
    offset_adu = _from_sensor("offset_adu")
    read_noise_e = _from_sensor("read_noise_e")
    saturation_adu = _from_sensor("saturation_adu")
    dtype = _from_sensor("dtype")
    encoding = _from_sensor("encoding")

    @property
    def extra_variance_e2(self) -> float:
        """Read noise plus quantisation variance, e^2."""
        return self.read_noise_e**2 + self.gain_e_per_adu**2 / 12.0


@dataclass(frozen=True)
class TrackResult:
    status: TrackStatus
    x_m: float = float("nan")
    y_m: float = float("nan")
    z_m: float = float("nan")
    lateral_chi2: float = float("nan")  # fit residuals (reduced chi^2)
    z_chi2: float = float("nan")
    brightness: float = float("nan")  # illumination relative to the calibration
    centre_rc: tuple = (float("nan"), float("nan"))  # pixels
    reason: str = ""
    sigma_x_m: float = float("nan")  # 1-sigma uncertainty of this frame's x, y, z from the fits' normal equations, m
    sigma_y_m: float = float("nan")
    sigma_z_m: float = float("nan")
    masked_px: int = 0  # pixels left out as not the bead (non_radial_mask)
    blur_px2: float = 0.0  # > 0: the z of a motion-blurred bead, beta = tr(Sigma) / 4 of its path in px^2 (blurred_match.py)


@dataclass(frozen=True)
class LateralResult:
    fit: SymmetricFit
    x_m: float
    y_m: float
    masked_px: int = 0  # pixels left out as not the bead (non_radial_mask)
    mask: np.ndarray | None = None  # those pixels (rows, cols), None: none
    unmasked: SymmetricFit | None = None  # with a mask: the fit before it (what the frame gives without masking)


def lost(reason: str, **values) -> TrackResult:
    return TrackResult(TrackStatus.LOST, reason=reason, **values)


class Tracker:
    """Tracks one bead per frame; holds only precomputed geometry (no state between frames).

    flat_field: the sensor's flat field that a calibration divides its frames by (flat_field.py); a tracker with a z model
    uses the model's (ZModel.flat_field; None: 1)."""

    def __init__(self, config: TrackerConfig = TrackerConfig(), z_model: ZModel | None = None, flat_field: FlatField | None = None) -> None:
        self.config = config
        self.profiler = RadialProfiler(config.roi_px, config.bin_width_px)
        if z_model is not None:
            problems = []
            if z_model.roi_px != (int(config.roi_px[0]), int(config.roi_px[1])):
                problems.append(f"roi {z_model.roi_px} != {tuple(config.roi_px)}")
            if abs(z_model.bin_width_px - config.bin_width_px) > 1e-12:
                problems.append(f"bin width {z_model.bin_width_px} != {config.bin_width_px}")
            if abs(z_model.pixel_size_m / config.pixel_size_m - 1) > 1e-9:
                problems.append(f"pixel size {z_model.pixel_size_m} != {config.pixel_size_m}")
            if z_model.valid.shape != (self.profiler.n_bins,):
                problems.append(f"{z_model.valid.size} bins != {self.profiler.n_bins}")
            if problems:
                raise ValueError("z model does not match the tracker: " + "; ".join(problems))
        self.z_model = z_model
        if z_model is not None and flat_field is not None:
            raise ValueError("a tracker with a z model uses the model's flat field (ZModel.flat_field), not another one")
        self.flat_field = z_model.flat_field if z_model is not None else flat_field
        roi_shape = (int(config.roi_px[0]), int(config.roi_px[1]))
        if self.flat_field is not None and self.flat_field.gain.shape != roi_shape:
            raise ValueError(f"flat field of {self.flat_field.gain.shape} px, but the ROI is {roi_shape}")
        # 1 / F of the calibration's ROI (ones without a flat field), and of the last other ROI origin a frame came with
        self._flat_origin = self.flat_field.origin_px if self.flat_field is not None else None
        self._inverse_flat = (self.flat_field.inverse_for(self._flat_origin, roi_shape) if self.flat_field is not None
                              else np.ones(roi_shape, dtype=np.float32))
        self._other_flat = (None, None)
        # (orders, inner bins, radial-offset terms) of the angular sampling the fits return with the radius vector
        if z_model is None:  # calibrating: the config's angular orders and radial terms within its radius (bins up to radius / bin width)
            structured = bool(config.angular_orders or config.radial_offset_terms)
            self.angular = (config.angular_orders, int(config.angular_radius_px / config.bin_width_px) + 1 if structured else 0,
                            int(config.radial_offset_terms) if structured else 0)
        else:  # the model's (none for a model without angular structure)
            self.angular = (z_model.angular_orders, z_model.angular_bins, z_model.radial_terms)
        if config.mask_sigma is not None:
            self.mask_sigma = float(config.mask_sigma)
        else:  # calibrating: the default threshold; tracking: the calibration's choice
            self.mask_sigma = DEFAULT_MASK_SIGMA if z_model is None else z_model.mask_sigma
        # the highest lateral limit at any z, and the lowest (above it a frame's misfit is checked for motion blur)
        if config.max_lateral_chi2 is not None:
            self._max_lateral_chi2_any = self._min_lateral_chi2 = float(config.max_lateral_chi2)
        elif z_model is not None:
            self._max_lateral_chi2_any = float(z_model.max_lateral_chi2.max() * config.threshold_scale)
            self._min_lateral_chi2 = float(z_model.max_lateral_chi2.min() * config.threshold_scale)
        else:  # no model: a calibration judges its frames itself (calibration.py)
            self._max_lateral_chi2_any = self._min_lateral_chi2 = float("inf")
        # A pixel at or above this is saturated; an integer of the frame's dtype, so that the comparison needs no cast.
        self._saturated_adu = config.dtype(min(math.ceil(config.saturation_adu), 2**config.bit_depth - 1))
        # The camera's values every frame reads, read once (the config's sensor properties cost about 0.5 us each)
        self._dtype, self._roi_shape, self._pixel_size_m = config.dtype, (int(config.roi_px[0]), int(config.roi_px[1])), config.pixel_size_m
        self._gain, self._offset_e = config.gain_e_per_adu, config.offset_adu * config.gain_e_per_adu
        self._extra_variance_e2 = config.extra_variance_e2

    def with_flat_field(self, flat_field: FlatField | None) -> "Tracker":
        """A calibrating tracker (no z model) of the same config that divides its frames by flat_field."""
        if self.z_model is not None:
            raise ValueError("with_flat_field is for a calibration (a tracker without a z model)")
        return Tracker(self.config, None, flat_field)

    def _inverse_flat_for(self, roi_origin_px) -> np.ndarray:
        """1 / F for a frame whose ROI has its pixel (0, 0) at roi_origin_px on the sensor (None: the calibration's ROI)."""
        if self.flat_field is None or roi_origin_px is None:
            return self._inverse_flat
        origin = (int(roi_origin_px[0]), int(roi_origin_px[1]))
        if origin == self._flat_origin:
            return self._inverse_flat
        if self._other_flat[0] != origin:
            self._other_flat = (origin, self.flat_field.inverse_for(origin, self._roi_shape))
        return self._other_flat[1]

    def photoelectrons(self, frame: np.ndarray, roi_origin_px=None) -> tuple[np.ndarray, np.ndarray, int]:
        """(image, binned, saturated) of a frame of the right encoding and size: radial_kernels.photoelectrons with this camera,
        divided by the flat field (flat_field.py) of a ROI at roi_origin_px (sensor row, col of its pixel (0, 0); None: the
        calibration's ROI)."""
        return radial_kernels.photoelectrons(frame, self._gain, self._offset_e, self._saturated_adu, self._inverse_flat_for(roi_origin_px))

    def lateral(self, frame, roi_origin_px=None) -> LateralResult | TrackResult:
        """Checks and the lateral centre; a TrackResult (LOST) when the frame is unusable. roi_origin_px: the frame's ROI on
        the sensor (row, col of its pixel (0, 0), CameraInfo.roi), for the flat field; None: the calibration's ROI."""
        c = self.config
        if not isinstance(frame, np.ndarray) or frame.dtype != self._dtype:
            return lost(f"wrong encoding: expected {c.encoding} ({np.dtype(c.dtype).name})")
        if frame.shape != self._roi_shape:
            return lost(f"wrong size {getattr(frame, 'shape', None)}, expected {tuple(c.roi_px)}")
        image, binned, saturated = self.photoelectrons(frame, roi_origin_px)
        if saturated > c.max_saturated_fraction * frame.size:
            return lost("saturated pixels")
        rows, cols = frame.shape
        extra_variance_e2 = self._extra_variance_e2
        # the median block, and the blocks that differ from it by detection_sigma stds of a block's mean (a quarter of a pixel's)
        background, significant = radial_kernels.background_and_bead_bins(binned, c.detection_sigma / 4, extra_variance_e2)
        if not background >= c.min_background_e:
            return lost(f"too dark (background {background:.0f} e-)")
        if significant < c.min_bead_bins:
            return lost("no bead")
        start = coarse_centre(binned, background=background)
        if start is None:
            return lost("no bead")
        fit = refine_symmetric(image.ravel(), self.profiler, start, extra_variance_e2, c.max_iterations,
                               first_window_px=c.first_step_half_width_px, window_px=c.lateral_half_width_px,
                               angular_orders=self.angular[0], angular_bins=self.angular[1], radial_terms=self.angular[2])
        row, col = fit.centre_rc
        m = c.edge_margin_px
        values = dict(lateral_chi2=fit.chi2, centre_rc=fit.centre_rc)
        if not fit.converged or not (math.isfinite(row) and math.isfinite(col)):
            return lost("lateral fit did not converge", **values)
        masked_px, mask, unmasked = 0, None, None
        if self.mask_sigma > 0:
            mask = non_radial_mask(image, fit, c.bin_width_px, extra_variance_e2, self.mask_sigma, int(c.mask_box_px))
            if mask is not None:
                masked_px = int(np.count_nonzero(mask))
                values["masked_px"] = masked_px
                if masked_px > MAX_MASKED_FRACTION * mask.size:
                    return lost(f"not one symmetric bead ({masked_px} of {mask.size} pixels masked)", **values)
                image[mask] = np.nan  # left out of the refit and the radius vector (radial_kernels)
                unmasked = fit
                fit = refine_symmetric(image.ravel(), self.profiler, fit.centre_rc, extra_variance_e2, c.max_iterations,
                                       window_px=c.lateral_half_width_px, angular_orders=self.angular[0], angular_bins=self.angular[1],
                                       radial_terms=self.angular[2])
                row, col = fit.centre_rc
                values.update(lateral_chi2=fit.chi2, centre_rc=fit.centre_rc)
                if not fit.converged or not (math.isfinite(row) and math.isfinite(col)):
                    return lost("lateral fit did not converge (masked)", **values)
        if not (m <= row <= rows - 1 - m and m <= col <= cols - 1 - m):
            return lost("bead at the edge of the ROI", **values)
        if c.motion_blur and not fit.chi2 <= self._min_lateral_chi2 and self.z_model is not None:  # a blurred bead? (blurred_match.py)
            blurred_chi2, _ = lateral_chi2_blurred(image, fit, c.bin_width_px, c.lateral_half_width_px, extra_variance_e2)
            if blurred_chi2 < fit.chi2:
                fit = replace(fit, chi2=blurred_chi2)
                values.update(lateral_chi2=fit.chi2)
        if not fit.chi2 <= self._max_lateral_chi2_any:
            return lost(f"not one symmetric bead (lateral chi2 {fit.chi2:.2f} > {self._max_lateral_chi2_any:.2f})", **values)
        x = (col - (cols - 1) / 2) * self._pixel_size_m
        y = (row - (rows - 1) / 2) * self._pixel_size_m
        return LateralResult(fit, x, y, masked_px, mask, unmasked)

    def thresholds_at(self, z_m: float) -> tuple[float, float]:
        """(max lateral chi2, max z chi2) applied to a frame at z_m: the config's fixed values, else the z model's times threshold_scale."""
        c = self.config
        lateral, axial = self.z_model.thresholds_at(z_m)
        return (float(c.max_lateral_chi2) if c.max_lateral_chi2 is not None else lateral * c.threshold_scale,
                float(c.max_z_chi2) if c.max_z_chi2 is not None else axial * c.threshold_scale)

    def track(self, frame, roi_origin_px=None) -> TrackResult:
        """x, y, z and status of the bead in one frame (roi_origin_px: its ROI on the sensor, for the flat field; lateral)."""
        lateral = self.lateral(frame, roi_origin_px)
        if isinstance(lateral, TrackResult):
            return lateral
        if self.z_model is None:
            raise RuntimeError("Tracker.track needs a z model (Tracker.lateral works without)")
        fit = lateral.fit
        match = self.z_model.match(fit.profile, fit.counts, self._extra_variance_e2, self.config.weight_by_calibrated_spread,
                                   fit.angular)
        p = self._pixel_size_m
        values = dict(lateral_chi2=fit.chi2, z_chi2=match.chi2, brightness=match.scale, centre_rc=fit.centre_rc,
                      sigma_x_m=fit.sigma_rc[1] * p, sigma_y_m=fit.sigma_rc[0] * p, masked_px=lateral.masked_px)
        if not match.in_range:
            return TrackResult(TrackStatus.OUT_OF_RANGE, lateral.x_m, lateral.y_m, reason="outside the calibrated z range", **values)
        max_lateral, max_z = self.thresholds_at(match.z_m)
        if not fit.chi2 <= max_lateral:
            return lost(f"not one symmetric bead (lateral chi2 {fit.chi2:.2f} > {max_lateral:.2f} at this z)", **values)
        blur_px2 = 0.0
        if not match.chi2 <= max_z and self.config.motion_blur:  # a bead that moved during the exposure (blurred_match.py)
            blurred = match_blurred(self.z_model, fit.profile, fit.counts, self._extra_variance_e2, fit.angular, match.z_m)
            if blurred.in_range and blurred.chi2 <= (limit := self.thresholds_at(blurred.z_m)[1]):  # judged at its own z
                match, max_z, blur_px2 = ZMatch(blurred.z_m, blurred.scale, blurred.chi2, True, blurred.sigma_z_m), limit, blurred.blur_px2
                values.update(z_chi2=match.chi2, brightness=match.scale)
        if not match.chi2 <= max_z:
            return lost(f"radius vector does not match the z model (chi2 {match.chi2:.2f} > {max_z:.2f})", **values)
        if not (math.isfinite(lateral.x_m) and math.isfinite(lateral.y_m) and math.isfinite(match.z_m)):
            return lost("non-finite result", **values)
        return TrackResult(TrackStatus.TRACKING, lateral.x_m, lateral.y_m, match.z_m, sigma_z_m=match.sigma_z_m, blur_px2=blur_px2, **values)
