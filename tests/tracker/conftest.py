"""Shared fixtures: the default simulated camera and a z model calibrated on it.

The calibration follows the paper (Sec. III-B): stage z from -9.4 to +9.4 um in
200 nm steps (19 calibration knots per 3.8 um, 95 in all). Per z it uses 12
frames (the paper: 100) at 4 sub-pixel bead positions, like a bead wandering
under 2-D control; fewer frames keep the test session short, and the model's
noise (1/sqrt(12) of one frame's) is part of the accuracy budget.
"""

import numpy as np
import pytest

from hexapole_sim.camera import BeadCamera
from hexapole_tracker.calibration import build_z_model
from hexapole_tracker.tracker import Tracker, TrackerConfig

CALIBRATION_Z_M = np.round(np.arange(-9.4, 9.4001, 0.2), 4) * 1e-6
CALIBRATION_OFFSETS_M = np.array([[13e-9, -27e-9], [-38e-9, 41e-9], [46e-9, 22e-9], [-9e-9, -49e-9]])
FRAMES_PER_OFFSET = 3


def calibration_stacks(camera, rng):
    for z in CALIBRATION_Z_M:
        frames = []
        for x, y in CALIBRATION_OFFSETS_M:
            mu = camera.expected_image_e([x, y, z])
            frames.extend(camera.sample_frames(mu, FRAMES_PER_OFFSET, rng))
        yield frames


@pytest.fixture(scope="session")
def camera():
    return BeadCamera()


@pytest.fixture(scope="session")
def z_model(camera):
    tracker = Tracker(TrackerConfig())
    return build_z_model(tracker, CALIBRATION_Z_M, calibration_stacks(camera, np.random.default_rng(20130402)))


@pytest.fixture(scope="session")
def z_model_without_radial_terms(camera):
    """The same calibration frames without the radial-offset terms (TrackerConfig.radial_offset_terms = 0)."""
    tracker = Tracker(TrackerConfig(radial_offset_terms=0))
    return build_z_model(tracker, CALIBRATION_Z_M, calibration_stacks(camera, np.random.default_rng(20130402)))


@pytest.fixture(scope="session")
def tracker(z_model):
    return Tracker(TrackerConfig(), z_model)
