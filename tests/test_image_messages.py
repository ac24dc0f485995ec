"""CameraInfoStamper (the simulator's per-frame CameraInfo) gives the message camera_info_message builds, frame after frame."""

from __future__ import annotations

from builtin_interfaces.msg import Time

from hexapole_common.image_messages import CameraInfoStamper, camera_info_message
from hexapole_common.sensor_geometry import Roi, SensorGeometry

SENSOR = SensorGeometry()


def test_the_stamped_camera_info_equals_a_fresh_one_for_every_roi_in_turn():
    stamper = CameraInfoStamper(SENSOR.sensor_px, SENSOR.pixel_size_m, "hexapole_camera")
    rows, cols = SENSOR.sensor_px
    # a following ROI, the whole sensor (roi all zero), no ROI, and a ROI again: nothing of an earlier frame may stay
    for k, roi in enumerate([Roi(900, 910, 128, 128), Roi(0, 0, cols, rows), None, Roi(3, 1800, 256, 192)]):
        stamp = Time(sec=1, nanosec=5_000_000 * k)
        assert stamper.message(stamp, roi) == camera_info_message(SENSOR.sensor_px, SENSOR.pixel_size_m, stamp, "hexapole_camera", roi)
