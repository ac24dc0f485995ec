"""Tracker node: camera images in, 3-D bead positions out (paper Sec. III).

Subscribes /hexapole/camera/image_raw (sensor_msgs/Image, sensor-data QoS),
tracks each frame on its own with hexapole_tracker.tracker.Tracker and the z
model of the parameter `z_model_file`, and publishes
/hexapole/bead/position (hexapole_msgs/BeadPosition, metres in the
measurement frame) with the image's stamp, which the controller copies into
its answer (lock-step matching). Status: TRACKING (x, y, z finite), or
OUT_OF_RANGE / LOST with the last valid position (zero before the first) and
that status: never NaN, and never TRACKING without a fresh valid position.

Lateral only (`lateral_only: true`, for the z calibration, Sec. III-B): no z
model needed (one given is not used); each frame gives x, y from the
symmetric centre with status LATERAL_ONLY, z = the last valid z (0: this mode
never has one) and position_std_m.z = inf. Only a controller in 'lateral'
mode acts on such positions.

A missing, corrupt or mismatched z model (ROI, pixel size, bins) stops the
node at start with the reason. Lock-step: the image subscription is created
only once `min_position_subscribers` readers (controller, output node, any
recorder) see this node's positions, so the simulator, which waits for an
image subscriber, starts when the whole chain is connected.

OPENBLAS_NUM_THREADS=1 (BLAS threads double the core's CPU time,
docs/tracking.md): set by the launcher (hexapole_sim.graph), and here before
numpy is imported when run as `python -m hexapole_tracker.tracker_node`.
Importing this module elsewhere changes nothing in the environment.
"""

from __future__ import annotations

import os

if __name__ == "__main__":
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: the core's small BLAS calls lose to thread overhead

import time  # noqa: E402

import numpy as np  # noqa: E402
from hexapole_msgs.msg import BeadPosition  # noqa: E402
from rclpy.clock import Clock, ClockType  # noqa: E402
from rclpy.node import Node  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402

from hexapole_control.actuator_geometry import MEASUREMENT_FRAME_ID  # noqa: E402
from hexapole_control.ros_conventions import (  # noqa: E402
    CONTROL_QOS, SENSOR_QOS, TOPIC_BEAD_POSITION, TOPIC_IMAGE, declare_parameters, fill_xyz,
)
from hexapole_control.ros_diagnostics import OK, WARN, NodeDiagnostics  # noqa: E402

from .tracker import LateralResult, TrackResult, TrackStatus, Tracker, TrackerConfig  # noqa: E402
from .z_model import ZModel  # noqa: E402

IMAGE_TO_MEASUREMENT = np.eye(3)  # the camera's x (columns), y (rows), z (above focus) are the measurement frame's axes
STATUS = {TrackStatus.TRACKING: BeadPosition.STATUS_TRACKING, TrackStatus.LOST: BeadPosition.STATUS_LOST,
          TrackStatus.OUT_OF_RANGE: BeadPosition.STATUS_OUT_OF_RANGE}
ENCODINGS = {"mono16": np.dtype("<u2"), "mono8": np.dtype("u1")}

DEFAULTS = {
    "z_model_file": "",
    "lateral_only": False,
    "roi_px": (128, 128),
    "frame_id": MEASUREMENT_FRAME_ID,
    "pixel_size_m": 100e-9,
    "bit_depth": 16,
    "gain_e_per_adu": 0.5,
    "offset_adu": 100.0,
    "read_noise_e": 1.6,
    "saturation_adu": 60100.0,
    "position_std_m": (1e-9, 1e-9, 5e-9),
    "min_position_subscribers": 2,
}
DESCRIPTIONS = {
    "z_model_file": "z model (.npz from scripts/calibrate-z); required unless lateral_only",
    "lateral_only": "x, y only, status LATERAL_ONLY, no z model (the z calibration, controller in 'lateral' mode)",
    "roi_px": "image rows, columns without a z model (lateral_only); a z model carries its own",
    "frame_id": "frame of the published positions (the measurement frame)",
    "pixel_size_m": "pixel size at the sample, m (must equal the z model's)",
    "bit_depth": "camera bit depth: 16 (mono16) or 8 (mono8)",
    "gain_e_per_adu": "camera gain, photoelectrons per ADU",
    "offset_adu": "camera offset, ADU",
    "read_noise_e": "camera read noise, e- rms",
    "saturation_adu": "pixels at or above this are saturated (the frame is LOST)",
    "position_std_m": "1-sigma uncertainty reported per axis, m (docs/tracking.md: well below these in simulation)",
    "min_position_subscribers": "subscribe to images only once this many readers see the positions (controller, output node, recorders)",
}


