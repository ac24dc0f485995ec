"""The flat field (hexapole_tracker.flat_field, docs/tracking.md "The flat field"): its ROI bookkeeping, the model file,
and its measurement by the calibration from frames at several lateral positions of the bead."""

import numpy as np
import pytest

from hexapole_tracker.calibration import measure_flat_field
from hexapole_tracker.flat_field import MIN_CENTRE_SPREAD_PX, FlatField
from hexapole_tracker.tracker import Tracker, TrackerConfig
from hexapole_tracker.z_model import ZModel

ROI = (128, 128)


def speck_and_gradient(shape=ROI, centre_rc=(79.0, 50.0), sigma_px=8.6, depth=0.03, gradient=0.02):
    """A sensor's F: a 3 % speck of dust (sigma 0.86 um, 2.1 um from the ROI centre, as the dust scenario's speck 1)
    on a 2 % illumination gradient across the ROI."""
    rows, cols = np.mgrid[0:shape[0], 0:shape[1]]
    speck = 1.0 - depth * np.exp(-((rows - centre_rc[0]) ** 2 + (cols - centre_rc[1]) ** 2) / (2 * sigma_px**2))
    return speck * (1.0 + gradient * (cols / (shape[1] - 1) - 0.5))


def noise_free_frame(camera, mu_e):
    """mu in ADU, rounded (quantisation the only noise: 0.14 e- rms)."""
    c = camera.config
    return np.round(mu_e / c.gain_e_per_adu + c.offset_adu).astype(np.uint16)


def test_inverse_for_a_roi_elsewhere_on_the_sensor():
    gain = np.linspace(0.9, 1.1, 12, dtype=np.float32).reshape(3, 4)
    flat = FlatField(gain, origin_px=(10, 20))
    assert np.array_equal(flat.inverse_for((10, 20), (3, 4)), 1 / gain)
    shifted = flat.inverse_for((11, 18), (3, 4))  # one row down, two columns left
    assert np.array_equal(shifted[:2, 2:], 1 / gain[1:, :2])
    assert np.all(shifted[2, :] == 1) and np.all(shifted[:, :2] == 1)
    assert np.all(flat.inverse_for((100, 100), (3, 4)) == 1)  # no overlap: 1


@pytest.mark.parametrize("gain", [np.zeros((4, 4)), np.full((4, 4), np.nan), np.ones(4)])
def test_a_bad_flat_field_is_refused(gain):
    with pytest.raises(ValueError, match="flat field"):
        FlatField(gain)


def test_the_tracker_divides_by_the_part_of_the_flat_field_its_roi_overlaps(camera):
    gain = speck_and_gradient().astype(np.float32)
    tracker = Tracker(TrackerConfig(), flat_field=FlatField(gain, origin_px=(960, 960)))
    frame = noise_free_frame(camera, camera.expected_image_e([0.0, 0.0, 1e-6]))
    plain = Tracker(TrackerConfig()).photoelectrons(frame)[0]
    assert np.allclose(tracker.photoelectrons(frame)[0], plain / gain, rtol=1e-6)  # None: the calibration's ROI
    moved = tracker.photoelectrons(frame, (965, 957))[0]  # the ROI 5 rows down and 3 columns left on the sensor
    assert np.allclose(moved[:-5, 3:], plain[:-5, 3:] / gain[5:, :-3], rtol=1e-6)
    assert np.array_equal(moved[-5:, :], plain[-5:, :]) and np.array_equal(moved[:, :3], plain[:, :3])


def test_the_model_file_keeps_the_flat_field_and_older_files_have_none(z_model, tmp_path):
    flat = FlatField(speck_and_gradient(), origin_px=(960, 960), frames=760)
    with_flat = ZModel(z_model.z_m, z_model.profiles_e, z_model.valid, z_model.bin_width_px, z_model.pixel_size_m, z_model.roi_px,
                       max_lateral_chi2=z_model.max_lateral_chi2, max_z_chi2=z_model.max_z_chi2, flat_field=flat)
    with_flat.save(tmp_path / "flat.npz")
    loaded = ZModel.load(tmp_path / "flat.npz").flat_field
    assert np.array_equal(loaded.gain, flat.gain) and loaded.origin_px == (960, 960) and loaded.frames == 760
    assert np.allclose(Tracker(TrackerConfig(), ZModel.load(tmp_path / "flat.npz")).photoelectrons(
        np.full(ROI, 1100, dtype=np.uint16))[0], (1100 * 0.5 - 50) / flat.gain, rtol=1e-6)
    z_model.save(tmp_path / "plain.npz")  # a model without the field (as every file before it)
    assert ZModel.load(tmp_path / "plain.npz").flat_field is None
    with pytest.raises(ValueError, match="flat field"):
        ZModel(z_model.z_m, z_model.profiles_e, z_model.valid, z_model.bin_width_px, z_model.pixel_size_m, z_model.roi_px,
               flat_field=FlatField(np.ones((64, 64))))
    with pytest.raises(ValueError, match="flat field"):
        Tracker(TrackerConfig(), flat_field=FlatField(np.ones((64, 64))))
    fields = dict(np.load(tmp_path / "flat.npz"))
    fields["flat_field_gain"] = np.zeros(ROI)  # a damaged file
    np.savez(tmp_path / "damaged.npz", **fields)
    with pytest.raises(ValueError, match="damaged.npz: flat field"):
        ZModel.load(tmp_path / "damaged.npz")


def test_the_calibration_separates_a_speck_from_the_bead_when_the_bead_moves(camera):
    """Frames at 3 z and 16 lateral positions within +-1 um of a sensor with a 3 % speck 2.1 um from the centre on a 2 %
    gradient (noise: quantisation only, so what is left is the separation's own error). The measured F has the speck's
    depth (against the ring 3 um from it) within 10 % and leaves under a fifth of the RMS departure that F = 1 leaves
    (measured: 4 % and 0.12; what is left sits where the bead sat, its own departure from the interpolated symmetric
    model). The same sensor with the bead within +-50 nm gives no flat field: it cannot be told from the bead."""
    truth = speck_and_gradient()
    rng = np.random.default_rng(5)
    tracker = Tracker(TrackerConfig())
    frames = [noise_free_frame(camera, camera.expected_image_e([x, y, z]) * truth)
              for z in (-6e-6, 0.0, 6e-6) for x, y in rng.uniform(-1e-6, 1e-6, (16, 2))]
    flat = measure_flat_field(tracker, frames)
    assert flat is not None and flat.frames == len(frames) and flat.origin_px == (960, 960)
    measured, expected = flat.gain / np.median(flat.gain), truth / np.median(truth)
    rows, cols = np.mgrid[0:ROI[0], 0:ROI[1]]
    ring = np.abs(np.hypot(rows - 79, cols - 50) - 30) < 1
    depth, true_depth = measured[ring].mean() - measured[79, 50], expected[ring].mean() - expected[79, 50]
    left, without = np.sqrt(np.mean((measured / expected - 1) ** 2)), np.sqrt(np.mean((expected - 1) ** 2))
    print(f"speck depth {depth:.4f} (true {true_depth:.4f}); RMS departure left {left:.2e} (F = 1: {without:.2e})")
    assert abs(depth / true_depth - 1) <= 0.1
    assert left <= 0.2 * without
    still = [noise_free_frame(camera, camera.expected_image_e([x, y, z]) * truth)
             for z in (-6e-6, 0.0, 6e-6) for x, y in rng.uniform(-50e-9, 50e-9, (4, 2))]
    assert 50e-9 / 100e-9 < MIN_CENTRE_SPREAD_PX
    assert measure_flat_field(tracker, still) is None
