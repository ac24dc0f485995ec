"""Camera frames as ROS messages (sensor_msgs/Image and CameraInfo), shared by every image source.

The simulator's camera backend and the camera node (hexapole_camera) publish
through these, so their messages have one shape: mono8/mono16 little-endian
images and the orthographic microscope CameraInfo of the full sensor with the
image's window in CameraInfo.roi; image_window reads it back for the tracker.
"""

from __future__ import annotations

import numpy as np
from rclpy.qos import QoSProfile
from sensor_msgs.msg import CameraInfo, Image

from hexapole_common.ros_conventions import CONTROL_QOS

from hexapole_common.sensor_geometry import ImageWindow, Roi

IMAGE_QOS = QoSProfile(reliability=CONTROL_QOS.reliability, history=CONTROL_QOS.history, depth=10, durability=CONTROL_QOS.durability)
"""Images, publisher side: reliable (a best-effort subscriber such as the tracker's SENSOR_QOS matches too), a short queue."""

IMAGE_RELIABLE_QOS = QoSProfile(reliability=CONTROL_QOS.reliability, history=CONTROL_QOS.history, depth=100, durability=CONTROL_QOS.durability)
"""Images, subscriber side when no frame may be lost (the tracker's image_reliability 'reliable': lock-step, bag replay).

A reliable reader gets every frame its reliable publisher sends once that
publisher has matched it (publisher side: what get_subscription_count shows),
even if this side's discovery finishes later: the publisher resends what the
reader has not acknowledged. A best-effort reader drops frames that arrive
before it has matched the publisher, which no publisher can see. 100 frames
(0.5 s at 200 Hz) absorb a reader that falls behind for a while."""


def image_message(frame: np.ndarray, encoding: str, stamp, frame_id: str) -> Image:
    """A 2-D frame as sensor_msgs/Image (little-endian, rows packed)."""
    return ImageStamper(encoding, frame_id).message(frame, stamp)


class ImageStamper:
    """The Image messages of one camera: `message(frame, stamp)` refills one message (stamp and pixels; size and step
    when they change) and returns it, for a publisher that publishes it at once (publish serialises it). A fresh
    Image costs about 70 us of Python more per frame (its header and fields)."""

    def __init__(self, encoding: str, frame_id: str) -> None:
        self._msg = Image()
        self._msg.header.frame_id, self._msg.encoding, self._msg.is_bigendian = frame_id, encoding, 0
        self._layout = None  # (shape, itemsize) of the frame the size fields describe

    def message(self, frame: np.ndarray, stamp) -> Image:
        msg = self._msg
        msg.header.stamp = stamp
        layout = (frame.shape, frame.itemsize)
        if layout != self._layout:
            msg.height, msg.width = (int(v) for v in frame.shape)
            msg.step = int(frame.shape[1] * frame.itemsize)
            self._layout = layout
        msg.data = frame.astype(frame.dtype.newbyteorder("<"), copy=False).tobytes()
        return msg


def camera_info_message(sensor_px, pixel_size_m: float, stamp, frame_id: str, roi: Roi | None = None) -> CameraInfo:
    """Orthographic microscope camera of a (rows, cols) sensor and the ROI the image holds (ROS convention:
    height, width and K describe the full sensor, roi the window; None or the whole sensor: roi all zero; stamp None:
    zero).

    u = cx + x / pixel, so K holds fx = fy = 1 / pixel_size_m (pixels per metre) and cx, cy the sensor's centre.
    """
    msg = CameraInfo()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    rows, cols = (int(v) for v in sensor_px)
    msg.height, msg.width = rows, cols
    f, cx, cy = 1.0 / pixel_size_m, (cols - 1) / 2, (rows - 1) / 2
    msg.distortion_model, msg.d = "plumb_bob", [0.0] * 5
    msg.k = [f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    _set_roi(msg, roi)
    return msg


def _set_roi(msg: CameraInfo, roi: Roi | None) -> None:
    """CameraInfo.roi for this window of the sensor msg describes (None or the whole sensor: all zero, the ROS convention)."""
    rows, cols = int(msg.height), int(msg.width)
    if roi is None or (roi.x_px, roi.y_px, roi.height_px, roi.width_px) == (0, 0, rows, cols):
        msg.roi.x_offset = msg.roi.y_offset = msg.roi.width = msg.roi.height = 0
    else:
        msg.roi.x_offset, msg.roi.y_offset = int(roi.x_px), int(roi.y_px)
        msg.roi.width, msg.roi.height = int(roi.width_px), int(roi.height_px)


class CameraInfoStamper:
    """The CameraInfo of one camera, built once (camera_info_message); `message(stamp, roi)` sets only the stamp and the
    ROI of that one message and returns it, for a publisher that publishes it at once (publish serialises it). A fresh
    CameraInfo costs about 50 us of Python per frame (its K, R, P and D arrays), this about 2 us."""

    def __init__(self, sensor_px, pixel_size_m: float, frame_id: str) -> None:
        self._msg = camera_info_message(sensor_px, pixel_size_m, None, frame_id)

    def message(self, stamp, roi: Roi | None = None) -> CameraInfo:
        self._msg.header.stamp = stamp
        _set_roi(self._msg, roi)
        return self._msg


def image_window(info: CameraInfo, image_shape, pixel_size_m: float) -> ImageWindow | str:
    """The window of an image of image_shape (rows, cols) from its CameraInfo, or the reason it cannot be used:
    a pixel size (1 / fx, 1 / fy) other than pixel_size_m (the z model's), a ROI that leaves the sensor, or a ROI
    whose size is not the image's."""
    k = list(info.k)
    rows, cols = int(image_shape[0]), int(image_shape[1])
    if len(k) != 9 or not all(np.isfinite(k)) or k[0] <= 0 or k[4] <= 0:
        return f"camera_info K {k} is not a valid camera matrix"
    for name, f in (("fx", k[0]), ("fy", k[4])):
        if abs(1.0 / f / pixel_size_m - 1.0) > 1e-6:
            return f"camera_info pixel size {1.0 / f:.4g} m (1 / {name}) is not the z model's {pixel_size_m:.4g} m"
    r = info.roi
    if (r.x_offset, r.y_offset, r.width, r.height) == (0, 0, 0, 0):
        roi = Roi(0, 0, int(info.width), int(info.height))  # ROS: an all-zero roi is the full resolution
    else:
        roi = Roi(int(r.x_offset), int(r.y_offset), int(r.width), int(r.height))
    if not roi.is_inside((int(info.height), int(info.width))):
        return (f"camera_info roi x {roi.x_px}, y {roi.y_px}, {roi.width_px} x {roi.height_px} px leaves the "
                f"{info.width} x {info.height} px sensor")
    if roi.shape != (rows, cols):
        return f"camera_info roi {roi.width_px} x {roi.height_px} px does not match the {cols} x {rows} px image"
    return ImageWindow(roi, (k[2], k[5]), pixel_size_m)
