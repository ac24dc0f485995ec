"""Z calibration through the ROS graph (paper Sec. III-B): `scripts/calibrate-z --graph OUT.npz`.

The bead is held in lateral 2-D control and pulled down onto the coverslip
(controller mode 'lateral', tracker `lateral_only`, output node
`accept_lateral_only`); the stage then steps through the range. For each
offset this node publishes /hexapole/stage/command, waits until the frames
carry that offset (/hexapole/stage/state, stamped like the frames), lets
`settle_s` of frame time pass (image stamps: simulated time in lock-step),
and averages the next `frames` frames of /hexapole/camera/image_raw into one
radius vector (hexapole_tracker.calibration). The z model is built from those
vectors, with z = the stage offset: z = 0 is the bead resting on the surface at
zero offset, as in the paper. It is saved with its metadata (pixel size, ROI,
step, range, frames, settle, date, image model, method 'graph', time mode, and
the statistics below).

Statistics: the lateral std of the bead (its symmetric centres in the
calibration frames), the z std of single frames about their step's mean
(the calibration frames tracked with the new model: bead motion on the wall
plus tracking noise) and, in the simulator, the true height above contact
from /hexapole/sim/true_position.

`calibrate_in_graph` starts the simulated graph (camera backend, coverslip at
-bead_radius_m so that the resting bead is in focus at zero offset) and runs
the calibration in it; `run_calibration` is the part that only speaks to the
topics, so on a rig it runs against the rig's nodes configured the same way
(`--attach`).
"""

from __future__ import annotations

import dataclasses
import datetime
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hexapole_tracker.calibration import calibration_step, z_model_from_steps
from hexapole_tracker.tracker import Tracker, TrackerConfig
from hexapole_bringup.z_calibration_run import stage_steps_m, tracker_config_for
from hexapole_tracker.z_model import ZModel
import rclpy
from tqdm import tqdm
from hexapole_bringup.graph import COIL_OUTPUT, CONTROLLER, SIMULATOR, TRACKER, Graph, graph_params_file
from hexapole_control import controller_parameters as cp
from hexapole_common.parameters_file import node_parameters, write_with_overrides
from hexapole_sim import simulator_parameters as sp
from hexapole_common.sensor_geometry import sensor_from_parameters
from hexapole_tracker.tracker_geometry import tracker_config
from hexapole_tracker.tracker_node import DEFAULTS as TRACKER_DEFAULTS, image_to_array
from geometry_msgs.msg import PointStamped
from hexapole_msgs.msg import ControllerStatus
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image
from hexapole_common.ros_conventions import CONTROL_QOS, TOPIC_CAMERA_INFO, TOPIC_CONTROLLER_STATUS, TOPIC_IMAGE, TOPIC_STAGE_COMMAND, TOPIC_STAGE_STATE, TOPIC_TRUE_POSITION

DEFAULT_INITIAL_SETTLE_S = 0.5
"""Frame time let pass before the first step: the bead sinks 1 um in 50 ms under the pull-down force."""
OFFSET_TOLERANCE_M = 1e-12
REPUBLISH_S = 1.0  # wall time after which an unanswered stage command is sent again


@dataclass
class CalibrationStatistics:
    """What the bead did during the calibration frames (metres)."""

    frames_used: int = 0
    frames_lost: int = 0
    lateral_mean_m: list = field(default_factory=lambda: [float("nan")] * 2)
    lateral_std_m: list = field(default_factory=lambda: [float("nan")] * 2)
    z_frame_std_m: float = float("nan")  # single-frame tracked z about its step's mean (wall motion plus tracking noise)
    z_model_residual_rms_m: float = float("nan")  # step means of the tracked z minus the knot (the model's self-consistency)
    true_height_mean_m: float | None = None  # simulator only: true z above contact, point samples at the control ticks
    true_height_std_m: float | None = None
    wall_time_s: float = float("nan")