def load_tracker(params: dict) -> Tracker:
    """The tracker these parameters describe; ValueError with the reason when the z model is missing or does not fit."""
    path = params["z_model_file"]
    if params["lateral_only"]:  # no z model: the geometry comes from the parameters
        return Tracker(camera_config(params, tuple(int(v) for v in params["roi_px"])))
    if not path:
        raise ValueError("z_model_file is not set (make one with scripts/calibrate-z)")
    if not os.path.isfile(path):
        raise ValueError(f"z_model_file {path!r} does not exist (make one with scripts/calibrate-z)")
    model = ZModel.load(path)  # ValueError for corrupt files
    return Tracker(camera_config(params, model.roi_px, model.bin_width_px), model)  # ValueError for a model of another geometry


def camera_config(params: dict, roi_px: tuple, bin_width_px: float | None = None) -> TrackerConfig:
    """The tracker's camera description from the node parameters (bins: the z model's, else the default)."""
    bins = {} if bin_width_px is None else {"bin_width_px": bin_width_px}
    return TrackerConfig(roi_px=roi_px, pixel_size_m=float(params["pixel_size_m"]), bit_depth=int(params["bit_depth"]),
                         gain_e_per_adu=float(params["gain_e_per_adu"]), offset_adu=float(params["offset_adu"]),
                         read_noise_e=float(params["read_noise_e"]), saturation_adu=float(params["saturation_adu"]), **bins)


def image_to_array(msg: Image, expected_encoding: str) -> np.ndarray | None:
    """The frame as a 2-D array, or None when the message is malformed or of another encoding."""
    if msg.encoding != expected_encoding or msg.encoding not in ENCODINGS:
        return None
    dtype = ENCODINGS[msg.encoding]
    if msg.is_bigendian and dtype.itemsize > 1:
        dtype = dtype.newbyteorder(">")
    rows, cols = int(msg.height), int(msg.width)
    if rows <= 0 or cols <= 0 or msg.step != cols * dtype.itemsize or len(msg.data) != rows * msg.step:
        return None
    return np.frombuffer(msg.data, dtype=dtype).reshape(rows, cols).astype(dtype.newbyteorder("="), copy=False)


