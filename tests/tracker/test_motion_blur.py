"""A bead that moved during the exposure is tracked (blurred_match.py), on the simulator's two-exposure blur and on a
continuous streak the simulator never renders; without the blur model the same frames at the focus are LOST."""

import numpy as np
import pytest

from hexapole_tracker.blurred_match import lateral_chi2_blurred
from hexapole_tracker.tracker import Tracker, TrackerConfig, TrackStatus

PIXEL_M = 100e-9


def blurred_frames(camera, z_m, path_m, count, rng):
    """count frames of a bead at z_m whose exposure averages the offsets path_m (P, 2) along a random direction about a
    random centre within 50 nm of the ROI centre; (frames, true centres)."""
    frames, centres = [], []
    for _ in range(count):
        angle = rng.uniform(0, 2 * np.pi)
        centre = np.array([rng.uniform(-50e-9, 50e-9), rng.uniform(-50e-9, 50e-9), z_m])
        direction = np.array([np.cos(angle), np.sin(angle), 0.0])
        positions = centre + np.asarray(path_m)[:, None] * direction
        frames.append(camera.sample_frame(camera.expected_image_e(positions), rng))
        centres.append(centre)
    return frames, np.array(centres)


def track_all(tracker, frames):
    results = [tracker.track(frame) for frame in frames]
    return results, np.array([[r.x_m, r.y_m, r.z_m] for r in results])


@pytest.mark.parametrize("z_m", [-5e-6, 0.0, 5e-6])
def test_two_exposures_125_nm_apart_track_at_every_z(camera, tracker, z_m):
    """50 um/s with the simulator's two sub-steps of 2.5 ms: every frame TRACKING, z within 10 nm rms at the focus and
    25 nm elsewhere (the plain match accepts some such frames with their bias), x and y within 2 nm."""
    frames, truth = blurred_frames(camera, z_m, [-62.5e-9, 62.5e-9], 24, np.random.default_rng(7))
    results, xyz = track_all(tracker, frames)
    assert all(r.status is TrackStatus.TRACKING for r in results), [r.reason for r in results if r.reason]
    rms = np.sqrt(np.mean((xyz - truth) ** 2, axis=0))
    assert rms[0] < 2e-9 and rms[1] < 2e-9
    assert rms[2] < (10e-9 if z_m == 0 else 25e-9), rms


def test_without_the_blur_model_the_focus_loses_them(camera, z_model):
    """The same blur at the focus, motion_blur off: the radius vector fails the z threshold (most frames LOST)."""
    plain = Tracker(TrackerConfig(motion_blur=False), z_model)
    frames, _ = blurred_frames(camera, 0.0, [-62.5e-9, 62.5e-9], 24, np.random.default_rng(7))
    results, _ = track_all(plain, frames)
    lost = [r for r in results if r.status is TrackStatus.LOST]
    assert len(lost) > len(results) // 2 and all("radius vector" in r.reason for r in lost)


def test_a_continuous_streak_gives_its_blur_and_z(camera, tracker):
    """A uniform 200 nm streak (a camera's continuous exposure; not the simulator's model): TRACKING, and where the
    blurred match was used its beta is the streak's L^2 / 48 within 30 %."""
    length_m = 200e-9
    frames, truth = blurred_frames(camera, 0.0, np.linspace(-length_m / 2, length_m / 2, 21), 24, np.random.default_rng(8))
    results, xyz = track_all(tracker, frames)
    assert all(r.status is TrackStatus.TRACKING for r in results), [r.reason for r in results if r.reason]
    blurred = np.array([r.blur_px2 for r in results if r.blur_px2 > 0])
    assert blurred.size >= len(results) // 2
    expected = (length_m / PIXEL_M) ** 2 / 48
    assert abs(np.median(blurred) / expected - 1) < 0.3, (np.median(blurred), expected)
    assert np.sqrt(np.mean((xyz[:, 2] - truth[:, 2]) ** 2)) < 10e-9


def test_a_blur_beyond_the_model_is_lost_not_misplaced(camera, tracker):
    """Two exposures 600 nm apart (240 um/s): beyond the second-order model. Frames are LOST, and any that is tracked has
    its z within 100 nm: never a wrong position as TRACKING."""
    frames, truth = blurred_frames(camera, -5e-6, [-300e-9, 300e-9], 16, np.random.default_rng(9))
    results, xyz = track_all(tracker, frames)
    tracked = np.array([r.status is TrackStatus.TRACKING for r in results])
    assert tracked.sum() <= len(results) // 4
    assert np.all(np.abs(xyz[tracked, 2] - truth[tracked, 2]) < 100e-9)


def test_the_lateral_misfit_of_a_blurred_bead_is_its_quadrupole(camera, tracker):
    """Two exposures 250 nm apart at the focus fail the symmetric fit's lateral threshold; with the blur's quadrupole
    term (2) fitted out the misfit is that of a clean bead again, with an amplitude near b^2 / 16. A bead beside another
    (not of the form (2)) keeps its misfit."""
    config = tracker.config
    limit = tracker.thresholds_at(0.0)[0]
    frames, _ = blurred_frames(camera, 0.0, [-125e-9, 125e-9], 12, np.random.default_rng(10))
    symmetric, corrected, amplitudes = [], [], []
    for frame in frames:
        image, _, _ = tracker.photoelectrons(frame)
        fit = Tracker(TrackerConfig(motion_blur=False), tracker.z_model).lateral(frame)
        symmetric.append(fit.lateral_chi2)  # LOST: the symmetric misfit is above the limit
        lateral = tracker.lateral(frame)
        corrected.append(lateral.fit.chi2)
        amplitudes.append(lateral_chi2_blurred(image, lateral.fit, config.bin_width_px, config.lateral_half_width_px,
                                               config.extra_variance_e2)[1])
    assert min(symmetric) > limit
    assert max(corrected) < limit and np.median(corrected) < 1.5
    assert abs(np.median(amplitudes) / (2.5 ** 2 / 16) - 1) < 0.3
    mu = camera.expected_image_e([-2.5e-6, 0.3e-6, 1e-6]) + camera.expected_image_e([2.5e-6, -1.0e-6, 0.0]) - camera.config.background_e
    assert tracker.track(camera.sample_frame(mu, np.random.default_rng(2))).status is TrackStatus.LOST