class CalibrationIO:
    """The ROS side: stage commands out; images, stage states, camera info, controller status and truth in.

    Spins its own node in a background thread; frames are handed out in stamp order by frames_at().
    """

    def __init__(self, name: str = "hexapole_z_calibration") -> None:


        self._point_type = PointStamped
        self.node = Node(name)
        self._cv = threading.Condition()
        self._images: deque = deque()  # (stamp ns, Image), oldest first
        self._offsets: dict[int, np.ndarray] = {}  # frame stamp ns -> stage offset applied to that frame
        self._truth: deque = deque()  # (stamp ns, true z)
        self.camera_info = None
        self.controller_mode: str | None = None
        self.images_received = 0
        self.stage_pub = self.node.create_publisher(PointStamped, TOPIC_STAGE_COMMAND, CONTROL_QOS)
        # reliable and deep: the simulator counts this reader (min_image_subscribers) and no frame is dropped
        self.node.create_subscription(Image, TOPIC_IMAGE, self._on_image, CONTROL_QOS)
        self.node.create_subscription(PointStamped, TOPIC_STAGE_STATE, self._on_stage, CONTROL_QOS)
        self.node.create_subscription(CameraInfo, TOPIC_CAMERA_INFO, self._on_info, CONTROL_QOS)
        self.node.create_subscription(ControllerStatus, TOPIC_CONTROLLER_STATUS, self._on_status, CONTROL_QOS)
        self.node.create_subscription(PointStamped, TOPIC_TRUE_POSITION, self._on_truth, CONTROL_QOS)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self.executor.spin, name="calibration_io", daemon=True)
        self._thread.start()

    @staticmethod
    def _ns(stamp) -> int:
        return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)

    def _on_image(self, msg) -> None:
        with self._cv:
            self._images.append((self._ns(msg.header.stamp), msg))
            self.images_received += 1
            self._cv.notify_all()

    def _on_stage(self, msg) -> None:
        with self._cv:
            self._offsets[self._ns(msg.header.stamp)] = np.array([msg.point.x, msg.point.y, msg.point.z])
            self._cv.notify_all()

    def _on_info(self, msg) -> None:
        self.camera_info = msg

    def _on_status(self, msg) -> None:
        self.controller_mode = msg.mode

    def _on_truth(self, msg) -> None:
        with self._cv:
            self._truth.append((self._ns(msg.header.stamp), msg.point.z))

    def truth_between(self, first_ns: int, last_ns: int) -> np.ndarray:
        with self._cv:
            return np.array([z for t, z in self._truth if first_ns <= t <= last_ns])

    def command(self, offset_m) -> None:
        msg = self._point_type()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.point.x, msg.point.y, msg.point.z = (float(v) for v in offset_m)
        self.stage_pub.publish(msg)

    def wait(self, condition, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out after {timeout_s:.0f} s waiting for {what}")
            time.sleep(0.02)

    def _next(self, timeout_s: float, what: str):
        """The oldest unread frame (stamp ns, Image, its stage offset or None)."""
        with self._cv:
            if not self._cv.wait_for(lambda: self._images, timeout_s):
                raise TimeoutError(f"no image for {timeout_s:.0f} s while waiting for {what}: is the graph running?")
            stamp, msg = self._images.popleft()
            self._cv.wait_for(lambda: stamp in self._offsets, 1.0)  # published just before the frame
            offset = self._offsets.pop(stamp, None)
            for old in [t for t in self._offsets if t < stamp]:
                del self._offsets[old]
            return stamp, msg, offset

    def frames_at(self, offset_m, settle_s: float, count: int, encoding: str, timeout_s: float, window: list | None = None):
        """Yield `count` frames (2-D arrays) exposed at stage offset_m, from settle_s after the first such frame on.

        Commands the offset (again every REPUBLISH_S of wall time until a frame shows it); frames in between are dropped.
        window, if given, receives the stamps (ns) of the first and last frame yielded.
        """

        target = np.asarray(offset_m, dtype=float)
        self.command(target)
        sent, first, given = time.monotonic(), None, 0
        while given < count:
            stamp, msg, offset = self._next(timeout_s, f"frames at stage offset {target.tolist()} m")
            here = offset is not None and np.all(np.abs(offset - target) <= OFFSET_TOLERANCE_M)
            if first is None:
                if not here:
                    if time.monotonic() - sent > REPUBLISH_S:
                        self.command(target)
                        sent = time.monotonic()
                    continue
                first = stamp
            if not here or stamp < first + int(round(settle_s * 1e9)):
                continue
            frame = image_to_array(msg, encoding)
            if frame is None:
                continue
            if window is not None:
                window[:] = [window[0] if given else stamp, stamp]
            given += 1
            yield frame

    def drain_until(self, frame_time_s: float, timeout_s: float) -> None:
        """Drop frames until one stamped frame_time_s after the first frame seen (the bead settling on the surface)."""
        start, _, _ = self._next(timeout_s, "the first frame")
        while True:
            stamp, _, _ = self._next(timeout_s, "the bead to settle")
            if stamp >= start + int(round(frame_time_s * 1e9)):
                return

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def run_calibration(io: CalibrationIO, tracker: Tracker, stage_m, frames: int, settle_s: float,
                    initial_settle_s: float = DEFAULT_INITIAL_SETTLE_S, timeout_s: float = 60.0, min_frames: int | None = None,
                    progress: bool = True, wait_for_graph_s: float = 120.0) -> tuple[ZModel, CalibrationStatistics]:
    """Step the stage through stage_m (increasing) in a running graph and build the z model (module doc)."""

    started = time.perf_counter()
    stage_m = np.asarray(stage_m, dtype=float)
    io.wait(lambda: io.stage_pub.get_subscription_count() >= 1, wait_for_graph_s, "a stage (a subscriber of the stage command)")
    io.wait(lambda: io.images_received > 0, wait_for_graph_s, "the first image")
    io.drain_until(initial_settle_s, timeout_s)
    try:
        io.wait(lambda: io.controller_mode is not None, 5.0, "controller status")
    except TimeoutError:
        raise RuntimeError("no controller status: a controller that is not in 'lateral' mode refuses LATERAL_ONLY positions") from None
    if io.controller_mode != "lateral":
        raise RuntimeError(f"the controller is in mode {io.controller_mode!r}: the z calibration needs 'lateral' "
                           "(lateral 2-D control, the bead pulled down onto the coverslip)")
    need = min_frames if min_frames is not None else min(10, int(frames))
    steps_done, kept, windows = [], [], []
    steps = tqdm(stage_m, desc="z calibration", unit="step", disable=not progress)
    for dz in steps:
        steps.set_postfix_str(f"stage {dz * 1e6:+.2f} um")
        window: list = []
        laterals: list = []
        stack = io.frames_at((0.0, 0.0, dz), settle_s, frames, tracker.config.encoding, timeout_s, window)
        steps_done.append(calibration_step(tracker, stack, need, keep=laterals))
        kept.append([(lr.x_m, lr.y_m, lr.fit.profile.astype(np.float32), lr.fit.counts.astype(np.float32), lr.fit.angular) for lr in laterals])
        windows.append(tuple(window))
    io.command((0.0, 0.0, 0.0))
    model = z_model_from_steps(tracker, stage_m, steps_done)  # with the acceptance thresholds measured on these frames
    stats = _statistics(model, tracker, stage_m, kept, frames)
    truth = np.concatenate([io.truth_between(*w) for w in windows if len(w) == 2] or [np.zeros(0)])
    if truth.size:
        stats.true_height_mean_m, stats.true_height_std_m = float(truth.mean()), float(truth.std())
    stats.wall_time_s = time.perf_counter() - started
    return model, stats


def _statistics(model: ZModel, tracker: Tracker, stage_m, kept, frames: int) -> CalibrationStatistics:
    """Lateral and z spread of the calibration frames (the z from the new model; see module doc)."""
    xy = np.array([(x, y) for step in kept for x, y, _, _, _ in step])
    deviations, means = [], []
    for dz, step in zip(stage_m, kept):
        z = np.array([model.match(p.astype(float), n.astype(float), tracker.config.extra_variance_e2, angular=g).z_m for _, _, p, n, g in step])
        z = z[np.isfinite(z)]
        if z.size >= 2:
            deviations.append(z - z.mean())
            means.append(z.mean() - dz)
    deviations = np.concatenate(deviations) if deviations else np.zeros(0)
    used = int(xy.shape[0]) if xy.size else 0
    return CalibrationStatistics(
        frames_used=used, frames_lost=int(len(stage_m) * frames - used),
        lateral_mean_m=xy.mean(axis=0).tolist() if used else [float("nan")] * 2,
        lateral_std_m=xy.std(axis=0).tolist() if used else [float("nan")] * 2,
        z_frame_std_m=float(deviations.std()) if deviations.size else float("nan"),
        z_model_residual_rms_m=float(np.sqrt(np.mean(np.square(means)))) if means else float("nan"),
    )


def graph_overrides(sim_params: dict, seed: int) -> dict[str, dict]:
    """Per-node parameters of the calibration graph, written into its params file (which -p could not override)."""

    return {
        SIMULATOR: {"coverslip_z_m": -float(sim_params["bead_radius_m"]),  # the resting bead centre at the focal plane
                    "min_image_subscribers": 2, "seed": int(seed)},  # the tracker and this calibrator
        TRACKER: {"lateral_only": True},
        CONTROLLER: {"mode": "lateral"},
        COIL_OUTPUT: {"accept_lateral_only": True},
    }


def metadata(stage_m, frames: int, settle_s: float, time_mode: str, tracker_config: TrackerConfig, stats: CalibrationStatistics,
             image_model: dict, extra: dict | None = None) -> dict:
    return {
        "source": "z calibration through the ROS graph (hexapole_bringup.graph_calibration)",
        "method": "graph", "time_mode": time_mode,
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "pixel_size_m": tracker_config.pixel_size_m, "roi_px": list(tracker_config.roi_px),
        "step_m": round(float(np.diff(stage_m).min()), 12), "range_m": [float(stage_m[0]), float(stage_m[-1])],
        "frames_per_step": int(frames), "settle_s": float(settle_s),
        "image_model": image_model, "statistics": dataclasses.asdict(stats), **(extra or {}),
    }


def calibrate_in_graph(output, half_range_m: float = 9.4e-6, step_m: float = 200e-9, frames: int = 100, settle_s: float = 0.1,
                       time_mode: str = "lockstep", params_file=None, log_dir="log/calibrate-z", seed: int = 0,
                       initial_settle_s: float = DEFAULT_INITIAL_SETTLE_S, progress: bool = True,
                       timeout_s: float = 60.0) -> tuple[ZModel, dict]:
    """Start the simulated graph set up for the calibration, calibrate, stop it, save the model at `output`."""


    params_file = Path(params_file) if params_file else graph_params_file()
    Path(log_dir).mkdir(parents=True, exist_ok=True)
    base = params_file
    params_file = write_with_overrides(base, graph_overrides(node_parameters(base, SIMULATOR, sp.DEFAULTS), seed),
                                       Path(log_dir) / "calibration_graph.yaml")
    sim = node_parameters(params_file, SIMULATOR, sp.DEFAULTS)
    camera = sp.make_camera_backend(sim).camera
    tracker = Tracker(tracker_config_for(camera.config))
    controller = node_parameters(params_file, CONTROLLER, cp.DEFAULTS)
    stage = stage_steps_m(half_range_m, step_m)
    owns = not rclpy.ok()
    if owns:
        rclpy.init()
    io = CalibrationIO()
    try:
        with Graph(params_file, log_dir, time_mode=time_mode, with_tracker=True) as graph:
            try:
                model, stats = run_calibration(io, tracker, stage, frames, settle_s, initial_settle_s, timeout_s, progress=progress)
            except (TimeoutError, RuntimeError) as error:
                dead = [name for name, alive in graph.running().items() if not alive]
                raise RuntimeError(f"{error}" + (f"; node(s) exited: {', '.join(dead)} (logs in {log_dir})" if dead else "")) from error
    finally:
        io.close()
        if owns:
            rclpy.try_shutdown()
    image_model = {"camera": camera.config.as_dict(), "optics": dataclasses.asdict(camera.optics.config)}
    extra = {"seed": int(seed), "coverslip_z_m": sim["coverslip_z_m"], "initial_settle_s": float(initial_settle_s),
             "controller": {"mode": "lateral", "lateral_law": controller["lateral_law"], "pull_down_force_n": controller["pull_down_force_n"]}}
    meta = metadata(stage, frames, settle_s, time_mode, tracker.config, stats, image_model, extra)
    model.save(output, meta)
    ZModel.load(output)  # what the tracker node will read
    return model, meta


def calibrate_attached(output, half_range_m: float = 9.4e-6, step_m: float = 200e-9, frames: int = 100, settle_s: float = 0.1,
                       initial_settle_s: float = DEFAULT_INITIAL_SETTLE_S, progress: bool = True, timeout_s: float = 60.0,
                       tracker_params: dict | None = None) -> tuple[ZModel, dict]:
    """Calibrate in a graph that is already running (a rig) and set up as calibrate_in_graph sets up the simulated one.

    The tracker geometry comes from /hexapole/camera/camera_info (ROI size from its roi, pixel size = 1 / K[0]); the camera's noise model
    from tracker_params (the tracker node's parameters, its defaults when None).
    """


    owns = not rclpy.ok()
    if owns:
        rclpy.init()
    io = CalibrationIO()
    try:
        io.wait(lambda: io.camera_info is not None, 120.0, "camera info on /hexapole/camera/camera_info")
        info = io.camera_info
        r = info.roi  # the image's window on the sensor (ROS: all zero = the full sensor)
        roi_px = (int(r.height), int(r.width)) if r.width and r.height else (int(info.height), int(info.width))
        params = dict(TRACKER_DEFAULTS, **(tracker_params or {}), pixel_size_m=1.0 / info.k[0], roi_px=roi_px,
                      sensor_px=(int(info.height), int(info.width)))
        tracker = Tracker(tracker_config(sensor_from_parameters(params)))
        stage = stage_steps_m(half_range_m, step_m)
        model, stats = run_calibration(io, tracker, stage, frames, settle_s, initial_settle_s, timeout_s, progress=progress)
    finally:
        io.close()
        if owns:
            rclpy.try_shutdown()
    image_model = {"camera_info": {"height": int(info.height), "width": int(info.width), "k": list(info.k)},
                   "tracker_camera": {k: params[k] for k in ("bit_depth", "gain_e_per_adu", "offset_adu", "read_noise_e", "full_well_e")}}
    meta = metadata(stage, frames, settle_s, "attached", tracker.config, stats, image_model)
    model.save(output, meta)
    ZModel.load(output)
    return model, meta


def summary(meta: dict) -> str:
    """Human-readable lines about a graph calibration's bead statistics."""
    s = meta["statistics"]
    nm = 1e9
    lines = [f"frames used {s['frames_used']}, lost {s['frames_lost']}; wall time {s['wall_time_s']:.1f} s",
             f"lateral mean {s['lateral_mean_m'][0] * nm:+.1f}, {s['lateral_mean_m'][1] * nm:+.1f} nm, "
             f"std {s['lateral_std_m'][0] * nm:.1f}, {s['lateral_std_m'][1] * nm:.1f} nm",
             f"z std of single frames about their step mean {s['z_frame_std_m'] * nm:.2f} nm; "
             f"step means minus knots {s['z_model_residual_rms_m'] * nm:.2f} nm rms"]
    if s.get("true_height_mean_m") is not None:
        lines.append(f"true height above contact (simulator): mean {s['true_height_mean_m'] * nm:.2f} nm, "
                     f"std {s['true_height_std_m'] * nm:.2f} nm")
    return "\n".join(lines)