class TrackerNode(Node):
    def __init__(self) -> None:
        super().__init__("hexapole_tracker")
        self.params = p = declare_parameters(self, DEFAULTS, DESCRIPTIONS, read_only=DEFAULTS)  # read once at start
        self.tracker = load_tracker(p)
        self.last_valid_m = np.zeros(3)
        self.counts = {status: 0 for status in TrackStatus}
        self.lateral_only_count = 0
        self.lateral_only = bool(p["lateral_only"])
        self.position_std_m = np.array(p["position_std_m"], dtype=float)
        if self.lateral_only:
            self.position_std_m[2] = np.inf  # no z measured
        self.malformed = 0
        self.frames_seen = 0
        self.track_ms = 0.0
        self.position_pub = self.create_publisher(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
        self._subscription = None
        self._ready_timer = self.create_timer(0.05, self._subscribe_when_connected, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.diagnostics = NodeDiagnostics(
            self, lambda: {**{s.name.lower(): n for s, n in self.counts.items()}, "lateral_only": self.lateral_only_count, "malformed": self.malformed,
                           "last_track_ms": round(self.track_ms, 3)},
            lambda: (WARN, f"{self.counts[TrackStatus.LOST]} lost frames") if self.counts[TrackStatus.LOST] else (OK, "tracking"),
        )
        if self.lateral_only:
            unused = f" (z_model_file {p['z_model_file']} not used)" if p["z_model_file"] else ""
            self.get_logger().info(f"lateral only: x, y with status LATERAL_ONLY, no z{unused}; ROI {self.tracker.config.roi_px}")
        else:
            lo, hi = self.tracker.z_model.range_m
            self.get_logger().info(f"z model {p['z_model_file']}: {self.tracker.z_model.z_m.size} knots, "
                                   f"{lo * 1e6:+.2f} .. {hi * 1e6:+.2f} um, ROI {self.tracker.z_model.roi_px}")

    def _subscribe_when_connected(self) -> None:
        if self._subscription is None and self.position_pub.get_subscription_count() >= self.params["min_position_subscribers"]:
            self._subscription = self.create_subscription(Image, TOPIC_IMAGE, self._on_image, SENSOR_QOS)
            self._ready_timer.cancel()
            self.get_logger().info(f"{self.position_pub.get_subscription_count()} position readers: subscribed to {TOPIC_IMAGE}")

    def _lateral_only(self, frame: np.ndarray) -> tuple[int, np.ndarray, float]:
        """Status, position and residual of a frame without z: LATERAL_ONLY (x, y fresh, z the last valid) or LOST."""
        lateral = self.tracker.lateral(frame)
        if isinstance(lateral, LateralResult):
            xy = (IMAGE_TO_MEASUREMENT @ np.array([lateral.x_m, lateral.y_m, 0.0]))[:2]
            if np.all(np.isfinite(xy)):
                self.lateral_only_count += 1
                self.last_valid_m = np.array([xy[0], xy[1], self.last_valid_m[2]])
                return BeadPosition.STATUS_LATERAL_ONLY, self.last_valid_m, 0.0
        self.counts[TrackStatus.LOST] += 1
        reason = lateral.reason if isinstance(lateral, TrackResult) else "non-finite lateral position"
        self.get_logger().warning(f"frame LOST: {reason}", throttle_duration_sec=1.0)
        return BeadPosition.STATUS_LOST, self.last_valid_m, 0.0

    def _on_image(self, msg: Image) -> None:
        started = time.perf_counter()
        frame = image_to_array(msg, self.tracker.config.encoding)
        out = BeadPosition()
        out.header.stamp, out.header.frame_id = msg.header.stamp, self.params["frame_id"]
        if frame is None:
            self.malformed += 1
            self.get_logger().warning(f"malformed image or encoding {msg.encoding!r} ({self.malformed} so far)", throttle_duration_sec=1.0)
            status, position, residual = BeadPosition.STATUS_LOST, self.last_valid_m, 0.0
            self.counts[TrackStatus.LOST] += 1
        elif self.lateral_only:
            status, position, residual = self._lateral_only(frame)
        else:
            result = self.tracker.track(frame)
            self.counts[result.status] += 1
            status, residual = STATUS[result.status], result.z_chi2 if np.isfinite(result.z_chi2) else 0.0
            xyz = IMAGE_TO_MEASUREMENT @ np.array([result.x_m, result.y_m, result.z_m])
            if result.status == TrackStatus.TRACKING and np.all(np.isfinite(xyz)):
                self.last_valid_m = position = xyz
            else:
                if result.status == TrackStatus.TRACKING:  # the core never does this; keep the promise anyway
                    status = BeadPosition.STATUS_LOST
                position = self.last_valid_m
                self.get_logger().warning(f"frame {result.status.name}: {result.reason}", throttle_duration_sec=1.0)
        fill_xyz(out.position, position)
        fill_xyz(out.position_std_m, self.position_std_m)
        out.status, out.fit_residual = status, float(residual)
        out.frame_index = self.frames_seen  # images received (the Image message has no frame counter)
        self.frames_seen += 1
        self.position_pub.publish(out)
        self.diagnostics.tick()
        self.track_ms = (time.perf_counter() - started) * 1e3


def main(args=None) -> None:
    from hexapole_control.node_runner import run_node
    run_node(TrackerNode, args)


if __name__ == "__main__":
    main()
