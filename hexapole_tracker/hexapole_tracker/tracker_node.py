"""Tracker node: camera images in, 3-D bead positions out (paper Sec. III).

Subscribes /hexapole/camera/image_raw (sensor_msgs/Image, sensor-data QoS:
best effort, as camera drivers offer; `image_reliability: reliable` for a
reliable publisher whose every frame must arrive: lock-step, bag replay)
and /hexapole/camera/camera_info, pairs each image with the CameraInfo of its
stamp (where its ROI lies on the sensor: docs/field-of-view.md), tracks each
frame on its own with hexapole_tracker.tracker.Tracker and the z model of the
parameter `z_model_file` (an image larger than the model's ROI, a search
frame, is cut to a ROI about its bead first), maps the result through the
CameraInfo (roi, K) to the measurement frame, and publishes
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
node at start with the reason. An image without its CameraInfo (a CameraInfo of a later stamp came first, or none
came within camera_info_wait_s, reliable: reliable_camera_info_wait_s; camera_info_pairing), or whose CameraInfo has
another pixel size, a roi off the sensor or of another size than the image, is LOST, counted
(bad_camera_info) and logged. Lock-step: the image subscription is created
only once `min_position_subscribers` readers (controller, output node, any
recorder) see this node's positions, so the simulator, which waits for an
image subscriber, starts when the whole chain is connected.

OPENBLAS_NUM_THREADS=1 (BLAS threads double the core's CPU time,
docs/tracking.md): set by the launcher (hexapole_bringup.graph), and here before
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
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402

from hexapole_control.actuator_geometry import MEASUREMENT_FRAME_ID  # noqa: E402
from hexapole_common.ros_conventions import (  # noqa: E402
    CONTROL_QOS, SENSOR_QOS, TOPIC_BEAD_POSITION, TOPIC_CAMERA_INFO, TOPIC_IMAGE, declare_parameters, fill_xyz, stamp_key,
)
from hexapole_common.ros_diagnostics import OK, WARN, NodeDiagnostics  # noqa: E402

from .bead_search import find_bead_rc  # noqa: E402
from .camera_info_pairing import CameraInfoPairing  # noqa: E402
from hexapole_common.image_messages import IMAGE_RELIABLE_QOS, ImageWindow, image_window  # noqa: E402
from hexapole_common.sensor_geometry import Roi, sensor_from_parameters, sensor_parameter_defaults  # noqa: E402
from .tracker import LateralResult, TrackResult, TrackStatus, Tracker, TrackerConfig  # noqa: E402
from .tracker_geometry import tracker_config  # noqa: E402
from .z_model import ZModel  # noqa: E402
from hexapole_common.node_runner import run_node

IMAGE_TO_MEASUREMENT = np.eye(3)  # the camera's x (columns), y (rows), z (above focus) are the measurement frame's axes
STATUS = {TrackStatus.TRACKING: BeadPosition.STATUS_TRACKING, TrackStatus.LOST: BeadPosition.STATUS_LOST,
          TrackStatus.OUT_OF_RANGE: BeadPosition.STATUS_OUT_OF_RANGE}
IMAGE_SUBSCRIPTION_QOS = {"best_effort": SENSOR_QOS, "reliable": IMAGE_RELIABLE_QOS}
PENDING_IMAGES = {"best_effort": 64, "reliable": 1024}
"""Images that may wait for their CameraInfo at once (the oldest is LOST beyond): best effort 50 ms at 1 kHz; reliable
5 s at 200 Hz (a 128 px mono16 image is 32 KiB: 32 MiB at most)."""
ENCODINGS = {"mono16": np.dtype("<u2"), "mono8": np.dtype("u1")}

SENSOR_DEFAULTS, SENSOR_DESCRIPTIONS = sensor_parameter_defaults()
FRAME_CHECKS = ("min_background_e", "max_saturated_fraction", "detection_sigma", "min_bead_bins", "edge_margin_px", "max_iterations")
"""TrackerConfig fields that decide LOST before any fit, and the fit's step limit: node parameters with TrackerConfig's defaults."""
DEFAULTS = {
    "z_model_file": "",
    "lateral_only": False,
    **SENSOR_DEFAULTS,
    "frame_id": MEASUREMENT_FRAME_ID,
    "position_std_m": (1e-9, 1e-9, 5e-9),
    "min_position_subscribers": 2,
    "camera_info_wait_s": 0.05,
    "reliable_camera_info_wait_s": 5.0,
    "image_reliability": "best_effort",
    "max_lateral_chi2": 0.0,
    "max_z_chi2": 0.0,
    "threshold_scale": 1.0,
    "weight_by_calibrated_spread": False,
    "motion_blur": True,
    "mask_sigma": -1.0,
    "mask_box_px": TrackerConfig().mask_box_px,
    **{name: getattr(TrackerConfig(), name) for name in FRAME_CHECKS},  # TrackerConfig's defaults, defined there
}
DESCRIPTIONS = {
    "z_model_file": "z model (.npz from scripts/calibrate-z); required unless lateral_only",
    "lateral_only": "x, y only, status LATERAL_ONLY, no z model (the z calibration, controller in 'lateral' mode)",
    **SENSOR_DESCRIPTIONS,
    "roi_px": "tracking ROI rows, columns without a z model (lateral_only); a z model carries its own",
    "pixel_size_m": "pixel size at the sample, m (must equal the z model's and the camera_info's)",
    "frame_id": "frame of the published positions (the measurement frame)",
    "position_std_m": "1-sigma uncertainty reported per axis, m (docs/tracking.md: well below these in simulation)",
    "min_position_subscribers": "subscribe to images only once this many readers see the positions (controller, output node, recorders)",
    "camera_info_wait_s": "best effort: wall time an image waits for its camera_info (same stamp) before it is LOST for want of one, s "
                          "(sooner when a camera_info of a later stamp comes first: its own was lost)",
    "reliable_camera_info_wait_s": "the same with reliable images, s: a reliable writer resends a missed camera_info after its next "
                                   "heartbeat, which may take seconds",
    "image_reliability": "images and camera_info: 'best_effort' (sensor data, what camera drivers offer; a frame sent before this "
                         "reader has matched is lost) or 'reliable' (every frame of a reliable publisher arrives: lock-step, replay)",
    "max_lateral_chi2": "LOST above this symmetric-fit misfit per pixel; 0: the z model's, measured per z by its calibration "
                        "(lateral_only: 0 is no limit); docs/tracking.md 'Acceptance thresholds'",
    "max_z_chi2": "LOST above this radius-vector misfit per bin; 0: the z model's, measured per z by its calibration",
    "threshold_scale": "multiplies the z model's thresholds (1: as calibrated)",
    "weight_by_calibrated_spread": "z fit: down-weight the bins the calibration found spread (images with non-radial structure; "
                                   "costs precision on a radially symmetric bead)",
    "motion_blur": "a frame whose radius vector fails the z threshold is matched again as a bead blurred by its motion during the "
                   "exposure (second order in the path, docs/tracking.md 'Motion blur'); false: such frames are LOST",
    "mask_sigma": "leave out the pixels where the frame's departure from one symmetric bead, averaged over mask_box_px x mask_box_px, "
                  "exceeds this many stds of that average (dust, hot pixels, a second bead), and refit; negative: the z model's "
                  "(its calibration's choice), 0: never; docs/tracking.md 'Masking what is not the bead'",
    "mask_box_px": "side of that average, pixels",
    "min_background_e": "LOST ('too dark') when the median of the frame's 4 x 4 blocks is below this, photoelectrons",
    "max_saturated_fraction": "LOST ('saturated pixels') when more than this fraction of the pixels is at the full well (0: any)",
    "detection_sigma": "a 4 x 4 block is part of a bead when it differs from the background by this many noise stds",
    "min_bead_bins": "LOST ('no bead') with fewer such blocks",
    "edge_margin_px": "LOST ('bead at the edge of the ROI') when the centre is nearer the ROI's edge than this, pixels",
    "max_iterations": "lateral Gauss-Newton steps at most (the fit stops earlier when converged)",
}


def load_tracker(params: dict) -> Tracker:
    """The tracker these parameters describe; ValueError with the reason when the z model is missing or does not fit
    (another pixel size, another ROI than the sensor parameters' roi_px, other bins)."""
    path = params["z_model_file"]
    sensor = sensor_from_parameters(params)  # ValueError for refused values
    if params["lateral_only"]:  # no z model: the geometry comes from the parameters
        return Tracker(tracker_config(sensor, **acceptance_thresholds(params)))
    if not path:
        raise ValueError("z_model_file is not set (make one with scripts/calibrate-z)")
    if not os.path.isfile(path):
        raise ValueError(f"z_model_file {path!r} does not exist (make one with scripts/calibrate-z)")
    model = ZModel.load(path)  # ValueError for corrupt files
    if model.roi_px != sensor.roi_px and tuple(params["roi_px"]) != tuple(SENSOR_DEFAULTS["roi_px"]):
        raise ValueError(f"z model of a {model.roi_px} px ROI, but roi_px is {sensor.roi_px}")
    return Tracker(tracker_config(sensor, model.roi_px, bin_width_px=model.bin_width_px, **acceptance_thresholds(params)),
                   model)  # ValueError for a model of another geometry


def acceptance_thresholds(params: dict) -> dict:
    """TrackerConfig's acceptance and frame-check fields from the node parameters (a limit of 0: the z model's, measured by
    its calibration); TrackerConfig refuses values out of range (ValueError)."""
    fixed = {name: float(params[name]) if float(params[name]) > 0 else None for name in ("max_lateral_chi2", "max_z_chi2")}
    checks = {name: type(DEFAULTS[name])(params[name]) for name in FRAME_CHECKS}
    return {**fixed, "threshold_scale": float(params["threshold_scale"]),
            "weight_by_calibrated_spread": bool(params["weight_by_calibrated_spread"]), "motion_blur": bool(params["motion_blur"]),
            "mask_sigma": float(params["mask_sigma"]) if float(params["mask_sigma"]) >= 0 else None,
            "mask_box_px": int(params["mask_box_px"]), **checks}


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


def tracking_crop(frame: np.ndarray, roi_px) -> tuple[np.ndarray, Roi] | None:
    """A search frame (larger than the tracking ROI) cut to a tracking ROI about its bead (find_bead_rc), kept on the
    frame: (crop, where it lies in the frame); None when the frame is smaller than the ROI."""
    rows, cols = (int(v) for v in roi_px)
    if frame.shape[0] < rows or frame.shape[1] < cols:
        return None
    row, col = find_bead_rc(frame, min(rows, cols))
    x = int(np.clip(round(col - (cols - 1) / 2), 0, frame.shape[1] - cols))
    y = int(np.clip(round(row - (rows - 1) / 2), 0, frame.shape[0] - rows))
    crop = Roi(x, y, cols, rows)
    return np.ascontiguousarray(crop.crop(frame)), crop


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
        self.bad_camera_info = 0  # images LOST for their camera_info: missing, another pixel size, a ROI off the sensor or of another size
        self.search_frames = 0  # frames larger than the tracking ROI (a search for a lost bead)
        self.blurred_frames = 0  # TRACKING frames whose z came from the motion-blurred match (blurred_match.py)
        self.frames_seen = 0
        self.track_ms = 0.0
        self._position_msg = BeadPosition()  # refilled for every frame (publish serialises it; a fresh one costs 25-50 us)
        self.position_pub = self.create_publisher(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
        self._subscription = None
        if p["image_reliability"] not in IMAGE_SUBSCRIPTION_QOS:
            raise ValueError(f"image_reliability must be one of {sorted(IMAGE_SUBSCRIPTION_QOS)}, got {p['image_reliability']!r}")
        self._image_qos = IMAGE_SUBSCRIPTION_QOS[p["image_reliability"]]
        wait_s = float(p["camera_info_wait_s"] if p["image_reliability"] == "best_effort" else p["reliable_camera_info_wait_s"])
        # images and their CameraInfo, matched by stamp. Reliable: a lost CameraInfo holds back every later one until the
        # writer repairs the gap (ordered delivery), while images keep coming: up to the wait's worth of them may wait
        self.pairing = CameraInfoPairing(wait_s, max_pending=PENDING_IMAGES[p["image_reliability"]])
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._ready_timer = self.create_timer(0.05, self._subscribe_when_connected, clock=steady)
        self._pending_timer = self.create_timer(min(max(wait_s / 2, 0.005), 0.1), self._flush_pending, clock=steady)
        self.diagnostics = NodeDiagnostics(
            self, lambda: {**{s.name.lower(): n for s, n in self.counts.items()}, "lateral_only": self.lateral_only_count, "malformed": self.malformed,
                           "bad_camera_info": self.bad_camera_info, "search_frames": self.search_frames,
                           "blurred_frames": self.blurred_frames, "last_track_ms": round(self.track_ms, 3)},
            lambda: (WARN, f"{self.counts[TrackStatus.LOST]} lost frames") if self.counts[TrackStatus.LOST] else (OK, "tracking"),
        )
        if self.lateral_only:
            unused = f" (z_model_file {p['z_model_file']} not used)" if p["z_model_file"] else ""
            self.get_logger().info(f"lateral only: x, y with status LATERAL_ONLY, no z{unused}; ROI {self.tracker.config.roi_px}")
        else:
            model = self.tracker.z_model
            lo, hi = model.range_m
            lateral = [self.tracker.thresholds_at(z)[0] for z in model.z_m]
            axial = [self.tracker.thresholds_at(z)[1] for z in model.z_m]
            self.get_logger().info(f"z model {p['z_model_file']}: {model.z_m.size} knots, "
                                   f"{lo * 1e6:+.2f} .. {hi * 1e6:+.2f} um, ROI {model.roi_px}; LOST above lateral chi2 "
                                   f"{min(lateral):.2f}-{max(lateral):.2f}, z chi2 {min(axial):.2f}-{max(axial):.2f}; "
                                   + ("no flat field" if model.flat_field is None else
                                      f"flat field of {model.flat_field.frames} frames at sensor row, col {model.flat_field.origin_px}"))

    def _subscribe_when_connected(self) -> None:
        if self._subscription is None and self.position_pub.get_subscription_count() >= self.params["min_position_subscribers"]:
            self.create_subscription(CameraInfo, TOPIC_CAMERA_INFO, self._on_camera_info, self._image_qos)
            self._subscription = self.create_subscription(Image, TOPIC_IMAGE, self._on_image, self._image_qos)
            self._ready_timer.cancel()
            self.get_logger().info(f"{self.position_pub.get_subscription_count()} position readers: subscribed to {TOPIC_IMAGE} "
                                   f"({self.params['image_reliability']})")

    # --- images and their CameraInfo, matched by stamp ----------------------------------
    def _on_camera_info(self, msg: CameraInfo) -> None:
        for image, info in self.pairing.on_info(stamp_key(msg.header.stamp), msg):
            self._process(image, info)

    def _on_image(self, msg: Image) -> None:
        for image, info in self.pairing.on_image(stamp_key(msg.header.stamp), msg, time.monotonic()):
            self._process(image, info)

    def _flush_pending(self) -> None:
        """Images whose CameraInfo has not come within the wait: LOST (never tracked without knowing the ROI)."""
        for image, info in self.pairing.expire(time.monotonic()):
            self._process(image, info)

    # --- tracking ------------------------------------------------------------------------
    def _reject(self, reason: str, counter: str) -> tuple[int, np.ndarray, float]:
        setattr(self, counter, getattr(self, counter) + 1)
        self.counts[TrackStatus.LOST] += 1
        self.get_logger().warning(f"frame LOST: {reason} ({getattr(self, counter)} {counter.replace('_', ' ')} so far)", throttle_duration_sec=1.0)
        return BeadPosition.STATUS_LOST, self.last_valid_m, 0.0

    def _lateral_only(self, frame: np.ndarray, window: ImageWindow) -> tuple[int, np.ndarray, float]:
        """Status, position and residual of a frame without z: LATERAL_ONLY (x, y fresh, z the last valid) or LOST."""
        lateral = self.tracker.lateral(frame)
        if isinstance(lateral, LateralResult):
            xy = (IMAGE_TO_MEASUREMENT @ np.array([*window.to_measurement_m(lateral.x_m, lateral.y_m), 0.0]))[:2]
            if np.all(np.isfinite(xy)):
                self.lateral_only_count += 1
                self.last_valid_m = np.array([xy[0], xy[1], self.last_valid_m[2]])
                return BeadPosition.STATUS_LATERAL_ONLY, self.last_valid_m, 0.0
        self.counts[TrackStatus.LOST] += 1
        reason = lateral.reason if isinstance(lateral, TrackResult) else "non-finite lateral position"
        self.get_logger().warning(f"frame LOST: {reason}", throttle_duration_sec=1.0)
        return BeadPosition.STATUS_LOST, self.last_valid_m, 0.0

    def _tracked(self, frame: np.ndarray, window: ImageWindow) -> tuple[int, np.ndarray, float]:
        result = self.tracker.track(frame, (window.roi.y_px, window.roi.x_px))  # the ROI's place on the sensor: the flat field's
        self.counts[result.status] += 1
        status, residual = STATUS[result.status], result.z_chi2 if np.isfinite(result.z_chi2) else 0.0
        if result.status == TrackStatus.TRACKING:
            self.blurred_frames += result.blur_px2 > 0
            xyz = IMAGE_TO_MEASUREMENT @ np.array([*window.to_measurement_m(result.x_m, result.y_m), result.z_m])
            if np.all(np.isfinite(xyz)):
                self.last_valid_m = xyz
                return status, xyz, residual
            status = BeadPosition.STATUS_LOST  # the core never does this; keep the promise anyway
        self.get_logger().warning(f"frame {result.status.name}: {result.reason}", throttle_duration_sec=1.0)
        return status, self.last_valid_m, residual

    def _measure(self, msg: Image, info: CameraInfo | None) -> tuple[int, np.ndarray, float]:
        frame = image_to_array(msg, self.tracker.config.encoding)
        if frame is None:
            return self._reject(f"malformed image or encoding {msg.encoding!r}", "malformed")
        if info is None:
            return self._reject("no camera_info with the image's stamp (the ROI's place on the sensor is unknown)", "bad_camera_info")
        window = image_window(info, frame.shape, self.tracker.config.pixel_size_m)
        if isinstance(window, str):
            return self._reject(window, "bad_camera_info")
        roi_px = tuple(int(v) for v in self.tracker.config.roi_px)
        if frame.shape != roi_px:
            cut = tracking_crop(frame, roi_px)
            if cut is None:
                return self._reject(f"image {frame.shape} smaller than the tracking ROI {roi_px}", "malformed")
            self.search_frames += 1
            frame, crop = cut
            r = window.roi
            window = ImageWindow(Roi(r.x_px + crop.x_px, r.y_px + crop.y_px, crop.width_px, crop.height_px), window.centre_px, window.pixel_size_m)
        return self._lateral_only(frame, window) if self.lateral_only else self._tracked(frame, window)

    def _process(self, msg: Image, info: CameraInfo | None) -> None:
        started = time.perf_counter()
        out = self._position_msg  # every field is set below
        out.header.stamp, out.header.frame_id = msg.header.stamp, self.params["frame_id"]
        status, position, residual = self._measure(msg, info)
        fill_xyz(out.position, position)
        fill_xyz(out.position_std_m, self.position_std_m)
        out.status, out.fit_residual = status, float(residual)
        out.frame_index = self.frames_seen  # images received (the Image message has no frame counter)
        self.frames_seen += 1
        self.position_pub.publish(out)
        self.diagnostics.tick()
        self.track_ms = (time.perf_counter() - started) * 1e3


def main(args=None) -> None:
    run_node(TrackerNode, args)


if __name__ == "__main__":
    main()
