"""CameraInfoStamper and ImageStamper (the simulator's per-frame CameraInfo and Image) give the message built fresh, frame after frame."""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import Image

from hexapole_common.image_messages import CameraInfoStamper, ImageStamper, camera_info_message
from hexapole_common.sensor_geometry import Roi, SensorGeometry

SENSOR = SensorGeometry()


def test_the_stamped_camera_info_equals_a_fresh_one_for_every_roi_in_turn():
    stamper = CameraInfoStamper(SENSOR.sensor_px, SENSOR.pixel_size_m, "hexapole_camera")
    rows, cols = SENSOR.sensor_px
    # a following ROI, the whole sensor (roi all zero), no ROI, and a ROI again: nothing of an earlier frame may stay
    for k, roi in enumerate([Roi(900, 910, 128, 128), Roi(0, 0, cols, rows), None, Roi(3, 1800, 256, 192)]):
        stamp = Time(sec=1, nanosec=5_000_000 * k)
        assert stamper.message(stamp, roi) == camera_info_message(SENSOR.sensor_px, SENSOR.pixel_size_m, stamp, "hexapole_camera", roi)


def test_the_refilled_image_equals_one_built_field_by_field_for_every_frame_in_turn():
    stamper = ImageStamper("mono16", "hexapole_camera")
    rng = np.random.default_rng(3)
    # a ROI, a wider search ROI, a non-square one, a big-endian frame and the ROI again: no size, step or pixel of an
    # earlier frame may stay
    frames = [rng.integers(0, 65535, shape, dtype=np.uint16) for shape in [(128, 128), (256, 256), (64, 96)]]
    frames += [frames[2].astype(">u2"), rng.integers(0, 65535, (128, 128), dtype=np.uint16)]
    for k, frame in enumerate(frames):
        stamp = Time(sec=2, nanosec=5_000_000 * k)
        expected = Image(height=frame.shape[0], width=frame.shape[1], encoding="mono16", is_bigendian=0, step=2 * frame.shape[1],
                         data=frame.astype("<u2").tobytes())
        expected.header.stamp, expected.header.frame_id = stamp, "hexapole_camera"
        assert stamper.message(frame, stamp) == expected
