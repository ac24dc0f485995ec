"""The ROI placement of the cameras (hexapole_common.roi_follower): on the last tracked position, a wider search
after search_after_lost_frames frames without one, back to the tracking ROI when the bead is found; always on the sensor."""

import numpy as np
import pytest

from hexapole_common.roi_follower import RoiFollower
from hexapole_common.sensor_geometry import SensorGeometry


def test_follow_search_and_find():
    sensor = SensorGeometry()
    follower = RoiFollower(sensor, (384, 384), 2)
    assert follower.roi() == sensor.centred_roi()  # before any position: the workspace origin
    assert follower.update(True, [20e-6, -5e-6, 1e-6]) is None
    np.testing.assert_allclose(sensor.roi_centre_m(follower.roi()), [20e-6, -5e-6], atol=0.5 * sensor.pixel_size_m)
    assert follower.update(False, [20e-6, -5e-6, 1e-6]) is None and follower.roi().shape == (128, 128)  # one LOST frame: keep the ROI
    note = follower.update(False, None)
    assert "searching a (384, 384) px ROI" in note and follower.searching and follower.searches == 1
    roi = follower.roi()
    assert roi.shape == (384, 384) and roi.is_inside(sensor.sensor_px)
    np.testing.assert_allclose(sensor.roi_centre_m(roi), [20e-6, -5e-6], atol=0.5 * sensor.pixel_size_m)
    assert follower.update(False, None) is None and follower.searches == 1  # still searching, one search
    assert "found again" in follower.update(True, [22e-6, -4e-6, 0.0])
    assert not follower.searching and follower.roi().shape == (128, 128)
    assert follower.update(True, [np.nan, 0.0, 0.0]) is None and follower.lost_frames == 1  # a non-finite position is no position


def test_near_the_edge_the_roi_stays_on_the_sensor():
    sensor = SensorGeometry(sensor_px=(512, 640))
    follower = RoiFollower(sensor, (1024, 1024), 1)
    follower.update(True, [1.0, -1.0])
    assert follower.roi().is_inside(sensor.sensor_px) and follower.roi().x_px == 640 - 128 and follower.roi().y_px == 0
    follower.update(False, None)
    assert follower.roi().shape == (512, 640)  # a search larger than the sensor: the whole sensor
    with pytest.raises(ValueError):
        RoiFollower(sensor, (64, 64))
