"""The lateral fit always ends (bounded steps, no limit cycle at pixel centres), its capture range, and the
acceptance thresholds the calibration measures and stores in the z model (issue 11, items 1-2)."""

import numpy as np
import pytest

from hexapole_tracker.centroid import coarse_centre
from hexapole_tracker.tracker import Tracker, TrackerConfig, TrackStatus
from hexapole_tracker.z_model import FORMAT_VERSION, ZModel


def pixel_centre_m(camera, n_px: float) -> float:
    """A lateral position (m) that puts the bead exactly on a pixel centre n_px pixels from the ROI centre (which is a pixel corner)."""
    return (n_px + 0.5) * camera.config.pixel_size_m


def test_a_bead_on_a_pixel_centre_tracks_at_every_calibrated_z(camera, tracker, z_model):
    """Every knot of the calibration grid (95 z), bead exactly on a pixel centre: TRACKING, and the fit ends within
    max_iterations steps (before: 26 of 40 such frames LOST at z = +1.2 um, the fit hopping between two points)."""
    rng = np.random.default_rng(3)
    x, y = pixel_centre_m(camera, 2), pixel_centre_m(camera, -3)
    iterations = []
    for z in z_model.z_m[1:-1]:  # the end knots are the range's edges (OUT_OF_RANGE by definition)
        frame = camera.sample_frame(camera.expected_image_e([x, y, z]), rng)
        result = tracker.track(frame)
        assert result.status is TrackStatus.TRACKING, (z, result.reason)
        fit = tracker.lateral(frame).fit
        assert fit.converged and fit.iterations <= tracker.config.max_iterations
        iterations.append(fit.iterations)
        assert abs(result.x_m - x) < 3e-9 and abs(result.y_m - y) < 3e-9  # 3 nm: above 4 x the worst lateral std (0.7 nm)
    print(f"steps per frame: {np.bincount(iterations)}")


@pytest.mark.parametrize("z", [-9e-6, -6e-6, -3.5e-6, 0.0, 3.5e-6, 6e-6, 9e-6])
def test_capture_range_beyond_ten_pixels(camera, tracker, z):
    """A bead 1.0-1.5 um (10-15 px) off the ROI centre at every z: the coarse estimate (autoconvolution) lands within
    2 px of it and the tracker follows it to 3 nm (before: the start failed beyond about 3 px at |z| >= 3.5 um)."""
    rng = np.random.default_rng(int(50 + z * 1e6))
    c = camera.config
    for angle in np.linspace(0, 2 * np.pi, 6, endpoint=False):
        radius = rng.uniform(1.0e-6, 1.5e-6)
        x, y = radius * np.cos(angle), radius * np.sin(angle)
        frame = camera.sample_frame(camera.expected_image_e([x, y, z]), rng)
        image = (frame.astype(float) - c.offset_adu) * c.gain_e_per_adu
        binned = image.reshape(32, 4, 32, 4).mean(axis=(1, 3))
        start = np.array(coarse_centre(binned - np.median(binned)))
        truth_rc = np.array([(c.roi_px[0] - 1) / 2 + y / c.pixel_size_m, (c.roi_px[1] - 1) / 2 + x / c.pixel_size_m])
        assert np.abs(start - truth_rc).max() < 2.0, (start, truth_rc)
        result = tracker.track(frame)
        assert result.status is TrackStatus.TRACKING, result.reason
        assert abs(result.x_m - x) < 3e-9 and abs(result.y_m - y) < 3e-9 and abs(result.z_m - z) < 30e-9


def test_the_model_carries_its_measured_thresholds(tmp_path, z_model, camera):
    """Thresholds and residual statistics per knot, from the calibration frames, survive the file; the tracker
    applies them (the nearest knot's), scaled by threshold_scale, or the fixed values of the config."""
    stats = z_model.residual_statistics
    assert set(stats) == {"lateral_chi2_median", "lateral_chi2_max", "z_chi2_median", "z_chi2_max", "frames"}
    assert np.all(stats["frames"] == 12)
    assert np.all(z_model.max_lateral_chi2 >= 2 * stats["lateral_chi2_max"] - 1e-12)
    assert np.all(z_model.max_z_chi2 >= 2 * stats["z_chi2_max"] - 1e-12)
    # one clean, radially symmetric bead: the misfit per pixel is the photon noise's, about 1
    assert np.all(np.abs(stats["lateral_chi2_median"] - 1) < 0.1)
    path = tmp_path / "z.npz"
    z_model.save(path)
    again = ZModel.load(path)
    np.testing.assert_array_equal(again.max_lateral_chi2, z_model.max_lateral_chi2)
    np.testing.assert_array_equal(again.max_z_chi2, z_model.max_z_chi2)
    np.testing.assert_array_equal(again.bin_variance_e2, z_model.bin_variance_e2)
    for key in stats:
        np.testing.assert_array_equal(again.residual_statistics[key], stats[key])
    k = 40
    z = float(z_model.z_m[k]) + 0.05e-6
    assert Tracker(TrackerConfig(), again).thresholds_at(z) == (z_model.max_lateral_chi2[k], z_model.max_z_chi2[k])
    assert Tracker(TrackerConfig(threshold_scale=2.0), again).thresholds_at(z) == (2 * z_model.max_lateral_chi2[k], 2 * z_model.max_z_chi2[k])
    assert Tracker(TrackerConfig(max_lateral_chi2=5.0, max_z_chi2=7.0), again).thresholds_at(z) == (5.0, 7.0)
    # a threshold below what a good frame misfits makes it LOST: the thresholds are what decides
    frame = camera.sample_frame(camera.expected_image_e([0.0, 0.0, z]), np.random.default_rng(8))
    assert Tracker(TrackerConfig(), again).track(frame).status is TrackStatus.TRACKING
    assert Tracker(TrackerConfig(max_z_chi2=0.05), again).track(frame).status is TrackStatus.LOST
    assert Tracker(TrackerConfig(max_lateral_chi2=0.5), again).track(frame).status is TrackStatus.LOST


def test_old_and_unknown_model_files_are_refused_with_the_reason(tmp_path, z_model):
    path = tmp_path / "z.npz"
    z_model.save(path)
    with np.load(path) as data:
        fields = dict(data)
    old = {k: v for k, v in fields.items() if k in ("z_m", "profiles_e", "valid", "bin_width_px", "pixel_size_m", "roi_px")}
    np.savez(tmp_path / "v1.npz", format_version=1, **old)
    with pytest.raises(ValueError, match="format version 1.*calibrate-z"):
        ZModel.load(tmp_path / "v1.npz")
    np.savez(tmp_path / "v9.npz", **{**fields, "format_version": 9})
    with pytest.raises(ValueError, match="version 9 is not known"):
        ZModel.load(tmp_path / "v9.npz")
    no_thresholds = {k: v for k, v in fields.items() if k != "max_z_chi2"}
    np.savez(tmp_path / "bad.npz", **no_thresholds)
    with pytest.raises(ValueError, match="thresholds"):
        ZModel.load(tmp_path / "bad.npz")
    assert int(fields["format_version"]) == FORMAT_VERSION
