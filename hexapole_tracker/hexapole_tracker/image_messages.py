"""Camera frames as ROS messages (sensor_msgs/Image and CameraInfo), shared by every image source.

The simulator's camera backend and the camera node (hexapole_camera) publish
through these, so their messages have one shape: mono8/mono16 little-endian
images and the orthographic microscope CameraInfo.
"""

from __future__ import annotations

import numpy as np
from rclpy.qos import QoSProfile
from sensor_msgs.msg import CameraInfo, Image

from hexapole_control.ros_conventions import CONTROL_QOS

IMAGE_QOS = QoSProfile(reliability=CONTROL_QOS.reliability, history=CONTROL_QOS.history, depth=10, durability=CONTROL_QOS.durability)
"""Images, publisher side: reliable (a best-effort subscriber such as the tracker's SENSOR_QOS matches too), a short queue."""


def image_message(frame: np.ndarray, encoding: str, stamp, frame_id: str) -> Image:
    """A 2-D frame as sensor_msgs/Image (little-endian, rows packed)."""
    msg = Image()
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    msg.height, msg.width = (int(v) for v in frame.shape)
    msg.encoding, msg.is_bigendian = encoding, 0
    msg.step = int(frame.shape[1] * frame.itemsize)
    msg.data = frame.astype(frame.dtype.newbyteorder("<"), copy=False).tobytes()
    return msg


def camera_info_message(roi_px, pixel_size_m: float, stamp, frame_id: str) -> CameraInfo:
    """Orthographic microscope camera of a (rows, cols) image: u = cx + x / pixel, so K holds fx = fy = 1 / pixel_size_m
    (pixels per metre) and cx, cy the image centre."""
    msg = CameraInfo()
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    rows, cols = (int(v) for v in roi_px)
    msg.height, msg.width = rows, cols
    f, cx, cy = 1.0 / pixel_size_m, (cols - 1) / 2, (rows - 1) / 2
    msg.distortion_model, msg.d = "plumb_bob", [0.0] * 5
    msg.k = [f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg
