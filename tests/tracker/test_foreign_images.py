"""Calibrate and track, with default settings, on images with the imperfections of real microscopes
(hexapole_sim.microscope_imperfections, each at its documented strength; issue 11, items 1 and 3).

Per imperfection: a calibration like the paper's (stage -9.4 .. +9.4 um in 200 nm steps) with 8 frames per step
at 4 lateral positions, each drawn uniformly within +-1 um (the bead stepped laterally between them, so that the
calibration measures the sensor's flat field: dust and illumination that stay put while the bead moves,
hexapole_tracker.flat_field); then N_TRACK frames at random
positions (x, y uniform within +-1 um: random sub-pixel phases and lateral offsets; z uniform within +-9 um)
and N_BEYOND frames 0.1-3 um beyond the calibrated range. Acceptance (the issue's): calibration succeeds;
at least 99 % of the frames TRACKING (with N_TRACK = 100: at most 1 frame not TRACKING); RMS error at most
5 nm lateral and 10 nm axial over the TRACKING frames; no frame beyond the range TRACKING.
The sample size: the acceptance is about the microscope, not about the sample, so the RMS that is checked is an upper
confidence bound, sqrt(m + 2 s / sqrt(N)) with m the mean squared error of the N TRACKING frames and s the standard
deviation of their squared errors (2 standard errors of m: one-sided 98 %). A Gaussian error gives s = sqrt(2) m, so with
N = 100 the bound is 1.13 times the RMS; a tail of a few large errors (astigmatism before its fix: 20-30 nm at some
sub-pixel positions, 6-11 nm RMS from sample to sample) raises s and with it the bound, which a plain RMS of one sample
could pass by luck. Astigmatism, where that tail was, has N_TRACK_LARGE frames (its bound then 1.06 RMS for Gaussian
errors); the 99 % bound is checked on the sample itself.
The default settings include the z model's angular structure (the 4-fold and 8-fold rings, astigmatism: the inner bins'
prediction for each frame's sampling of the directions) and the masking of what is not the bead (dust, hot pixels, the
second bead), docs/tracking.md. The angularly structured scenarios also run with weight_by_calibrated_spread (the z fit
down-weights the bins the calibration found spread), the option that closed the 4-fold ring's gap before the angular
structure did. A known gap with the default settings is marked xfail(strict=True) with its numbers in KNOWN_GAPS
(none today; dust and hot pixels was one until the calibration measured the flat field: its bound was 10.8 nm z with a
calibration at one lateral position): it fails, and the mark fails as soon as it passes.
"""

import dataclasses
import functools

import numpy as np
import pytest

from hexapole_sim.microscope_imperfections import DOCUMENTED, documented_scene
from hexapole_tracker.calibration import build_z_model
from hexapole_tracker.tracker import Tracker, TrackStatus
from hexapole_bringup.z_calibration_run import tracker_config_for

CALIBRATION_Z_M = np.round(np.arange(-9.4, 9.4001, 0.2), 4) * 1e-6
POSITIONS_PER_STEP, FRAMES_PER_POSITION = 4, 2
CALIBRATION_LATERAL_M = 1e-6  # the calibration's lateral positions within +-this (the flat field needs the bead to move)
N_TRACK, N_BEYOND = 100, 12
N_TRACK_LARGE = {"astigmatism": 400}  # imperfections with a larger sample (the module doc)
CONFIDENCE_SE = 2.0  # the RMS checked: the upper bound of mean squared error + this many of its standard errors

KNOWN_GAPS: dict = {}  # (name, spread-weighted) -> reason, with the numbers measured (none today; the module doc)
SPREAD_WEIGHTED = ("astigmatism", "ring_modulation_4", "ring_modulation_8")


def scenario(name, spread):
    gap = KNOWN_GAPS.get((name, spread))
    marks = [pytest.mark.xfail(strict=True, reason=gap)] if gap else []
    return pytest.param(name, spread, marks=marks, id=f"{name}{'-spread_weighted' if spread else ''}")


