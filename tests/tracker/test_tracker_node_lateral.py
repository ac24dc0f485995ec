"""The tracker node without a z model (`lateral_only`, the z calibration): x, y with status LATERAL_ONLY,
z the last valid (0), position_std_m.z = inf, never a NaN; unusable frames LOST with the last valid position.
The node is built in process and its image callback called directly (no DDS traffic)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from published_messages import keep_published
from builtin_interfaces.msg import Time

from hexapole_common.image_messages import image_message
from hexapole_common.image_messages import camera_info_message
from hexapole_common.sensor_geometry import SensorGeometry

SENSOR = SensorGeometry()


def send(node, image) -> None:
    """The image after its CameraInfo (the tracking ROI about the sensor's centre), as the simulator publishes them."""
    node._on_camera_info(camera_info_message(SENSOR.sensor_px, SENSOR.pixel_size_m, image.header.stamp, "hexapole_camera", SENSOR.centred_roi()))
    node._on_image(image)


@pytest.fixture
def lateral_node():
    rclpy = pytest.importorskip("rclpy")
    from hexapole_tracker.tracker_node import TrackerNode

    rclpy.init(args=["--ros-args", "-p", "lateral_only:=true"])
    node = TrackerNode()
    published = []
    node.position_pub.publish = keep_published(published)
    yield node, published
    node.destroy_node()
    rclpy.try_shutdown()


def test_lateral_only_positions(lateral_node, camera):
    from hexapole_msgs.msg import BeadPosition

    node, published = lateral_node
    rng = np.random.default_rng(3)
    truth = [(31e-9, -47e-9, -4e-6), (-12e-9, 25e-9, 0.0), (60e-9, 8e-9, 7e-6)]
    for i, xyz in enumerate(truth):
        frame = camera.sample_frame(camera.expected_image_e(xyz), rng)
        send(node, image_message(frame, "mono16", Time(sec=1, nanosec=5_000_000 * i), "hexapole_camera"))
    send(node, image_message(np.full((128, 128), 100, np.uint16), "mono16", Time(sec=2), "hexapole_camera"))  # dark: LOST
    bad = image_message(frame, "mono16", Time(sec=3), "hexapole_camera")
    bad.encoding = "mono8"
    send(node, bad)  # wrong encoding: LOST
    statuses = [m.status for m in published]
    assert statuses == [BeadPosition.STATUS_LATERAL_ONLY] * 3 + [BeadPosition.STATUS_LOST] * 2
    for msg, (x, y, _) in zip(published, truth):
        assert abs(msg.position.x - x) < 3e-9 and abs(msg.position.y - y) < 3e-9  # CRB 0.2-0.7 nm (docs/tracking.md)
        assert msg.position.z == 0.0 and msg.fit_residual == 0.0
        assert math.isinf(msg.position_std_m.z) and math.isfinite(msg.position_std_m.x)
    for msg in published[3:]:  # the last valid position, not NaN
        assert (msg.position.x, msg.position.y, msg.position.z) == (published[2].position.x, published[2].position.y, 0.0)
    assert all(math.isfinite(v) for m in published for v in (m.position.x, m.position.y, m.position.z))
    assert node.lateral_only_count == 3 and [m.frame_index for m in published] == list(range(5))
