"""Building the z model from calibration frames (paper Sec. III-B), with acceptance thresholds measured on them.

At each stage z the paper averages 100 frames into one radius vector. Here
every frame's radius vector is taken about that frame's own symmetric centre
(the bead is under 2-D control and still moves a little) and the vectors are
averaged bin by bin with their counts as weights. A bin is valid when every z
step has data in it. Frames that the tracker reports LOST are skipped; a z
step with fewer than min_frames good frames is an error, not a silent hole.

No fixed residual limit judges a calibration frame: real microscopes' images
deviate from radial symmetry by a few percent of the background (pixel-grid
structure, astigmatism, illumination gradients, dust), which in units of the
photon noise is any number. A frame is dropped only as an outlier of its own
step (lateral misfit above OUTLIER_FACTOR times the step's median: debris or
a second bead passing). Then the calibration measures its residuals
(acceptance_thresholds): per step, the lateral misfit per pixel of its frames
and, once the model is built, the z misfit per bin of (up to
STATISTICS_FRAMES_PER_STEP of) their radius vectors against it. The
thresholds the tracker applies at a knot are THRESHOLD_FACTOR times the
largest such misfit of that knot and its two neighbours. That covers what
the calibration frames cannot show (a frame's z between knots, its own noise
against the model's instead of the model's own frames, lateral positions
outside the calibration's wander), while a frame that does not fit (two
beads, no bead, a z beyond the calibrated range matched to a false minimum)
misfits by far more (docs/tracking.md, "Acceptance thresholds").

It also measures the angular structure of the bead's inner rings per step
(angular_amplitudes; docs/tracking.md "Angular structure") and whether its
frames need masking (at least non_radial_mask.MASK_FRAME_FRACTION of them
had pixels masked: the z model then keeps the threshold, else 0), and, when its frames were taken at several lateral
positions of the bead, the sensor's flat field (measure_flat_field; flat_field.py), which it divides its frames by and
stores in the model.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import uniform_filter1d

from . import flat_field as ff
from . import radial_kernels
from .centroid import CLIP_SIGMA
from .flat_field import FlatField
from .non_radial_mask import MASK_FRAME_FRACTION
from .tracker import LateralResult, Tracker
from .z_model import ZModel

OUTLIER_FACTOR = 3.0
"""A calibration frame whose lateral misfit exceeds this times its step's median is dropped (debris, a second bead passing)."""
THRESHOLD_FACTOR = 2.0
"""Acceptance threshold at a knot = this times the largest misfit of the calibration frames at the knot and its neighbours."""
MIN_MAX_Z_CHI2 = 3.0
"""The z threshold is at least this: a frame whose radius vector misfits by three times the variance the calibration
measured for it (shot noise plus the spread of its frames) is refused, however few frames the calibration had."""
ANGULAR_POOL_BINS = 2
"""The angular amplitudes of a bin are fitted to the pixels of it and of this many bins on either side (1.25 px with 0.25 px
bins): a few frames' pixels of one inner bin sample too few directions."""
ANGULAR_RIDGE = 1e-3
"""Ridge of that fit, relative to the trace of its normal matrix: amplitudes the pixels cannot tell apart stay near 0."""
STATISTICS_FRAMES_PER_STEP = 24
"""Radius vectors per step kept to measure the z misfit against the finished model (memory: 2 x 4 bytes per bin each)."""


@dataclass
class CalibrationStep:
    """What one stage step gave: the averaged radius vector and the samples of its residuals."""

    vector: np.ndarray  # count-weighted mean radius vector, e-
    counts: np.ndarray  # summed bin counts
    lateral_chi2: np.ndarray  # lateral misfit per pixel of every frame used
    samples: list = field(default_factory=list)  # (profile, counts, angular) float32 of up to STATISTICS_FRAMES_PER_STEP frames
    dropped: int = 0  # outliers of the step
    # The angular structure of the inner bins (RadialProfiler.angular_moments), summed over the frames used:
    angular_scatter: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 0)))  # (bins, J, J)
    angular_cross: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (bins, J)
    angular_sums: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (J, bins): the frames' angular sampling times their counts
    masked_frames: int = 0  # frames used that had pixels masked as not the bead (non_radial_mask)
    unmasked: "CalibrationStep | None" = None  # the same frames without masking (None: none was masked)