@functools.lru_cache(maxsize=1)
def scenario_data(name):
    """The calibrated tracker, the frames at random positions with their truth, and the frames beyond the range, of one
    imperfection; kept for the next test (the spread-weighted variant tracks the same frames with the same model)."""
    scene = documented_scene(name)
    rng = np.random.default_rng(sorted(DOCUMENTED).index(name) + 100)
    config = tracker_config_for(scene.camera_config)
    stacks = scene.calibration_stacks(CALIBRATION_Z_M, POSITIONS_PER_STEP, FRAMES_PER_POSITION, rng, wander_m=CALIBRATION_LATERAL_M)
    # raises (the test fails) if the calibration refuses the frames
    model = build_z_model(Tracker(config), CALIBRATION_Z_M, stacks, min_frames=POSITIONS_PER_STEP * FRAMES_PER_POSITION - 2)
    n = N_TRACK_LARGE.get(name, N_TRACK)
    truth = np.column_stack([rng.uniform(-1e-6, 1e-6, n), rng.uniform(-1e-6, 1e-6, n), rng.uniform(-9e-6, 9e-6, n)])
    frames = [scene.sample_frame(scene.expected_image_e(t), rng) for t in truth]
    beyond = []
    for _ in range(N_BEYOND):
        z = rng.choice([-1.0, 1.0]) * (9.4e-6 + rng.uniform(0.1e-6, 3.0e-6))
        beyond.append(scene.sample_frame(scene.expected_image_e([rng.uniform(-1e-6, 1e-6), rng.uniform(-1e-6, 1e-6), z]), rng))
    return Tracker(config, model), truth, frames, beyond


# the spread-weighted variants right after their default-settings test, so that the cached data serve both
CASES = [case for name in DOCUMENTED for case in [scenario(name, False)] + ([scenario(name, True)] if name in SPREAD_WEIGHTED else [])]


@pytest.mark.slow  # about 10 min on 2 cores: 8 calibrations of 760 rendered frames and 1300 frames tracked (scripts/test --all)
@pytest.mark.parametrize("name, spread", CASES)
def test_calibrate_and_track_on_an_imperfect_microscope(name, spread):
    tracker, truth, frames, beyond_frames = scenario_data(name)
    if spread:
        tracker = Tracker(dataclasses.replace(tracker.config, weight_by_calibrated_spread=True), tracker.z_model)
    statuses, errors = [], []
    for t, frame in zip(truth, frames):
        result = tracker.track(frame)
        statuses.append(result.status)
        if result.status is TrackStatus.TRACKING:
            errors.append(np.array([result.x_m, result.y_m, result.z_m]) - t)
    beyond = [tracker.track(frame).status for frame in beyond_frames]
    tracking = sum(s is TrackStatus.TRACKING for s in statuses)
    bound = rms_upper_bound(np.array(errors)) if len(errors) > 1 else np.full(3, np.inf)
    rms = np.sqrt(np.mean(np.square(errors), axis=0)) if errors else np.full(3, np.inf)
    worst = np.max(np.abs(errors), axis=0) if errors else np.full(3, np.inf)
    print(f"\n{name}{' (spread-weighted)' if spread else ''}: {tracking}/{len(frames)} TRACKING, RMS {np.round(rms * 1e9, 2)} nm "
          f"(upper bound {np.round(bound * 1e9, 2)}, largest {np.round(worst * 1e9, 1)}), "
          f"beyond the range {beyond.count(TrackStatus.TRACKING)} of {N_BEYOND} TRACKING")
    assert tracking >= 0.99 * len(frames)
    assert bound[0] <= 5e-9 and bound[1] <= 5e-9 and bound[2] <= 10e-9
    assert TrackStatus.TRACKING not in beyond


def rms_upper_bound(errors: np.ndarray) -> np.ndarray:
    """Per axis, sqrt(m + CONFIDENCE_SE s / sqrt(N)): m the mean of the N squared errors, s their sample std (module doc)."""
    squared = np.square(errors)
    return np.sqrt(squared.mean(axis=0) + CONFIDENCE_SE * squared.std(axis=0, ddof=1) / np.sqrt(len(squared)))


def test_rms_upper_bound_rises_with_a_tail():
    """The bound is the RMS times about sqrt(1 + 2 sqrt(2 / N)) for Gaussian errors, and far more with a few outliers."""
    rng = np.random.default_rng(3)
    gaussian = rng.normal(0.0, 4e-9, (400, 3))
    assert np.allclose(rms_upper_bound(gaussian) / np.sqrt(np.mean(gaussian**2, axis=0)), np.sqrt(1 + 2 * np.sqrt(2 / 400)), rtol=0.03)
    tailed = gaussian.copy()
    tailed[:4, 2] = 30e-9  # 1 % of the frames 30 nm off: RMS 5.0 instead of 4.0 nm, its bound 1.17 times that instead of 1.07
    assert rms_upper_bound(tailed)[2] / np.sqrt(np.mean(tailed[:, 2] ** 2)) > 1.12
