"""Building the z model from calibration frames (paper Sec. III-B).

At each stage z the paper averages 100 frames into one radius vector. Here
every frame's radius vector is taken about that frame's own symmetric centre
(the bead is under 2-D control and still moves a little) and the vectors are
averaged bin by bin with their counts as weights. A bin is valid when every z
step has data in it. Frames that the tracker reports LOST are skipped; a z
step with fewer than min_frames good frames is an error, not a silent hole.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from .tracker import LateralResult, Tracker
from .z_model import ZModel


def average_radius_vector(tracker: Tracker, frames: Iterable[np.ndarray], min_frames: int = 10,
                          keep: list | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Count-weighted mean radius vector (e-) and total counts over the usable frames (their LateralResults appended to keep)."""
    n_bins = tracker.profiler.n_bins
    sums, counts, used = np.zeros(n_bins), np.zeros(n_bins), 0
    reasons = set()
    for frame in frames:
        lateral = tracker.lateral(frame)
        if not isinstance(lateral, LateralResult):
            reasons.add(lateral.reason)
            continue
        if keep is not None:
            keep.append(lateral)
        sums += lateral.fit.profile * lateral.fit.counts
        counts += lateral.fit.counts
        used += 1
    if used < min_frames:
        raise ValueError(f"calibration: only {used} usable frames (need {min_frames}); {sorted(reasons)}")
    return np.divide(sums, counts, out=np.zeros(n_bins), where=counts > 0), counts


def build_z_model(tracker: Tracker, z_m: Sequence[float], frame_stacks: Iterable[Iterable[np.ndarray]], min_frames: int = 10) -> ZModel:
    """The z model from one stack of frames per stage position z_m (increasing)."""
    vectors, counts = [], []
    for frames in frame_stacks:
        v, n = average_radius_vector(tracker, frames, min_frames)
        vectors.append(v)
        counts.append(n)
    return z_model_from_vectors(tracker, z_m, vectors, counts)


def z_model_from_vectors(tracker: Tracker, z_m: Sequence[float], vectors: Sequence[np.ndarray], counts: Sequence[np.ndarray]) -> ZModel:
    """The z model from one averaged radius vector and its counts per stage position z_m (increasing)."""
    counts = np.array(counts)
    if len(vectors) != len(z_m):
        raise ValueError(f"calibration: {len(vectors)} frame stacks for {len(z_m)} z positions")
    valid = np.all(counts >= 1.0, axis=0)
    c = tracker.config
    return ZModel(z_m, np.array(vectors), valid, c.bin_width_px, c.pixel_size_m, c.roi_px)
