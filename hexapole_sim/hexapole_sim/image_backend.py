"""The camera measurement backend (pure, no rclpy): the frame the simulated camera
takes of the plant's exposure.

Geometry (hexapole_common.sensor_geometry): the sensor's centre images the
workspace origin, the focal plane passes through it, and image axes are
aligned with the measurement frame (x along columns, y along rows,
hexapole_sim.camera's convention). A frame holds one ROI of the sensor (by
default the tracking ROI about the origin; the simulator node moves it with
the bead, hexapole_common.roi_follower): a bead at measurement-frame position
p (bead + stage offset, as the plant's substep means already are) is imaged at
p minus the ROI centre's position, relative to focus. The tracker node maps
its result back through CameraInfo.roi and the same identity (IMAGE_TO_MEASUREMENT).

Motion blur: the expected image is the average of the images at the exposure's
substep mean positions (Measurement.substep_means_m). Noise: the camera's own
Generator, seeded from the simulator seed through a separate SeedSequence
stream, so the plant's draws (and the position backend's trajectory) are the
same with either backend.
"""

from __future__ import annotations

import numpy as np

from hexapole_common.sensor_geometry import Roi

from .camera import BeadCamera, CameraConfig, IlluminationDrift
from .optics import BeadOptics

CAMERA_STREAM = 1
"""SeedSequence spawn key of the camera noise (the plant uses the seed directly)."""

IMAGE_TO_MEASUREMENT = np.eye(3)
"""Rotation from the camera/tracker axes (x columns, y rows, z up from focus) to the measurement frame."""


def camera_rng(seed: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(int(seed), spawn_key=(CAMERA_STREAM,))))


class CameraBackend:
    """Renders the plant's delivered frame as a camera image (uint16/uint8 ADU, [row, col])."""

    def __init__(self, seed: int = 0, config: CameraConfig = CameraConfig(), optics: BeadOptics | None = None,
                 focus_m=(0.0, 0.0, 0.0), drift: IlluminationDrift = IlluminationDrift()) -> None:
        self.camera = BeadCamera(optics, config)
        self.config = config
        self.focus_m = np.asarray(focus_m, dtype=float)
        self.drift = drift
        self.rng = camera_rng(seed)

    def expected_image_e(self, substep_means_m, time_s: float = 0.0, roi: Roi | None = None) -> np.ndarray:
        """mu (e-) of one bead's exposure in a ROI of the sensor (default: the tracking ROI about the origin):
        substep_means_m (S, 3) in the measurement frame."""
        roi = self.config.sensor.centred_roi() if roi is None else roi
        positions = (np.atleast_2d(np.asarray(substep_means_m, dtype=float)) - self.focus_m) @ IMAGE_TO_MEASUREMENT
        positions[:, :2] -= self.config.sensor.roi_centre_m(roi)
        return self.camera.expected_image_e(positions, self.drift.scale(time_s), shape_px=roi.shape)

    def frame(self, substep_means_m, time_s: float = 0.0, roi: Roi | None = None) -> np.ndarray:
        """One noisy frame of the exposure in the ROI (default: the tracking ROI about the origin)."""
        return self.camera.sample_frame(self.expected_image_e(substep_means_m, time_s, roi), self.rng)
