"""Simulator node: the bead, the amplifiers and the camera (or, by default, an ideal tracker).

Publishes /hexapole/sim/true_position, in lock-step /clock, and the
measurement of frame k - d, by `measurement_backend`:
  - 'position' (default): /hexapole/bead/position, the exposure-averaged
    position plus Gaussian noise (an ideal tracker);
  - 'camera': /hexapole/camera/image_raw (sensor_msgs/Image, mono16) and
    /hexapole/camera/camera_info, rendered by hexapole_sim.image_backend from
    the exposure's substep positions; the tracker node turns them into
    /hexapole/bead/position with the image's stamp. Each image is a ROI of
    the camera's sensor (CameraInfo.roi) that follows the tracker's positions
    (hexapole_common.roi_follower; a wider search ROI for a lost bead): this
    node then also reads /hexapole/bead/position.
Subscribes /hexapole/coil_currents/applied and /hexapole/stage/command; with
every frame it publishes /hexapole/stage/state, the stage offset added to that
frame, with the frame's stamp (a reader selects frames taken after a stage
move by it, e.g. the z calibration).

Lock-step: tick k publishes /clock = start + k t_s, waits while a session holds
the loop at that time (hexapole_msgs/LockstepHold on /hexapole/lockstep/hold: a
session carries out its actions due at that tick, then moves its hold on; at
most hold_timeout_s of wall time, then the hold is dropped and counted as a
missed action), publishes frame k - d, waits (up to answer_timeout_s of wall
time) for the applied current that answers that frame, then advances the
plant one sample. Every input of the loop then arrives at a fixed tick, so a
seeded run is the same message for message at any machine load. With the camera
backend (camera_render_ahead, default true) the image of frame k + 1 - d is
rendered during tick k, once the tracker has answered frame k - d (which places
its ROI), while the controller and the output work: its exposure is complete a
tick ahead when d >= 2, so the images are those rendered at their own tick,
only sooner (BeadPlant.upcoming_exposure). Real time: a
wall-clock timer at t_s advances the plant with the newest applied current and publishes the
next frame; an answer that has not arrived by then is a missed deadline. With the camera
backend the frame a tick publishes was rendered at the end of the tick before (camera_render_ahead,
its ROI placed by the tracker's newest answer then): the render, 0.5-1 ms, is not in the loop's
path from frame to answer, which on 2 CPUs made a quarter or more of the frames late.
Either way, applied currents older than input_timeout_s count as zero, as an
amplifier with no input would give.
"""

from __future__ import annotations

import threading
import time
from collections import deque

import numpy as np
import rclpy
from geometry_msgs.msg import PointStamped
from hexapole_msgs.msg import BeadPosition, CoilCurrents, LockstepHold
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image

from hexapole_common.reader_links import reaches_readers
from hexapole_common.ros_conventions import (
    CONTROL_QOS, CONTROLLER_NODE_NAME, LATCHED_QOS, SIMULATOR_NODE_NAME, TOPIC_APPLIED, TOPIC_LOCKSTEP_HOLD, TOPIC_BEAD_POSITION, TOPIC_CAMERA_INFO, TOPIC_COMMAND, TOPIC_IMAGE,
    TOPIC_STAGE_COMMAND, TOPIC_STAGE_STATE, TOPIC_TRUE_POSITION,
    declare_parameters, loop_reader_qos, fill_xyz, msg_to_time, point_to_array, stamp_key, time_to_msg,
)

from hexapole_common.lockstep_actions import TICK_TOLERANCE_S
from hexapole_common.ros_diagnostics import WARN, OK, NodeDiagnostics
from hexapole_common.image_messages import IMAGE_QOS, CameraInfoStamper, ImageStamper

from .simulator_parameters import (
    CAMERA_BACKEND, DEFAULTS, DESCRIPTIONS, LOCKSTEP, POSITION_BACKEND, REALTIME, make_camera_backend, make_late_frames, make_plant,
    make_roi_follower,
    RANGES, READ_ONLY,
)
from hexapole_common.node_runner import run_node

STAGE_RANGE_M = 10e-6  # the piezo stage moves +-10 um (20 um range)


def publish_if_read(publisher, msg) -> None:
    """Publish msg when the topic has a matched reader (a volatile topic: a reader matched later gets none of the
    earlier messages either way); without one, rclpy's conversion and DDS's serialisation of it are saved."""
    if publisher.get_subscription_count():
        publisher.publish(msg)


