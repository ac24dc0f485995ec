"""The tracker node's start-up checks and image conversion (no node started)."""

from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Time

from hexapole_common.image_messages import image_message
from hexapole_tracker.tracker_node import DEFAULTS, image_to_array, load_tracker
from hexapole_tracker.z_model import read_metadata


@pytest.fixture(scope="module")
def model_file(z_model, tmp_path_factory):
    path = tmp_path_factory.mktemp("zm") / "z.npz"
    z_model.save(path, {"pixel_size_m": 100e-9, "note": "test"})
    return path


def test_load_tracker_refuses_missing_corrupt_and_mismatched_models(model_file, tmp_path):
    assert load_tracker(dict(DEFAULTS, z_model_file=str(model_file))).z_model is not None
    assert read_metadata(model_file)["note"] == "test"
    with pytest.raises(ValueError, match="not set"):
        load_tracker(dict(DEFAULTS))
    with pytest.raises(ValueError, match="does not exist"):
        load_tracker(dict(DEFAULTS, z_model_file=str(tmp_path / "none.npz")))
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(model_file.read_bytes()[:200])
    with pytest.raises(ValueError, match="cannot read"):
        load_tracker(dict(DEFAULTS, z_model_file=str(corrupt)))
    with pytest.raises(ValueError, match="pixel size"):
        load_tracker(dict(DEFAULTS, z_model_file=str(model_file), pixel_size_m=108e-9))


def test_image_round_trip_and_malformed_images(camera, tracker):
    frame = camera.sample_frame(camera.expected_image_e([20e-9, -30e-9, 1e-6]), np.random.default_rng(1))
    msg = image_message(frame, "mono16", Time(sec=1, nanosec=5_000_000), "hexapole_camera")
    back = image_to_array(msg, "mono16")
    np.testing.assert_array_equal(back, frame)
    result = tracker.track(back)
    assert result.status.name == "TRACKING" and abs(result.z_m - 1e-6) < 20e-9
    assert image_to_array(msg, "mono8") is None
    msg.step = 10
    assert image_to_array(msg, "mono16") is None


def test_lateral_only_needs_no_z_model(model_file):
    tracker = load_tracker(dict(DEFAULTS, lateral_only=True))
    assert tracker.z_model is None and tracker.config.roi_px == (128, 128)
    assert load_tracker(dict(DEFAULTS, lateral_only=True, roi_px=(96, 112))).config.roi_px == (96, 112)
    assert load_tracker(dict(DEFAULTS, lateral_only=True, z_model_file=str(model_file))).z_model is None  # given but not used


def test_threshold_parameters_default_to_the_model_s_values(model_file, z_model):
    """max_lateral_chi2 / max_z_chi2 = 0 (the defaults): the thresholds the calibration stored, at each z; a positive
    value replaces them at every z; threshold_scale multiplies the model's."""
    k = 30
    z = float(z_model.z_m[k])
    stored = (float(z_model.max_lateral_chi2[k]), float(z_model.max_z_chi2[k]))
    assert load_tracker(dict(DEFAULTS, z_model_file=str(model_file))).thresholds_at(z) == stored
    assert load_tracker(dict(DEFAULTS, z_model_file=str(model_file), max_z_chi2=7.0)).thresholds_at(z) == (stored[0], 7.0)
    assert load_tracker(dict(DEFAULTS, z_model_file=str(model_file), threshold_scale=1.5)).thresholds_at(z) == (
        1.5 * stored[0], 1.5 * stored[1])
    assert load_tracker(dict(DEFAULTS, z_model_file=str(model_file), weight_by_calibrated_spread=True)).config.weight_by_calibrated_spread
    assert load_tracker(dict(DEFAULTS, z_model_file=str(model_file))).mask_sigma == z_model.mask_sigma  # the calibration's choice
    assert load_tracker(dict(DEFAULTS, z_model_file=str(model_file), mask_sigma=4.0, mask_box_px=7)).mask_sigma == 4.0
    with pytest.raises(ValueError, match="mask_box_px"):
        load_tracker(dict(DEFAULTS, z_model_file=str(model_file), mask_box_px=0))


def test_frame_check_thresholds_are_node_parameters(model_file, camera):
    """Every threshold that makes a frame LOST before the fits is a node parameter (TrackerConfig's default); a frame that
    passes with the defaults is LOST as too dark once min_background_e is above its background; out-of-range values are refused."""
    frame = camera.sample_frame(camera.expected_image_e([20e-9, -30e-9, 1e-6]), np.random.default_rng(2))
    assert load_tracker(dict(DEFAULTS, z_model_file=str(model_file))).track(frame).status.name == "TRACKING"
    darker = load_tracker(dict(DEFAULTS, z_model_file=str(model_file), min_background_e=10 * camera.config.background_e))
    assert darker.config.min_background_e == 10 * camera.config.background_e
    result = darker.track(frame)
    assert result.status.name == "LOST" and "too dark" in result.reason
    assert load_tracker(dict(DEFAULTS, z_model_file=str(model_file), edge_margin_px=12.0, max_iterations=5)).config.max_iterations == 5
    with pytest.raises(ValueError, match="max_saturated_fraction"):
        load_tracker(dict(DEFAULTS, z_model_file=str(model_file), max_saturated_fraction=1.5))
    with pytest.raises(ValueError, match="min_bead_bins"):
        load_tracker(dict(DEFAULTS, z_model_file=str(model_file), min_bead_bins=0))
