"""Camera node: frames of a real camera, a stream or a file, as the tracker's images.

Publishes /hexapole/camera/image_raw (sensor_msgs/Image, mono8 or mono16) and
/hexapole/camera/camera_info, the same messages as the simulator's camera
backend (hexapole_common.image_messages): CameraInfo describes the source's
whole frame (the sensor) and CameraInfo.roi the window published, a fixed
roi_px, or with roi_follows_bead a tracking ROI cut from each whole frame about
the tracker's last position (hexapole_common.roi_follower; a wider search ROI
after lost frames). The frames come from
hexapole_camera.image_sources (backend, device or path, ROI); a
misconfigured source is refused at start with the reason (exit code 2), and
a missing driver is never replaced by the simulator.

Stamps are the exposure times. Files: start_time_s (0: the ROS clock at the
first frame) + index / frame_rate_hz, paced by a timer at frame_rate_hz (0:
the file's own rate). On the clock's time base (start_time_s 0) a playback
that falls more than one frame period behind (a loaded machine delays the
timer) is re-anchored to the clock, counted as `resyncs`: the stamps stay the
time a frame is published, as a camera's would, never a growing lag that the
controller would drop as stale. Live sources: a reading thread publishes every frame
as it arrives, stamped with the ROS clock minus capture_latency_s.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image

from hexapole_msgs.msg import BeadPosition

from hexapole_common.ros_conventions import (
    CONTROL_QOS, TOPIC_BEAD_POSITION, TOPIC_CAMERA_INFO, TOPIC_IMAGE, declare_parameters, msg_to_time, point_to_array, time_to_msg,
)
from hexapole_common.ros_diagnostics import OK, WARN, NodeDiagnostics
from hexapole_common.image_messages import IMAGE_QOS, camera_info_message, image_message
from hexapole_common.roi_follower import RoiFollower
from hexapole_common.sensor_geometry import SensorGeometry

from .genicam_roi import needs_move
from .image_sources import BACKENDS, CameraFrames, ImageSourceError, Roi, make_source
from hexapole_common.node_runner import run_node

SETTLE_S = 0.5  # after the subscribers appear, before the first frame of a file: the readers see us as we see them

DEFAULTS = {
    "backend": "",
    "path": "",
    "cti_file": "",
    "roi_px": (0, 0, 0, 0),
    "roi_centre_on_bead": False,
    "roi_follows_bead": False,
    "tracking_roi_px": (128, 128),
    "search_roi_px": (384, 384),
    "search_after_lost_frames": 2,
    "hardware_roi": False,
    "hardware_roi_hysteresis_px": 2,
    "pixel_size_m": 100e-9,
    "frame_rate_hz": 0.0,
    "start_time_s": 0.0,
    "loop": False,
    "encoding": "mono16",
    "camera_frame_id": "hexapole_camera",
    "capture_latency_s": 0.0,
    "min_subscribers": 0,
}
DEVICE_DESCRIPTION = "opencv: device index (0), device path or stream URL; harvesters: list index or serial number (string or integer)"
DESCRIPTIONS = {
    "backend": f"image source, one of {', '.join(BACKENDS)} (docs/camera.md); required",
    "path": "video_file, tiff_stack: the file",
    "cti_file": "harvesters: the GenTL producer (.cti); empty: the first one in GENICAM_GENTL64_PATH",
    "roi_px": "ROI [x, y, width, height] in pixels, x, y the top-left column and row; all zero: the whole frame",
    "roi_centre_on_bead": "centre an ROI of roi_px's width and height on the bead of the first frame (x, y ignored)",
    "roi_follows_bead": "cut each frame to a tracking_roi_px ROI centred on the tracker's last position (/hexapole/bead/position), "
                        "searching a search_roi_px ROI after search_after_lost_frames frames without one (roi_px must be all zero)",
    "tracking_roi_px": "roi_follows_bead: rows, columns of the ROI (the z model's)",
    "search_roi_px": "roi_follows_bead: rows, columns of the ROI that searches for a lost bead",
    "search_after_lost_frames": "roi_follows_bead: positions in a row without a fresh x, y before the search starts",
    "hardware_roi": "harvesters: the camera reads only the ROI off its sensor (GenICam Width, Height, OffsetX, OffsetY), "
                    "instead of whole frames cut in software; needs roi_px, roi_centre_on_bead or roi_follows_bead",
    "hardware_roi_hysteresis_px": "hardware_roi with roi_follows_bead: move the camera's ROI (an acquisition restart, frames lost) "
                                  "only when the bead is more than this many pixels off its centre",
    "pixel_size_m": "pixel size at the sample, m (camera_info; the tracker's z model must have the same)",
    "frame_rate_hz": "files: playback rate and time base of the stamps, Hz (0: the file's own rate)",
    "start_time_s": "files: stamp of the first frame, s (0: the ROS clock when it is published)",
    "loop": "files: start again at the end (the stamps keep increasing)",
    "encoding": "mono16 or mono8; the source's bit depth must match",
    "camera_frame_id": "frame_id of the images and camera info (the simulator's parameter of the same name)",
    "capture_latency_s": "live sources: time from the exposure to the frame's arrival, subtracted from the stamp, s",
    "min_subscribers": "files: start playing once this many subscribers read the images and this many their camera_info (0: at once)",
}


class CameraNode(Node):
    def __init__(self) -> None:
        super().__init__("hexapole_camera")
        self.params = p = declare_parameters(self, DEFAULTS, DESCRIPTIONS, read_only=DEFAULTS)  # read once at start
        # `-p device:=0` arrives as an integer, a URL as a string: either is accepted
        p["device"] = str(self.declare_parameter("device", "", ParameterDescriptor(description=DEVICE_DESCRIPTION, dynamic_typing=True)).value)
        if not (np.isfinite(p["pixel_size_m"]) and p["pixel_size_m"] > 0):
            raise ValueError(f"pixel_size_m must be finite and positive, got {p['pixel_size_m']!r}")
        for name in ("start_time_s", "capture_latency_s"):
            if not (np.isfinite(p[name]) and p[name] >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {p[name]!r}")
        if p["hardware_roi"] and not (p["roi_follows_bead"] or p["roi_centre_on_bead"] or Roi.from_values(p["roi_px"])):
            raise ValueError("hardware_roi needs an ROI: roi_px, roi_centre_on_bead or roi_follows_bead")
        if not 0 <= p["hardware_roi_hysteresis_px"] <= 32:
            raise ValueError(f"hardware_roi_hysteresis_px must be in 0 .. 32, got {p['hardware_roi_hysteresis_px']!r}")
        source = make_source(p["backend"], p["device"], p["path"], p["cti_file"], raw=p["encoding"] == "mono16",
                             hardware_roi=bool(p["hardware_roi"]))
        self.frames = CameraFrames(source, p["encoding"], Roi.from_values(p["roi_px"]), bool(p["roi_centre_on_bead"]),
                                   bool(p["loop"]), float(p["frame_rate_hz"]))
        self.frames.start()  # ImageSourceError (a ValueError): refused with the reason
        self.image_pub = self.create_publisher(Image, TOPIC_IMAGE, IMAGE_QOS)
        self.info_pub = self.create_publisher(CameraInfo, TOPIC_CAMERA_INFO, IMAGE_QOS)
        self.follower = self._make_follower() if p["roi_follows_bead"] else None
        self.roi_moves = 0  # hardware_roi: the camera's ROI reprogrammed
        if self.follower is not None and self.frames.hardware_roi:
            self._move_hardware_roi()
        self.published = 0
        self.missing = 0  # live: reads that gave no frame
        self.resyncs = 0  # files: playback re-anchored to the clock after falling behind
        self.state = "waiting for subscribers" if p["min_subscribers"] > 0 and source.is_file else "publishing"
        self._start_s = None  # files: stamp of frame 0
        self._settled_at = None
        self._stopping = threading.Event()
        self._thread = None
        self.diagnostics = NodeDiagnostics(
            self, lambda: {"backend": p["backend"], "source": source.description, "roi_px": self._roi_text(),
                           "frames_published": self.published, "missing_frames": self.missing, "resyncs": self.resyncs,
                           "hardware_roi_moves": self.roi_moves, "state": self.state},
            lambda: (WARN, f"{self.missing} reads gave no frame") if self.missing else (OK, self.state),
        )
        if source.is_file:
            self._timer = self.create_timer(1.0 / self.frames.frame_rate_hz, self._on_file_tick)
        else:
            self._thread = threading.Thread(target=self._live_loop, name="camera", daemon=True)
            self._thread.start()
        rows, cols = self.frames.shape
        self.get_logger().info(f"{source.description}: {self.frames.frame_size_px[1]} x {self.frames.frame_size_px[0]} px frames, "
                               f"ROI {self._roi_text()} -> {cols} x {rows} px {p['encoding']}, "
                               f"{self.frames.frame_rate_hz:g} frames/s" + (" (loop)" if p["loop"] and source.is_file else ""))

    def _make_follower(self) -> RoiFollower:
        """The ROI follower of the whole frames (the sensor: the source's frame size); the tracker's positions move it."""
        if self.frames.roi is not None:
            raise ValueError("roi_follows_bead cuts the whole frame: leave roi_px all zero and roi_centre_on_bead false")
        p = self.params
        sensor = SensorGeometry(sensor_px=self.frames.frame_size_px, pixel_size_m=p["pixel_size_m"], roi_px=tuple(p["tracking_roi_px"]),
                                bit_depth=self.frames.bit_depth)
        follower = RoiFollower(sensor, tuple(p["search_roi_px"]), int(p["search_after_lost_frames"]))
        self._follower_lock = threading.Lock()
        self.create_subscription(BeadPosition, TOPIC_BEAD_POSITION, self._on_tracked_position, CONTROL_QOS)
        return follower

    def _on_tracked_position(self, msg: BeadPosition) -> None:
        fresh = msg.status in (BeadPosition.STATUS_TRACKING, BeadPosition.STATUS_LATERAL_ONLY)
        with self._follower_lock:
            note = self.follower.update(fresh, point_to_array(msg.position))
        if note and self.follower.searching:
            self.get_logger().warning(note)
        elif note:
            self.get_logger().info(note)

    def _move_hardware_roi(self) -> None:
        """hardware_roi: reprogram the camera's ROI to the follower's when it is off by more than the hysteresis (or resized)."""
        with self._follower_lock:
            wanted = self.follower.roi()
        if needs_move(self.frames.roi, wanted, int(self.params["hardware_roi_hysteresis_px"])):
            self.frames.set_hardware_roi(wanted)
            self.roi_moves += 1

    def _roi_text(self) -> str:
        if self.follower is not None:
            where = "in the camera" if self.frames.hardware_roi else "cut from whole frames"
            return f"{self.follower.sensor.roi_px[1]} x {self.follower.sensor.roi_px[0]} following the bead ({where})"
        r = self.frames.roi
        return "whole frame" if r is None else f"x {r.x_px}, y {r.y_px}, {r.width_px} x {r.height_px}"

    def _publish(self, frame: np.ndarray, stamp_s: float) -> None:
        """The frame (the ROI's pixels, or the whole frame cut to the follower's ROI) and its CameraInfo: the sensor is the
        source's whole frame, CameraInfo.roi the window published."""
        stamp, frame_id = time_to_msg(max(stamp_s, 0.0)), self.params["camera_frame_id"]
        roi = self.frames.roi
        if self.follower is not None and not self.frames.hardware_roi:
            with self._follower_lock:
                roi = self.follower.roi()
            frame = np.ascontiguousarray(roi.crop(frame))
        self.info_pub.publish(camera_info_message(self.frames.frame_size_px, self.params["pixel_size_m"], stamp, frame_id, roi))
        self.image_pub.publish(image_message(frame, self.params["encoding"], stamp, frame_id))
        self.published += 1
        self.diagnostics.tick()
        if self.follower is not None and self.frames.hardware_roi:
            try:
                self._move_hardware_roi()
            except ImageSourceError as error:  # the camera refused the move: keep the ROI it has, say so
                self.get_logger().error(f"hardware ROI not moved: {error}", throttle_duration_sec=1.0)

    def _now_s(self) -> float:
        return msg_to_time(self.get_clock().now().to_msg())

    def _read(self) -> tuple[np.ndarray | None, bool]:
        """(frame, skipped): the next frame or None (end of file, or no frame from a camera); skipped: a bad frame, logged."""
        try:
            return self.frames.next_frame(), False
        except ImageSourceError as error:
            self.get_logger().error(f"frame {self.frames.frames_read + 1} skipped: {error}", throttle_duration_sec=1.0)
            return None, True

    # --- files: one frame per timer tick, stamped start + index / rate --------------------
    def _ready(self) -> bool:
        if self.state != "waiting for subscribers":
            return True
        if min(self.image_pub.get_subscription_count(), self.info_pub.get_subscription_count()) < self.params["min_subscribers"]:
            return False
        if self._settled_at is None:
            self._settled_at = time.monotonic() + SETTLE_S
        if time.monotonic() < self._settled_at:
            return False
        self.state = "publishing"
        return True

    def _on_file_tick(self) -> None:
        if not self._ready():
            return
        frame, skipped = self._read()
        if skipped:
            return
        if frame is None:
            self._timer.cancel()
            self.state = "end of file"
            self.get_logger().info(f"end of {self.frames.source.description} after {self.published} frames")
            return
        if self._start_s is None:
            self._start_s = self.params["start_time_s"] or self._now_s()
        stamp_s = self._start_s + (self.frames.frames_read - 1) / self.frames.frame_rate_hz
        now_s = self._now_s()
        if not self.params["start_time_s"] and now_s - stamp_s > 1.0 / self.frames.frame_rate_hz:
            self._start_s += now_s - stamp_s  # fell behind the clock: re-anchor
            stamp_s = now_s
            self.resyncs += 1
        self._publish(frame, stamp_s)

    # --- live sources: publish every frame as it arrives ----------------------------------
    def _live_loop(self) -> None:
        while not self._stopping.is_set() and rclpy.ok():
            frame, skipped = self._read()
            if frame is None:
                if not skipped:
                    self.missing += 1
                    self.get_logger().warning(f"{self.frames.source.description} gave no frame ({self.missing} so far)", throttle_duration_sec=1.0)
                time.sleep(0.01)  # a dead capture answers at once: do not spin
                continue
            try:
                self._publish(frame, self._now_s() - self.params["capture_latency_s"])
            except Exception:  # shut down while publishing: stop quietly
                if self._stopping.is_set() or not rclpy.ok():
                    return
                raise

    def stop(self) -> None:
        self._stopping.set()
        if self._thread is not None:
            self._thread.join(timeout=3.0)
        self.frames.close()


def main(args=None) -> None:
    run_node(CameraNode, args)


if __name__ == "__main__":
    main()