class SimulatorNode(Node):
    def __init__(self) -> None:
        super().__init__(SIMULATOR_NODE_NAME)
        self.params = p = declare_parameters(self, DEFAULTS, DESCRIPTIONS, RANGES, READ_ONLY)
        if p["time_mode"] not in (LOCKSTEP, REALTIME):
            raise ValueError(f"time_mode {p['time_mode']!r}: use {LOCKSTEP!r} or {REALTIME!r}")
        if p["time_mode"] == LOCKSTEP and self.get_parameter("use_sim_time").value:
            raise ValueError("in lock-step the simulator owns /clock: do not set use_sim_time on it")
        if p["measurement_backend"] not in (POSITION_BACKEND, CAMERA_BACKEND):
            raise ValueError(f"measurement_backend {p['measurement_backend']!r}: use {POSITION_BACKEND!r} or {CAMERA_BACKEND!r}")
        self.plant = make_plant(p)
        self.late_frames = make_late_frames(p)  # lock-step only: older frames at chosen ticks (late_frames.py)
        if self.late_frames.active and p["time_mode"] != LOCKSTEP:
            raise ValueError("late_frame_pattern and late_frame_probabilities are for lock-step (real time has its own late frames)")
        lost_from, lost_count = int(p["lost_frames_start_tick"]), int(p["lost_frames_count"])
        if lost_count and (p["time_mode"] != LOCKSTEP or p["measurement_backend"] != POSITION_BACKEND):
            raise ValueError("lost_frames_count is for lock-step with the position backend")
        self._lost_ticks = range(lost_from, lost_from + lost_count)  # frames published LOST (fault injection)
        self._frame = self.plant.measurement
        self.camera = make_camera_backend(p) if p["measurement_backend"] == CAMERA_BACKEND else None
        self.roi_follower = make_roi_follower(p) if self.camera is not None and p["camera_roi_follows_bead"] else None
        # camera: the next frame is rendered while the others work on this one (lock-step: _render_next; real time: at
        # the end of each tick, so that the next tick publishes at once; module doc)
        self._render_ahead = (self.camera is not None and bool(p["camera_render_ahead"])
                              and not self.late_frames.active and self.plant.upcoming_exposure() is not None)
        self._rendered = None  # (frame key, CameraInfo, Image) of the next frame, rendered ahead
        self.ts = p["sample_time_s"]
        self.missed_deadlines = 0
        self._lock = threading.Condition()
        self._applied = np.zeros(6)
        self._applied_time_s = -np.inf  # simulated time when the newest applied current arrived
        self._answered: set[tuple[int, int]] = set()
        self._holds: dict[str, float] = {}  # session -> simulated time of its next action, s
        self._sessions_seen: set[str] = set()
        self.missed_actions = 0
        self._stopping = threading.Event()
        if self.camera is None:
            self.position_pub = self.create_publisher(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
        else:
            self.image_pub = self.create_publisher(Image, TOPIC_IMAGE, IMAGE_QOS)
            self.info_pub = self.create_publisher(CameraInfo, TOPIC_CAMERA_INFO, IMAGE_QOS)
            sensor = self.camera.config.sensor
            self._camera_info = CameraInfoStamper(sensor.sensor_px, sensor.pixel_size_m, p["camera_frame_id"])
            self._image = ImageStamper(self.camera.config.encoding, p["camera_frame_id"])
            self._setup_roi_follower()
        self.truth_pub = self.create_publisher(PointStamped, TOPIC_TRUE_POSITION, CONTROL_QOS)
        # one message each, refilled every frame and published at once (a fresh message costs tens of us of Python)
        self._truth_msg, self._stage_msg = PointStamped(), PointStamped()
        self._truth_msg.header.frame_id = self._stage_msg.header.frame_id = p["frame_id"]
        self.stage_pub = self.create_publisher(PointStamped, TOPIC_STAGE_STATE, CONTROL_QOS)
        self.create_subscription(CoilCurrents, TOPIC_APPLIED, self._on_applied, loop_reader_qos(p["time_mode"] == LOCKSTEP))
        self.create_subscription(PointStamped, TOPIC_STAGE_COMMAND, self._on_stage, CONTROL_QOS)
        if p["time_mode"] == LOCKSTEP:
            self.clock_pub = self.create_publisher(Clock, "/clock", CONTROL_QOS)
            self.create_subscription(LockstepHold, TOPIC_LOCKSTEP_HOLD, self._on_hold, LATCHED_QOS)
            self._thread = threading.Thread(target=self._lockstep_loop, name="lockstep", daemon=True)
            self._thread.start()
        else:
            self._tick_times = deque(maxlen=int(p["measurement_delay_steps"]) + 1)  # wall times of the last d + 1 ticks
            self._pending_key = None
            self.create_timer(self.ts, self._realtime_tick)
        self.diagnostics = NodeDiagnostics(
            self, lambda: {"time_mode": p["time_mode"], "tick": self.plant.tick, "missed_deadlines": self.missed_deadlines,
                           "missed_actions": self.missed_actions, "late_frames": self.late_frames.late_ticks, "holding_sessions": len(self._holds),
                           "coil_input": "fresh" if self._inputs_fresh() else "stale: zero current"},
            lambda: ((WARN, f"{self.missed_deadlines} missed deadlines, {self.missed_actions} missed actions")
                     if self.missed_deadlines or self.missed_actions else (OK, "running")),
        )
        self.get_logger().info(f"{p['time_mode']} simulation, seed {p['seed']}, t_s = {self.ts} s, delay {p['measurement_delay_steps']} frames, "
                               f"{p['measurement_backend']} backend")

    # --- inputs -------------------------------------------------------------
    def _sim_time(self) -> float:
        if self.params["time_mode"] == LOCKSTEP:
            return self.params["start_time_s"] + self.plant.tick * self.ts
        return time.time()

    def _on_applied(self, msg: CoilCurrents) -> None:
        currents = np.asarray(msg.currents_a, dtype=float)
        if currents.shape != (6,) or not np.all(np.isfinite(currents)):
            self.get_logger().error(f"non-finite or malformed applied current ignored: {list(msg.currents_a)}")
            return
        with self._lock:
            self._applied, self._applied_time_s = currents, self._sim_time()
            self._answered.add(stamp_key(msg.measurement_stamp))
            self._lock.notify_all()

    def _on_hold(self, msg: LockstepHold) -> None:
        with self._lock:
            if msg.done:
                self._holds.pop(msg.session, None)
            else:
                self._holds[msg.session] = msg_to_time(msg.until)
            self._sessions_seen.add(msg.session)
            self._lock.notify_all()

    def _on_stage(self, msg: PointStamped) -> None:
        offset = point_to_array(msg.point)
        if not np.all(np.isfinite(offset)) or np.any(np.abs(offset) > STAGE_RANGE_M):
            self.get_logger().warning(f"stage command {offset.tolist()} m refused (finite, within +-{STAGE_RANGE_M} m)")
            return
        self.plant.stage_offset_m = offset

    def _inputs_fresh(self) -> bool:
        return self._sim_time() - self._applied_time_s <= self.params["input_timeout_s"] + 1e-12

    def _currents_for_next_step(self) -> np.ndarray:
        with self._lock:
            return self._applied.copy() if self._inputs_fresh() else np.zeros(6)

    # --- the camera's ROI (hexapole_common.roi_follower) -------------------
    def _setup_roi_follower(self) -> None:
        """Follow the tracker's positions; this node is one more reader of them, so the lock-step start waits for one more."""
        self._roi_lock = threading.Condition()
        self._tracked_keys: deque = deque(maxlen=16)  # stamps of the frames the tracker has answered
        self._previous_frame_key = None
        if self.roi_follower is None:
            return
        self.create_subscription(BeadPosition, TOPIC_BEAD_POSITION, self._on_tracked_position, CONTROL_QOS)
        self.params["min_position_subscribers"] += 1
        self.get_logger().info(f"camera ROI {self.roi_follower.sensor.roi_px} px follows the tracked bead on a "
                               f"{self.roi_follower.sensor.sensor_px} px sensor; search ROI {self.roi_follower.search_roi_px} px")

    def _on_tracked_position(self, msg: BeadPosition) -> None:
        fresh = msg.status in (BeadPosition.STATUS_TRACKING, BeadPosition.STATUS_LATERAL_ONLY)
        with self._roi_lock:
            note = self.roi_follower.update(fresh, point_to_array(msg.position))
            self._tracked_keys.append(stamp_key(msg.header.stamp))
            self._roi_lock.notify_all()
        if note and self.roi_follower.searching:
            self.get_logger().warning(note)
        elif note:
            self.get_logger().info(note)

    def _next_roi(self, frame_key):
        """The ROI of this frame; in lock-step after the tracker's answer to the previous frame (so a run is reproducible)."""
        if self.roi_follower is None:
            return self.camera.config.sensor.centred_roi()
        with self._roi_lock:
            previous, self._previous_frame_key = self._previous_frame_key, frame_key
            if self.params["time_mode"] == LOCKSTEP and previous is not None and previous != frame_key:
                self._roi_lock.wait_for(lambda: previous in self._tracked_keys or self._stopping.is_set(), self.params["answer_timeout_s"])
            return self.roi_follower.roi()

    # --- outputs ------------------------------------------------------------
    def _publish_frame(self, frame_stamp, now_stamp) -> None:
        self.diagnostics.tick()
        m = self._frame
        truth, stage = self._truth_msg, self._stage_msg
        truth.header.stamp = now_stamp
        fill_xyz(truth.point, self.plant.position_m[0])
        stage.header.stamp = frame_stamp
        fill_xyz(stage.point, m.stage_offset_m)
        publish_if_read(self.stage_pub, stage)  # before the frame: a reader has the offset when the frame arrives
        if self.camera is not None:
            rendered, self._rendered = self._rendered, None
            if rendered is None or rendered[0] != stamp_key(frame_stamp):
                rendered = self._render(m, frame_stamp)
            _, info, image = rendered
            publish_if_read(self.truth_pub, truth)
            self.info_pub.publish(info)
            self.image_pub.publish(image)
            return
        msg = BeadPosition()
        msg.header.stamp, msg.header.frame_id = frame_stamp, self.params["frame_id"]
        fill_xyz(msg.position, m.position_m[0])
        fill_xyz(msg.position_std_m, self.params["measurement_noise_m"])
        msg.status = BeadPosition.STATUS_LOST if self.plant.tick in self._lost_ticks else BeadPosition.STATUS_TRACKING
        msg.frame_index = max(m.frame_index, 0)
        publish_if_read(self.truth_pub, truth)
        self.position_pub.publish(msg)

    def _render(self, m, frame_stamp) -> tuple:
        """(frame key, CameraInfo, Image) of frame m (a Measurement) in its ROI, noise drawn from the camera's stream."""
        key = stamp_key(frame_stamp)
        roi = self._next_roi(key)
        frame = self.camera.frame(m.substep_means_m[:, 0], m.exposure_centre_s, roi)
        # the one CameraInfo and Image, refilled: the previous frame's are published (at its tick, before this is rendered)
        return key, self._camera_info.message(frame_stamp, roi), self._image.message(frame, frame_stamp)

    def _render_next(self) -> None:
        """Lock-step: render the frame of the next tick now, while the tracker, controller and output work on this one.

        Its exposure is complete a tick ahead (BeadPlant.upcoming_exposure, d >= 2) and its ROI is placed by the
        tracker's answer to this frame (_next_roi waits for it, as it would at the next tick): the same inputs, the
        same order of the camera's noise draws, so the same image as rendered at its own tick, only sooner. Holds,
        setpoints and parameters acting at the next tick cannot change it (the stage offset is the one added when
        the frame was exposed)."""
        upcoming = self.plant.upcoming_exposure()
        stamp = time_to_msg(self.params["start_time_s"] + upcoming.frame_index * self.ts)
        self._rendered = self._render(upcoming, stamp)

    def _done(self) -> bool:
        return self.params["max_ticks"] > 0 and self.plant.tick >= self.params["max_ticks"]

    # --- lock-step ----------------------------------------------------------
    def _wait_for_graph(self) -> bool:
        deadline = time.monotonic() + self.params["graph_wait_s"]
        while not self._stopping.is_set() and time.monotonic() < deadline:
            wanted = self.params["min_position_subscribers"]
            if self.camera is None:
                measurement = (self.position_pub.get_subscription_count() >= wanted  # the controller takes frames once its
                               and reaches_readers(self, self.position_pub, TOPIC_BEAD_POSITION, (CONTROLLER_NODE_NAME,)))  # links are matched
            else:  # the tracker publishes the positions: wait for it and for the images' readers
                measurement = (self.count_publishers(TOPIC_BEAD_POSITION) >= 1
                               and self.image_pub.get_subscription_count() >= self.params["min_image_subscribers"])
            if (self.count_subscribers(TOPIC_BEAD_POSITION) >= wanted and self.count_publishers(TOPIC_COMMAND) >= 1
                    and self.count_subscribers(TOPIC_COMMAND) >= 1 and self.count_publishers(TOPIC_APPLIED) >= 1
                    and self._applied_readers() >= self.params["min_applied_subscribers"]
                    and measurement and self.clock_pub.get_subscription_count() >= 1
                    and len(self._sessions_seen) >= self.params["lockstep_sessions"]):
                time.sleep(0.5)  # the others see each other (and /clock) as we see them, give or take discovery
                return True
            time.sleep(0.05)
        return False

    def _applied_readers(self) -> int:
        """Subscribers of the applied currents besides the controller (which reads them for its law's history)."""
        return sum(info.node_name != CONTROLLER_NODE_NAME for info in self.get_subscriptions_info_by_topic(TOPIC_APPLIED))

    def _lockstep_loop(self) -> None:
        if not self._wait_for_graph():
            if not self._stopping.is_set():
                self.get_logger().error("controller and output node did not appear; lock-step not started")
            return
        start = self.params["start_time_s"]
        clock = Clock()  # refilled every tick
        while not self._stopping.is_set() and rclpy.ok() and not self._done():
            now = start + self.plant.tick * self.ts
            clock.clock = time_to_msg(now)
            self.clock_pub.publish(clock)
            if self.plant.tick == 0:  # every node's clock shows tick 0 before frame 0 (rclpy reads /clock best-effort)
                time.sleep(0.1)
            self._frame, _ = self.late_frames.deliver(self.plant.measurement) if self.late_frames.active else (self.plant.measurement, 0)
            frame_stamp = time_to_msg(start + self._frame.frame_index * self.ts)
            key = stamp_key(frame_stamp)
            self._wait_for_holds(now)
            try:
                self._publish_frame(frame_stamp, time_to_msg(now))
                if self._render_ahead and not (self.params["max_ticks"] > 0 and self.plant.tick + 1 >= self.params["max_ticks"]):
                    self._render_next()
            except Exception:  # shut down while publishing or rendering: stop quietly
                if self._stopping.is_set() or not rclpy.ok():
                    return
                raise
            with self._lock:
                answered = self._lock.wait_for(lambda: key in self._answered or self._stopping.is_set(), self.params["answer_timeout_s"])
                self._answered.clear()  # this frame's answer, and any late answers to earlier frames (no later frame is out yet)
            if not answered and not self._stopping.is_set():
                self.missed_deadlines += 1
                self.get_logger().warning(f"missed deadline at t = {now:.3f} s ({self.missed_deadlines} so far)", throttle_duration_sec=1.0)
            self.plant.step(self._currents_for_next_step())
        if self._done():
            self.clock_pub.publish(Clock(clock=time_to_msg(start + self.plant.tick * self.ts)))
            self.get_logger().info(f"max_ticks reached: {self.plant.tick} ticks, {self.missed_deadlines} missed deadlines")

    def _wait_for_holds(self, now: float) -> None:
        """Wait while a session holds the loop at or before `now` (s), at most hold_timeout_s of wall time per hold."""
        def blocking() -> list[str]:
            return [s for s, until in self._holds.items() if until <= now + TICK_TOLERANCE_S]
        deadline = time.monotonic() + self.params["hold_timeout_s"]
        with self._lock:
            while blocking() and not self._stopping.is_set():
                left = deadline - time.monotonic()
                if left <= 0:
                    for session in blocking():
                        del self._holds[session]
                        self.missed_actions += 1
                        self.get_logger().error(f"session {session!r} held t = {now:.3f} s for {self.params['hold_timeout_s']} s "
                                                f"without moving on: hold dropped, {self.missed_actions} missed actions so far")
                    break
                self._lock.wait(left)

    # --- real time ----------------------------------------------------------
    def _realtime_tick(self) -> None:
        if self._done():
            return
        now = time.time()
        if self._pending_key is not None:  # not the first tick: a frame is out, advance the plant
            with self._lock:
                missed = self._pending_key not in self._answered
                self._answered.clear()
            if missed:
                self.missed_deadlines += 1
                self.get_logger().warning(f"missed deadline ({self.missed_deadlines} so far)", throttle_duration_sec=1.0)
            self.plant.step(self._currents_for_next_step())
            self._frame = self.plant.measurement
        # frame k - d was exposed around tick k - d: its wall time, or extrapolated before d ticks have passed
        self._tick_times.append(now)
        full = len(self._tick_times) == self._tick_times.maxlen
        frame_stamp = time_to_msg(self._tick_times[0] if full else now - self.params["measurement_delay_steps"] * self.ts)
        self._pending_key = stamp_key(frame_stamp)
        self._publish_frame(frame_stamp, time_to_msg(now))
        if self._render_ahead and full:  # the next tick's frame now, stamped with its exposure tick (its wall time is known)
            self._rendered = self._render(self.plant.upcoming_exposure(), time_to_msg(self._tick_times[1]))

    def stop(self) -> None:
        self._stopping.set()
        with self._lock:
            self._lock.notify_all()
        thread = getattr(self, "_thread", None)
        if thread is not None:
            thread.join(timeout=2.0)


def main(args=None) -> None:
    run_node(SimulatorNode, args)


if __name__ == "__main__":
    main()
