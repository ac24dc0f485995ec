"""Acceptance on the cores (issue 3): static-bead precision against the paper and the
Cramer-Rao bound, accuracy against ground truth, and the calibrated range."""

import numpy as np
import pytest

from hexapole_tracker.cramer_rao import cramer_rao_std, fisher_information
from hexapole_tracker.tracker import TrackStatus

Z_POSITIONS_M = (-9.0e-6, -4.5e-6, 0.0, 4.5e-6, 9.0e-6)
N_STATIC = 200


def crb_xyz(camera, position):
    c = camera.config
    extra = c.read_noise_e**2 + c.gain_e_per_adu**2 / 12
    fisher = fisher_information(lambda th: camera.expected_image_e(th), position, [1e-9, 1e-9, 5e-9], extra)
    return cramer_rao_std(fisher)


@pytest.mark.parametrize("z", Z_POSITIONS_M)
def test_static_bead_precision_meets_paper_and_crb(camera, tracker, z):
    """200 frames of a fixed bead: sample std per axis <= paper (3, 3, 12 nm) and <= 1.5 CRB.

    The sample std of n = 200 normal values has relative standard error
    1/sqrt(2 n) = 5 %; the efficiency measured during development is 0.9-1.25
    CRB, so 1.5 CRB is more than 4 standard errors away from a false failure.
    """
    position = np.array([21e-9, -34e-9, z])
    mu = camera.expected_image_e(position)
    frames = camera.sample_frames(mu, N_STATIC, np.random.default_rng(int(1e3 + z * 1e7)))
    results = [tracker.track(f) for f in frames]
    assert all(r.status is TrackStatus.TRACKING for r in results)
    estimates = np.array([[r.x_m, r.y_m, r.z_m] for r in results])
    std = estimates.std(axis=0, ddof=1)
    bound = crb_xyz(camera, position)
    print(f"z={z*1e6:+.1f} um std {np.round(std*1e9, 2)} nm CRB {np.round(bound*1e9, 2)} nm ratio {np.round(std/bound, 2)}")
    assert np.all(std <= np.array([3e-9, 3e-9, 12e-9]))
    assert np.all(std <= 1.5 * bound)


def test_accuracy_over_the_calibrated_range(camera, tracker):
    """150 frames at random positions (x, y uniform +-1 um, z uniform +-9 um): RMS error <= 5 nm lateral, 10 nm axial."""
    rng = np.random.default_rng(7)
    errors = []
    for _ in range(150):
        truth = np.array([rng.uniform(-1e-6, 1e-6), rng.uniform(-1e-6, 1e-6), rng.uniform(-9e-6, 9e-6)])
        result = tracker.track(camera.sample_frame(camera.expected_image_e(truth), rng))
        assert result.status is TrackStatus.TRACKING, (truth, result)
        errors.append(np.array([result.x_m, result.y_m, result.z_m]) - truth)
    rms = np.sqrt(np.mean(np.square(errors), axis=0))
    print(f"RMS error {np.round(rms*1e9, 2)} nm")
    assert rms[0] <= 5e-9 and rms[1] <= 5e-9 and rms[2] <= 10e-9


def test_calibrated_range_and_beyond(camera, tracker, z_model):
    lo, hi = z_model.range_m
    assert hi - lo >= 18e-6
    rng = np.random.default_rng(11)
    for z in (-13e-6, -11e-6, -10e-6, -9.6e-6, 9.6e-6, 10e-6, 10.5e-6, 11e-6, 12e-6, 13e-6):
        result = tracker.track(camera.sample_frame(camera.expected_image_e([0.02e-6, 0.0, z]), rng))
        assert result.status is not TrackStatus.TRACKING, (z, result)
        assert np.isnan(result.z_m)
