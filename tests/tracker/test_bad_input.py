"""Bad frames give LOST with a reason (never a NaN as TRACKING); bad z model files fail at load."""

import numpy as np
import pytest

from hexapole_common.sensor_geometry import SensorGeometry
from hexapole_tracker.tracker import Tracker, TrackerConfig, TrackStatus
from hexapole_tracker.z_model import ZModel


@pytest.fixture(scope="module")
def good_frame(camera):
    return camera.sample_frame(camera.expected_image_e([0.0, 0.0, 1e-6]), np.random.default_rng(0))


def assert_lost(result, word):
    assert result.status is TrackStatus.LOST
    assert word in result.reason
    assert np.isnan(result.x_m) and np.isnan(result.z_m)


def test_good_frame_tracks(tracker, good_frame):
    result = tracker.track(good_frame)
    assert result.status is TrackStatus.TRACKING and np.isfinite([result.x_m, result.y_m, result.z_m]).all()


def test_wrong_encoding_and_size(tracker, good_frame):
    assert_lost(tracker.track(good_frame.astype(np.uint8)), "encoding")
    assert_lost(tracker.track(good_frame.astype(float)), "encoding")
    assert_lost(tracker.track(np.full((96, 96), np.nan)), "encoding")
    assert_lost(tracker.track(good_frame[:100]), "size")
    assert_lost(tracker.track([[1, 2], [3, 4]]), "encoding")


def test_dark_and_saturated_frames(tracker, good_frame):
    assert_lost(tracker.track(np.full_like(good_frame, 100)), "dark")
    assert_lost(tracker.track(np.zeros_like(good_frame)), "dark")
    assert_lost(tracker.track(np.full_like(good_frame, 65535)), "saturated")
    frame = good_frame.copy()
    frame[60:62, 60:62] = 65535
    assert_lost(tracker.track(frame), "saturated")


def test_no_bead(camera, tracker):
    flat = np.full(camera.config.roi_px, camera.config.background_e)
    assert_lost(tracker.track(camera.sample_frame(flat, np.random.default_rng(1))), "no bead")


@pytest.mark.parametrize("z2", [0.0, 6e-6])
def test_two_beads(camera, tracker, z2):
    mu = camera.expected_image_e([-2.5e-6, 0.3e-6, 1e-6]) + camera.expected_image_e([2.5e-6, -1.0e-6, z2])
    mu -= camera.config.background_e
    assert_lost(tracker.track(camera.sample_frame(mu, np.random.default_rng(2))), "")


def test_bead_at_roi_edge_is_lost(camera, tracker):
    frame = camera.sample_frame(camera.expected_image_e([6.0e-6, 0.0, 0.0]), np.random.default_rng(3))
    assert tracker.track(frame).status is TrackStatus.LOST


def test_z_model_round_trip(tmp_path, z_model, tracker, good_frame):
    path = tmp_path / "z.npz"
    z_model.save(path)
    again = Tracker(TrackerConfig(), ZModel.load(path))
    assert again.track(good_frame) == tracker.track(good_frame)


def test_corrupt_or_mismatched_z_model(tmp_path, z_model):
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a z model")
    with pytest.raises(ValueError, match="cannot read"):
        ZModel.load(garbage)
    broken = tmp_path / "nan.npz"
    profiles = z_model.profiles_e.copy()
    profiles[3, np.flatnonzero(z_model.valid)[5]] = np.nan
    ZModel(z_model.z_m, z_model.profiles_e, z_model.valid, 0.25, 100e-9, (128, 128)).save(broken)
    with np.load(broken) as data:
        fields = dict(data)
    fields["profiles_e"] = profiles
    np.savez(broken, **fields)
    with pytest.raises(ValueError, match="finite"):
        ZModel.load(broken)
    fields["profiles_e"] = z_model.profiles_e[:-1]
    np.savez(broken, **fields)
    with pytest.raises(ValueError, match="match"):
        ZModel.load(broken)
    with pytest.raises(ValueError, match="roi"):
        Tracker(TrackerConfig(roi_px=(96, 96)), z_model)
    with pytest.raises(ValueError, match="pixel size"):
        Tracker(TrackerConfig(SensorGeometry(pixel_size_m=108e-9)), z_model)


def test_tracker_defaults_describe_the_simulated_camera(camera):
    c, t = camera.config, TrackerConfig()
    assert (tuple(t.roi_px), t.pixel_size_m, t.bit_depth, t.gain_e_per_adu, t.offset_adu, t.read_noise_e) == (
        tuple(c.roi_px), c.pixel_size_m, c.bit_depth, c.gain_e_per_adu, c.offset_adu, c.read_noise_e)
    assert t.saturation_adu == c.full_well_e / c.gain_e_per_adu + c.offset_adu
    assert t.encoding == c.encoding
    assert t.sensor == c.sensor  # one camera description: the simulator's SensorGeometry is the tracker's


def test_tracker_config_refuses_what_is_not_a_camera_and_roi():
    with pytest.raises(ValueError, match="SensorGeometry"):
        TrackerConfig(sensor=(2048, 2048))
    with pytest.raises(ValueError, match="at least 32"):
        TrackerConfig(roi_px=(16, 128))
    assert TrackerConfig(SensorGeometry(roi_px=(96, 96))).roi_px == (96, 96)  # the sensor's tracking ROI unless given