def calibration_step(tracker: Tracker, frames: Iterable[np.ndarray], min_frames: int = 10,
                     keep: list | None = None) -> CalibrationStep:
    """One step's radius vector from its frames (outliers dropped); their LateralResults appended to keep.

    With the tracker's masking on (a calibration's default, non_radial_mask), the step also keeps, as its `unmasked`
    step, what the frames give without it (each masked frame's first fit: LateralResult.unmasked), so that a calibration
    that decides against masking (z_model_from_steps) builds its model from exactly what its tracker will see."""
    laterals, reasons, masked, unmasked = [], set(), [], []
    bins = tracker.angular[1]
    for frame in frames:
        lateral = tracker.lateral(frame)
        if not isinstance(lateral, LateralResult):
            reasons.add(lateral.reason)
            continue
        laterals.append(lateral)
        image = tracker.photoelectrons(frame)[0] if bins else None
        plain = (lateral.unmasked or lateral.fit, _moments(tracker, image, lateral.unmasked or lateral.fit))
        if lateral.mask is not None and image is not None:
            image[lateral.mask] = np.nan  # the pixels the fit left out
        masked.append((lateral.fit, _moments(tracker, image, lateral.fit) if lateral.mask is not None else plain[1]))
        unmasked.append(plain)
    chi2 = np.array([fit.chi2 for fit, _ in masked])
    inlier = chi2 <= OUTLIER_FACTOR * np.median(chi2) if chi2.size else np.zeros(0, dtype=bool)
    if not inlier.all():
        reasons.add(f"lateral misfit above {OUTLIER_FACTOR:g} x the step's median")
    laterals = [lr for lr, good in zip(laterals, inlier) if good]
    if len(laterals) < min_frames:
        raise ValueError(f"calibration: only {len(laterals)} usable frames (need {min_frames}); {sorted(reasons)}")
    if keep is not None:
        keep.extend(laterals)
    dropped = int(np.count_nonzero(~inlier))
    step = _step(tracker, [m for m, good in zip(masked, inlier) if good], dropped)
    step.masked_frames = sum(lr.masked_px > 0 for lr in laterals)
    if step.masked_frames:
        step.unmasked = _step(tracker, [u for u, good in zip(unmasked, inlier) if good], dropped)
    return step


def _moments(tracker: Tracker, image: np.ndarray | None, fit):
    """The angular moments of a frame's inner bins about a fit's centre (None without angular orders)."""
    orders, bins, radial = tracker.angular
    if image is None or not bins:
        return None
    return tracker.profiler.angular_moments(image, fit.centre_rc, CLIP_SIGMA, tracker.config.extra_variance_e2, orders, bins, radial)


