"""The flat field: a sensor-fixed multiplicative map of the illumination and the dust over the ROI (docs/tracking.md
"The flat field").

A frame is modelled as d_i(p) = F(p) m_i(|p - c_i|) + noise (eq. 1): F(p) the sensor's relative response at pixel
p (illumination, dust on the camera window; median 1), m_i the radially symmetric bead of frame i about its centre
c_i. The tracker divides every frame by F before the lateral fit and the z match (radial_kernels.photoelectrons),
in the calibration as in tracking.

F is measured by the calibration (calibration.measure_flat_field) by alternating least squares over its frames:
given F, each frame / F gets its symmetric fit (centre and radius vector: m_i); given the m_i, the F that
maximises the Poisson likelihood of the frames is

    F(p) = sum_i d_i(p) / sum_i m_i(p)                                                    (eq. 2)

over the frames where p is not masked (non_radial_mask) and not within INNER_RADIUS_PX of the centre; then F is scaled to median 1 (the brightness of the bead
is free in the z match, so the scale of F is not observable). F and m are identifiable only if the bead moves:
F g and m_i / g fit the frames as well for any g(p) = h_i(|p - c_i|) for every frame i, which for centres c_i
that are not all one point leaves only g constant. With the bead within +-50 nm (the paper's calibration) the
part of F that is radially symmetric about the calibration position stays with the bead (the dust tail of
issue 11), so F is measured only when the frames' centres spread by MIN_CENTRE_SPREAD_PX (calibration.py).

Coordinates: F is stored in the pixels of the calibration's ROI with that ROI's place on the sensor (origin_px,
the sensor row and column of its pixel (0, 0)); a frame of a ROI elsewhere on the sensor (CameraInfo.roi, the ROI
following the bead) is divided by the part of F it overlaps, and by 1 where F was not measured (inverse_for).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MIN_CENTRE_SPREAD_PX = 3.0
"""The calibration measures F only when its frames' centres have a standard deviation of at least this along both
axes (the paper's +-50 nm wander: 0.3 px; a bead stepped over +-1 um: about 6 px)."""
ITERATIONS = 3
"""Passes of the alternating least squares (the first with F = 1); the third changes F by under 1e-3 on the dust scenario."""
INNER_RADIUS_PX = 3.0
"""Pixels within this of a frame's centre are left out of eq. 2 for that frame: their radius-vector bins hold under 5
pixels (0.25 px bins), so the fitted symmetric bead there is mostly the pixels' own value (their ratio is the F they
were divided by, no information), and the linear interpolation of a steep centre (the ball-lens focus) is coarsest
(the project's bead: a pixel next to the focus peak off by 9 % in one frame)."""
FRAMES_PER_STEP = 8
"""Calibration frames per step that the measurement uses at most (evenly spaced through the step's frames)."""


@dataclass(frozen=True)
class FlatField:
    """F (eq. 1) over a ROI: gain (rows, cols) float32, finite and positive, median 1; origin_px (row, col) of gain[0, 0]
    on the sensor; frames: how many calibration frames measured it."""

    gain: np.ndarray
    origin_px: tuple = (0, 0)
    frames: int = 0

    def __post_init__(self) -> None:
        gain = np.ascontiguousarray(self.gain, dtype=np.float32)
        if gain.ndim != 2 or gain.shape[0] < 1 or gain.shape[1] < 1 or not np.all(np.isfinite(gain) & (gain > 0)):
            raise ValueError(f"flat field: gain must be a finite, positive 2-D array, got shape {np.shape(self.gain)}")
        origin = tuple(int(v) for v in np.asarray(self.origin_px).ravel())
        if len(origin) != 2:
            raise ValueError(f"flat field: origin_px must be (row, col), got {self.origin_px!r}")
        object.__setattr__(self, "gain", gain)
        object.__setattr__(self, "origin_px", origin)
        object.__setattr__(self, "frames", int(self.frames))

    def inverse_for(self, origin_px, shape) -> np.ndarray:
        """1 / F (float32, shape) for a ROI of that shape whose pixel (0, 0) is at origin_px on the sensor: F where the ROI
        overlaps the calibration's ROI, 1 elsewhere (module doc)."""
        rows, cols = int(shape[0]), int(shape[1])
        out = np.ones((rows, cols), dtype=np.float32)
        dr, dc = int(origin_px[0]) - self.origin_px[0], int(origin_px[1]) - self.origin_px[1]  # the ROI's pixel (0, 0) in gain's pixels
        r0, r1 = max(0, -dr), min(rows, self.gain.shape[0] - dr)
        c0, c1 = max(0, -dc), min(cols, self.gain.shape[1] - dc)
        if r0 < r1 and c0 < c1:
            out[r0:r1, c0:c1] = 1.0 / self.gain[r0 + dr:r1 + dr, c0 + dc:c1 + dc]
        return out


def flat_field_update(gain: np.ndarray, data_sums_e: np.ndarray, model_sums_e: np.ndarray) -> np.ndarray:
    """The next F of the alternating least squares: eq. 2 with the frames already divided by gain (data_sums_e the sums
    of frame / gain, model_sums_e those of the symmetric beads fitted to them, over the unmasked frames of each pixel),
    so F = gain x data / model; 1 where no frame measured a pixel; scaled to median 1."""
    ratio = np.divide(data_sums_e, model_sums_e, out=np.ones_like(data_sums_e, dtype=float), where=model_sums_e > 0)
    updated = np.asarray(gain, dtype=float) * ratio
    updated = np.where(np.isfinite(updated) & (updated > 0), updated, 1.0)
    return updated / np.median(updated)
