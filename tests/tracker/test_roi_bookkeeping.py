"""Issue 10: ROI bookkeeping over the whole sensor. For random bead positions anywhere a tracking ROI fits on the
2048 x 2048 px sensor, the tracker's position from a 128 px ROI image plus its CameraInfo.roi equals the position
from the full sensor frame within 0.5 nm.

The frames are noise-free (mu in ADU, rounded), so that both measurements see the same pixel values and any
difference is bookkeeping: the ROI rendered by the simulator's camera backend must be the full frame's pixels
under CameraInfo.roi (bit for bit), and the tracker node's mapping (image_window of the CameraInfo) must put
the bead where the full frame (searched and cut as the node does with a search frame) puts it. The ROI is placed
off the bead by up to 12 px, as a ROI that follows with a lag would be.
"""

from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Time

from hexapole_sim.camera import CameraConfig
from hexapole_sim.image_backend import CameraBackend
from hexapole_common.image_messages import camera_info_message, image_window
from hexapole_common.sensor_geometry import Roi, SensorGeometry
from hexapole_tracker.tracker import TrackStatus
from hexapole_tracker.tracker_node import tracking_crop

SENSOR = SensorGeometry()
POSITIONS = 12


def adu(mu: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(mu / SENSOR.gain_e_per_adu + SENSOR.offset_adu), 0, SENSOR.max_adu).astype(np.uint16)


def measured_m(tracker, image: np.ndarray, roi: Roi) -> np.ndarray:
    result = tracker.track(image)
    assert result.status == TrackStatus.TRACKING, result.reason
    info = camera_info_message(SENSOR.sensor_px, SENSOR.pixel_size_m, Time(sec=1), "hexapole_camera", roi)
    window = image_window(info, image.shape, SENSOR.pixel_size_m)
    return np.array([*window.to_measurement_m(result.x_m, result.y_m), result.z_m])


def test_roi_image_plus_camera_info_equals_the_full_frame(tracker):
    backend = CameraBackend(config=CameraConfig(SENSOR))
    rng = np.random.default_rng(10)
    reach = SENSOR.trackable_half_width_m - 12 * SENSOR.pixel_size_m
    full_roi = Roi(0, 0, SENSOR.sensor_px[1], SENSOR.sensor_px[0])
    errors = []
    for _ in range(POSITIONS):
        truth = np.array([rng.uniform(-reach[0], reach[0]), rng.uniform(-reach[1], reach[1]), rng.uniform(-8e-6, 8e-6)])
        full = adu(backend.expected_image_e(truth, roi=full_roi))
        crop, where = tracking_crop(full, SENSOR.roi_px)
        from_full = measured_m(tracker, crop, where)
        roi = SENSOR.roi_about(truth[:2] + rng.uniform(-12, 12, 2) * SENSOR.pixel_size_m)
        image = adu(backend.expected_image_e(truth, roi=roi))
        np.testing.assert_array_equal(image, roi.crop(full))  # the ROI is the full frame's pixels under CameraInfo.roi
        from_roi = measured_m(tracker, image, roi)
        errors.append(from_roi - from_full)
        assert np.all(np.abs(from_roi - from_full) <= 0.5e-9), (truth, roi, from_roi - from_full)
        assert np.all(np.abs(from_roi - truth) <= [5e-9, 5e-9, 20e-9])  # and it is the bead (no noise: the tracker's bias only)
    print(f"\nROI vs full frame: max |difference| {np.abs(errors).max(axis=0) * 1e9} nm over {POSITIONS} positions")


@pytest.mark.parametrize("roi", [Roi(1980, 0, 128, 128), Roi(0, 0, 128, 100)])
def test_a_camera_info_off_the_sensor_or_of_another_size_is_refused(roi):
    info = camera_info_message(SENSOR.sensor_px, SENSOR.pixel_size_m, Time(sec=1), "hexapole_camera", roi)
    reason = image_window(info, (128, 128), SENSOR.pixel_size_m)
    assert isinstance(reason, str) and ("leaves the" in reason or "does not match" in reason)
    other = image_window(camera_info_message(SENSOR.sensor_px, 108e-9, Time(sec=1), "c", SENSOR.centred_roi()), (128, 128), 100e-9)
    assert isinstance(other, str) and "pixel size" in other


def test_the_roi_stays_on_the_sensor():
    for position in ([1.0, 1.0], [-1.0, 0.0], [0.0, 100e-6], [np.nan, 0.0]):
        for shape in (SENSOR.roi_px, (384, 384), (4096, 4096)):
            roi = SENSOR.roi_about(position, shape)
            assert roi.is_inside(SENSOR.sensor_px)
    roi = SENSOR.roi_about([20e-6, -5e-6])
    np.testing.assert_allclose(SENSOR.roi_centre_m(roi), [20e-6, -5e-6], atol=0.5 * SENSOR.pixel_size_m)