def _step(tracker: Tracker, frames: list, dropped: int) -> CalibrationStep:
    """The CalibrationStep of (SymmetricFit, angular moments) pairs."""
    n_bins = tracker.profiler.n_bins
    bins = tracker.angular[1]
    sums, counts = np.zeros(n_bins), np.zeros(n_bins)
    for fit, _ in frames:
        sums += fit.profile * fit.counts
        counts += fit.counts
    stride = max(1, len(frames) // STATISTICS_FRAMES_PER_STEP)
    samples = [(fit.profile.astype(np.float32), fit.counts.astype(np.float32), fit.angular.astype(np.float32))
               for fit, _ in frames[::stride][:STATISTICS_FRAMES_PER_STEP]]
    step = CalibrationStep(np.divide(sums, counts, out=np.zeros(n_bins), where=counts > 0), counts,
                           np.array([fit.chi2 for fit, _ in frames]), samples, dropped)
    if bins and frames:
        step.angular_scatter = sum(m[0] for _, m in frames)
        step.angular_cross = sum(m[1] for _, m in frames)
        step.angular_sums = sum(fit.angular * fit.counts[:bins] for fit, _ in frames)
    return step


def average_radius_vector(tracker: Tracker, frames: Iterable[np.ndarray], min_frames: int = 10,
                          keep: list | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Count-weighted mean radius vector (e-) and total counts over the usable frames (their LateralResults appended to keep)."""
    step = calibration_step(tracker, frames, min_frames, keep)
    return step.vector, step.counts


def build_z_model(tracker: Tracker, z_m: Sequence[float], frame_stacks: Iterable[Iterable[np.ndarray]], min_frames: int = 10,
                  flat_field: bool = True, flat_field_origin_px=None) -> ZModel:
    """The z model, with its measured acceptance thresholds, from one stack of frames per stage position z_m (increasing).

    flat_field: measure the sensor's flat field first (measure_flat_field on up to flat_field.FRAMES_PER_STEP frames of
    each step) and build the model from the frames divided by it, when the frames' centres spread enough for it (the bead
    at several lateral positions). The stacks are then iterated twice: a re-iterable frame_stacks (a list, or an object
    whose __iter__ gives the same frames again) as it is, a one-shot iterator's stacks held in memory. False: the tracker's flat field
    (1 unless it has one), one pass. flat_field_origin_px: the sensor row, col of the ROI's pixel (0, 0) (None: the
    tracker's sensor's centred ROI, the simulated camera's)."""
    if flat_field:
        if iter(frame_stacks) is frame_stacks:  # a one-shot iterator: held for the second pass
            frame_stacks = [list(frames) for frames in frame_stacks]
        sample = []
        for frames in frame_stacks:
            frames = frames if isinstance(frames, Sequence) else list(frames)
            sample.extend(frames[::max(1, len(frames) // ff.FRAMES_PER_STEP)][:ff.FRAMES_PER_STEP])
        measured = measure_flat_field(tracker, sample, flat_field_origin_px)
        if measured is not None:
            tracker = tracker.with_flat_field(measured)
    steps = [calibration_step(tracker, frames, min_frames) for frames in frame_stacks]
    return z_model_from_steps(tracker, z_m, steps)


def measure_flat_field(tracker: Tracker, frames: Sequence[np.ndarray], origin_px=None) -> FlatField | None:
    """The flat field of these frames (flat_field.py, eq. 2), by flat_field.ITERATIONS passes of alternating least squares
    starting from F = 1 (each pass: every frame / F gets the tracker's symmetric fit with its mask, then F is updated from
    the frames and their fitted symmetric beads, without the pixels masked or within flat_field.INNER_RADIUS_PX of the
    centre); None when the frames' centres have a standard deviation below
    flat_field.MIN_CENTRE_SPREAD_PX along either axis (the bead did not move enough to tell the sensor from the bead).
    origin_px: the sensor row, col of the ROI's pixel (0, 0) (None: the tracker's sensor's centred ROI)."""
    if origin_px is None:
        roi = tracker.config.sensor.centred_roi()
        origin_px = (roi.y_px, roi.x_px)
    rows, cols = tracker.config.roi_px
    gain, flat = np.ones((rows, cols)), None
    h = float(tracker.config.bin_width_px)
    row_px, col_px = np.mgrid[0:rows, 0:cols]
    for iteration in range(ff.ITERATIONS):
        current = tracker.with_flat_field(flat)
        data, model, centres = np.zeros((rows, cols)), np.zeros((rows, cols)), []
        for frame in frames:
            lateral = current.lateral(frame)
            if not isinstance(lateral, LateralResult):
                continue
            fit = lateral.fit
            image = current.photoelectrons(frame)[0]
            bead = radial_kernels.symmetric_image(rows, cols, float(fit.centre_rc[0]), float(fit.centre_rc[1]), h, fit.profile, fit.counts)
            use = np.isfinite(image) if lateral.mask is None else ~lateral.mask
            use &= np.hypot(row_px - fit.centre_rc[0], col_px - fit.centre_rc[1]) >= ff.INNER_RADIUS_PX
            data[use] += image[use]
            model[use] += bead[use]
            centres.append(fit.centre_rc)
        if iteration == 0 and (len(centres) < 3 or np.min(np.std(centres, axis=0)) < ff.MIN_CENTRE_SPREAD_PX):
            return None
        gain = ff.flat_field_update(gain, data, model)
        flat = FlatField(gain, origin_px, len(centres))
    return flat


def z_model_from_steps(tracker: Tracker, z_m: Sequence[float], steps: Sequence[CalibrationStep]) -> ZModel:
    """The z model of the steps, with their angular structure and the acceptance thresholds measured on their frames; masking
    (the threshold stored in the model) when at least MASK_FRAME_FRACTION of the frames had pixels masked, else the steps'
    unmasked variants."""
    masked = sum(s.masked_frames for s in steps) / max(sum(s.lateral_chi2.size for s in steps), 1)
    mask_sigma = tracker.mask_sigma if masked >= MASK_FRAME_FRACTION else 0.0
    if not mask_sigma:
        steps = [s.unmasked or s for s in steps]
    vectors = np.array([s.vector for s in steps])
    orders, bins, radial = tracker.angular
    amplitudes = None
    if bins and all(s.angular_scatter.shape[0] == bins for s in steps):
        amplitudes = np.array([angular_amplitudes(s) for s in steps])
        for vector, a, s in zip(vectors, amplitudes, steps):  # the radius vector of a uniform sampling of the directions
            mean_sampling = np.divide(s.angular_sums, s.counts[:bins], out=np.zeros_like(s.angular_sums), where=s.counts[:bins] > 0)
            # (at most half of a bin's value: a dark bin next to the centre stays positive)
            vector[:bins] = np.maximum(vector[:bins] - np.einsum("jb,jb->b", a, mean_sampling), 0.5 * vector[:bins])
    model = z_model_from_vectors(tracker, z_m, vectors, [s.counts for s in steps], orders if amplitudes is not None else (), amplitudes,
                                 mask_sigma, radial if amplitudes is not None else 0)
    return acceptance_thresholds(model, tracker, steps)


def angular_amplitudes(step: CalibrationStep) -> np.ndarray:
    """(J, bins) amplitudes (e-) of the angular harmonics of one step's inner bins: per bin, the least-squares fit of its pixels'
    values by the bin's mean plus sum_j H_j f_j (f the pixel's angular features, RadialProfiler.angular_moments), pooled over
    ANGULAR_POOL_BINS bins on either side and all the step's frames, with a small ridge (ANGULAR_RIDGE)."""
    scatter, cross = step.angular_scatter, step.angular_cross
    bins, n = cross.shape
    pooled_scatter, pooled_cross = np.zeros_like(scatter), np.zeros_like(cross)
    for b in range(bins):
        lo, hi = max(b - ANGULAR_POOL_BINS, 0), min(b + ANGULAR_POOL_BINS + 1, bins)
        pooled_scatter[b], pooled_cross[b] = scatter[lo:hi].sum(axis=0), cross[lo:hi].sum(axis=0)
    ridge = ANGULAR_RIDGE * np.maximum(np.trace(pooled_scatter, axis1=1, axis2=2), 1.0)
    amplitudes = np.linalg.solve(pooled_scatter + ridge[:, None, None] * np.eye(n), pooled_cross[:, :, None])[:, :, 0]
    return amplitudes.T


def z_model_from_vectors(tracker: Tracker, z_m: Sequence[float], vectors: Sequence[np.ndarray], counts: Sequence[np.ndarray],
                         angular_orders: tuple = (), angular_e=None, mask_sigma: float = 0.0, radial_terms: int = 0) -> ZModel:
    """The z model from one averaged radius vector and its counts per stage position z_m (increasing), thresholds not yet measured;
    angular_orders, radial_terms and angular_e: its angular structure and radial sampling, mask_sigma its masking (ZModel)."""
    counts = np.array(counts)
    if len(vectors) != len(z_m):
        raise ValueError(f"calibration: {len(vectors)} frame stacks for {len(z_m)} z positions")
    valid = np.all(counts >= 1.0, axis=0)
    c = tracker.config
    return ZModel(z_m, np.array(vectors), valid, c.bin_width_px, c.pixel_size_m, c.roi_px, angular_orders=angular_orders, angular_e=angular_e,
                  mask_sigma=mask_sigma, radial_terms=radial_terms, flat_field=tracker.flat_field)


def _neighbourhood_max(values: np.ndarray) -> np.ndarray:
    padded = np.concatenate(([values[0]], values, [values[-1]]))
    return np.maximum(np.maximum(padded[:-2], padded[1:-1]), padded[2:])


def bin_variances(model: ZModel, tracker: Tracker, steps: Sequence[CalibrationStep]) -> np.ndarray:
    """(knots, bins) variance of a frame's radius vector per bin beyond its shot noise, e^2.

    Per step: the sample variance over its frames (samples) of each bin's
    value minus their mean shot-noise variance ((p + sigma^2) / n), clipped at
    0 (the sub-pixel phase of the bead, structure that is not radial, any
    motion of the bead), plus the model's own noise (the shot variance over the
    step's summed counts). Smoothed over 3 knots and 5 bins: a variance of a
    few frames is itself noisy.
    """
    extra = tracker.config.extra_variance_e2
    out = np.zeros_like(model.profiles_e)
    bins = model.angular_bins
    for k, step in enumerate(steps):
        profiles = np.array([p for p, _, _ in step.samples], dtype=float)
        counts = np.array([n for _, n, _ in step.samples], dtype=float)
        if bins and len(step.samples) and step.samples[0][2].shape == model.angular_e.shape[1:]:
            # what the model's angular structure and radial sampling do not explain: each frame's inner bins less the
            # amplitudes times that frame's own sampling (the prediction of ZModel.match)
            sampling = np.array([g for _, _, g in step.samples], dtype=float)
            shot = (np.maximum(profiles, 0.0) + extra) / np.maximum(counts, 0.5)
            profiles[:, :bins] -= np.einsum("jb,fjb->fb", model.angular_e[k], sampling)
        else:
            shot = (np.maximum(profiles, 0.0) + extra) / np.maximum(counts, 0.5)
        if len(step.samples) >= 3:
            excess = profiles.var(axis=0, ddof=1) - shot.mean(axis=0)
            out[k] = np.maximum(excess, 0.0)
        out[k] += (np.maximum(step.vector, 0.0) + extra) / np.maximum(step.counts, 0.5)
    out = uniform_filter1d(uniform_filter1d(out, 3, axis=0, mode="nearest"), 5, axis=1, mode="nearest")
    out[:, ~model.valid] = 0.0
    return out


def acceptance_thresholds(model: ZModel, tracker: Tracker, steps: Sequence[CalibrationStep]) -> ZModel:
    """The model with its bin variances and the thresholds from its calibration frames' residuals (module doc)."""
    if len(steps) != model.z_m.size:
        raise ValueError(f"calibration: {len(steps)} steps for {model.z_m.size} knots")
    model = model.with_residuals(bin_variance_e2=bin_variances(model, tracker, steps))
    extra = tracker.config.extra_variance_e2
    z_chi2 = []
    for step in steps:
        values = [model.match(p.astype(float), n.astype(float), extra, angular=g.astype(float)).chi2 for p, n, g in step.samples]
        values = np.array([v for v in values if np.isfinite(v)])
        if values.size == 0:
            raise ValueError("calibration: no calibration frame of a step matches the model")
        z_chi2.append(values)
    statistics = {
        "lateral_chi2_median": np.array([np.median(s.lateral_chi2) for s in steps]),
        "lateral_chi2_max": np.array([np.max(s.lateral_chi2) for s in steps]),
        "z_chi2_median": np.array([np.median(v) for v in z_chi2]),
        "z_chi2_max": np.array([np.max(v) for v in z_chi2]),
        "frames": np.array([s.lateral_chi2.size for s in steps], dtype=float),
    }
    return model.with_residuals(THRESHOLD_FACTOR * _neighbourhood_max(statistics["lateral_chi2_max"]),
                                np.maximum(THRESHOLD_FACTOR * _neighbourhood_max(statistics["z_chi2_max"]), MIN_MAX_Z_CHI2),
                                statistics)
