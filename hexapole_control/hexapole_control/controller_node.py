"""Controller node: feedback linearisation plus P or minimum-variance control (or 'lateral': 2-D, z pulled down).

Subscribes /hexapole/bead/position, /hexapole/setpoint (PointStamped, metres) and
/hexapole/coil_currents/applied (what the coil output applied, with the stamp it takes
effect: the delay-aware law's history with law_history 'applied');
publishes /hexapole/coil_currents/command, /hexapole/controller/status and, on every
setpoint offered, /hexapole/controller/active_setpoint (the setpoint in force, with the
offered message's stamp: accepted if it equals the offer, refused otherwise).
All control logic is in servo.py; this node converts messages and parameters.
"""

from __future__ import annotations

import time
from dataclasses import asdict

import numpy as np
from geometry_msgs.msg import PointStamped
from hexapole_msgs.msg import BeadPosition, CoilCurrents, ControllerStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node

from . import controller_parameters as cp
from .answer_stamp import AnswerStamp
from .measured_delay import NO_FRAME, DelayMeasurement
from hexapole_common.ros_conventions import (
    COIL_OUTPUT_NODE_NAME, CONTROL_QOS, CONTROLLER_NODE_NAME, LATCHED_QOS, TOPIC_ACTIVE_SETPOINT, TOPIC_APPLIED, TOPIC_BEAD_POSITION, TOPIC_COMMAND, TOPIC_CONTROLLER_STATUS,
    TOPIC_SETPOINT, declare_parameters, loop_reader_qos, fill_xyz, msg_to_ns, msg_to_time, ns_to_msg, point_to_array,
)
from .reference_shaper import ReferenceShaper
from hexapole_common.ros_diagnostics import NodeDiagnostics
from .setpoint_gate import SetpointGate
from .stability import PROPORTIONAL
from hexapole_common.node_runner import run_node
from hexapole_common.reader_links import SubscribeWhenReached

class ControllerNode(Node):
    def __init__(self) -> None:
        super().__init__(CONTROLLER_NODE_NAME)
        self.params = declare_parameters(self, cp.DEFAULTS, cp.DESCRIPTIONS, cp.RANGES, cp.READ_ONLY)
        self.inverse_model = self._make_inverse_model(self.params)
        self.servo = cp.make_servo(self.params, self.inverse_model)
        self.gate = SetpointGate(tuple(self.params["workspace_half_width_m"]), self.params["frame_id"],
                                 field_of_view_half_width_m=tuple(self.params["field_of_view_half_width_m"]), z_range_m=tuple(self.params["z_range_m"]))
        if self.gate.offer(self.params["initial_setpoint_m"], self.params["frame_id"]) is not None:
            raise ValueError(f"initial_setpoint_m {self.params['initial_setpoint_m']} is outside the workspace")
        self.shaper = ReferenceShaper(self.params["setpoint_max_speed_m_per_s"], self.params["sample_time_s"], self.gate.setpoint_m)
        self.rejected_measurements = 0
        nominal_lag_ns = round(int(self.params["delay_steps"]) * self.params["sample_time_s"] * 1e9)
        self._answer_stamp = AnswerStamp(nominal_lag_ns) if self.get_parameter("use_sim_time").value else None  # lock-step: the tick's time
        self.delays = DelayMeasurement(self.params["sample_time_s"], int(self.params["max_delay_steps"]), lockstep=self._answer_stamp is not None)
        self.stale_measurements = 0
        self.inverse_fallbacks = 0
        self.applied_reports = {"as commanded": 0, "held": 0, "other": 0, "refused": 0}  # the output's reports, by what they were
        self.add_on_set_parameters_callback(self._on_set_parameters)
        # one message each, refilled every tick and published at once (publish serialises it; a fresh ControllerStatus
        # costs about 40-90 us of Python, a fresh CoilCurrents 20-40 us)
        self._command_msg, self._status_msg = CoilCurrents(), ControllerStatus()
        self.command_pub = self.create_publisher(CoilCurrents, TOPIC_COMMAND, CONTROL_QOS)
        self.status_pub = self.create_publisher(ControllerStatus, TOPIC_CONTROLLER_STATUS, CONTROL_QOS)
        self.active_setpoint_pub = self.create_publisher(PointStamped, TOPIC_ACTIVE_SETPOINT, LATCHED_QOS)
        if self._answer_stamp is not None:  # lock-step: take frames once the commands reach the coil output (reader_links)
            self._frames_link = SubscribeWhenReached(self, self.command_pub, TOPIC_COMMAND, (COIL_OUTPUT_NODE_NAME,), self._subscribe_frames)
        else:
            self._subscribe_frames()
        self.create_subscription(PointStamped, TOPIC_SETPOINT, self._on_setpoint, CONTROL_QOS)
        self.create_subscription(CoilCurrents, TOPIC_APPLIED, self._on_applied, CONTROL_QOS)  # every report: each is a tick's history
        self.diagnostics = NodeDiagnostics(self, lambda: {
            "mode": self.servo.mode, "rejected_setpoints": self.gate.rejected, "rejected_measurements": self.rejected_measurements,
            "stale_measurements": self.stale_measurements, "inverse_model": self.params["inverse_model"],
            "inverse_fallbacks": self.inverse_fallbacks, "delay_model": self.params["delay_model"], **asdict(self.delays.counters),
            "law_history": self.params["law_history"], **{f"applied_{kind.replace(' ', '_')}": n for kind, n in self.applied_reports.items()},
            "setpoint_m": self.gate.setpoint_m.tolist(),
        })
        self.get_logger().info(f"mode {self.servo.mode}, P stability bound {cp.stability_bound(PROPORTIONAL, self.params) * 1e6:.3f} uN/m")

    def _subscribe_frames(self) -> None:
        self.create_subscription(BeadPosition, TOPIC_BEAD_POSITION, self._on_position, loop_reader_qos(self._answer_stamp is not None))

    @staticmethod
    def _make_inverse_model(params: dict):
        """The inverse model, called once so that the exact inverse's compiled kernel is loaded from numba's cache
        (or compiled, the first time in a checkout) now and not in the first tick's time."""
        model = cp.make_inverse_model(params)
        model.allocate(np.zeros(3), np.zeros(3))
        return model

    def _on_set_parameters(self, changes) -> SetParametersResult:
        proposed = dict(self.params)
        for change in changes:
            if change.name not in cp.LIVE_PARAMETERS:
                return SetParametersResult(successful=False, reason=f"{change.name} cannot be changed while running")
            proposed[change.name] = change.value
        problem = cp.check(proposed)
        if problem:
            self.get_logger().warning(f"parameter change refused: {problem}")
            return SetParametersResult(successful=False, reason=problem)
        self.params = proposed
        self.inverse_model = self._make_inverse_model(proposed)
        servo = cp.make_servo(proposed, self.inverse_model)
        servo.carry_history_from(self.servo)  # a gain change keeps the minimum-variance law's forces in flight
        self.servo = servo
        self.shaper.set_speed(proposed["setpoint_max_speed_m_per_s"])
        self.get_logger().info(f"now mode {proposed['mode']}, gains P {proposed['proportional_gain_n_per_m']:.4g}, MV {proposed['minimum_variance_gain_n_per_m']:.4g} N/m")
        return SetParametersResult(successful=True)

    def _on_setpoint(self, msg: PointStamped) -> None:
        reason = self.gate.offer(point_to_array(msg.point), msg.header.frame_id)
        if reason:
            self.get_logger().warning(f"setpoint refused ({self.gate.rejected} so far): {reason}")
        active = PointStamped()  # the acknowledgement: the offered stamp with the setpoint now in force (the old one if refused)
        active.header.stamp, active.header.frame_id = msg.header.stamp, self.params["frame_id"]
        fill_xyz(active.point, self.gate.setpoint_m)
        self.active_setpoint_pub.publish(active)

    def _on_applied(self, msg: CoilCurrents) -> None:
        """A current the coil output applied, from its stamp on: into the law's history when it reads them (servo.report_applied)."""
        if not self.servo.reads_applied:
            return
        currents = np.asarray(msg.currents_a, dtype=float)
        tick = self.delays.tick_of(msg_to_ns(msg.header.stamp))
        if currents.shape != (6,) or not np.all(np.isfinite(currents)) or isinstance(tick, str):
            if tick != NO_FRAME:  # before the first frame there is no history to correct: not a refusal
                self.applied_reports["refused"] += 1
                self.get_logger().warning(f"applied-current report refused ({tick if isinstance(tick, str) else 'malformed currents'}); "
                                          f"{self.applied_reports['refused']} so far", throttle_duration_sec=1.0)
            return
        answered_ns = msg_to_ns(msg.measurement_stamp)
        kind = self.servo.report_applied(tick, currents, self.delays.frame_of(answered_ns) if answered_ns else None)
        self.applied_reports[kind] += 1

    def _on_position(self, msg: BeadPosition) -> None:
        started = time.perf_counter()
        measured = point_to_array(msg.position)
        # LATERAL_ONLY (no z measured) only for the 'lateral' mode, which feeds back no z; any other mode takes it as LOST
        usable = msg.status == BeadPosition.STATUS_TRACKING or (msg.status == BeadPosition.STATUS_LATERAL_ONLY and not self.servo.needs_z)
        if not usable or not np.all(np.isfinite(measured)) or msg.header.frame_id not in (self.params["frame_id"], ""):
            self.rejected_measurements += 1
            self.get_logger().warning(f"measurement refused (status {msg.status}, frame {msg.header.frame_id!r}); {self.rejected_measurements} so far", throttle_duration_sec=1.0)
            return
        now_ns = self.get_clock().now().nanoseconds
        if self._answer_stamp is not None:
            now_ns = self._answer_stamp(now_ns, msg_to_ns(msg.header.stamp))
        age_s = (now_ns - msg_to_ns(msg.header.stamp)) * 1e-9
        if 0 < self.params["max_measurement_age_s"] < age_s:  # a backlog (the node fell behind): answer only fresh frames
            self.stale_measurements += 1
            self.get_logger().warning(f"stale measurement dropped ({age_s:.3f} s old); {self.stale_measurements} so far", throttle_duration_sec=1.0)
            return
        timing = self.delays.measure(now_ns, msg_to_ns(msg.header.stamp))
        if isinstance(timing, str):  # from the future, too old, out of order: counted, no command (the output holds, then its watchdog)
            self.rejected_measurements += 1
            self.get_logger().warning(f"measurement refused ({timing}; delay counters {self.delays.counters})", throttle_duration_sec=1.0)
            return
        if timing.jumped:
            self.servo.reset()
            self.get_logger().warning(f"clock jump ({self.delays.counters.clock_jumps} so far): the law's history is forgotten")
        reference = self.shaper.step(self.gate.setpoint_m)
        command = self.servo.update(measured, reference, timing.tick, timing.delay_steps)
        self.diagnostics.tick()
        now = ns_to_msg(now_ns)
        out = self._command_msg
        out.header.stamp, out.header.frame_id = now, msg.header.frame_id
        out.measurement_stamp = msg.header.stamp
        out.currents_a = command.allocation.currents_a.tolist()
        self.command_pub.publish(out)
        status = self._status_msg  # every field is set below
        status.header.stamp, status.header.frame_id = now, msg.header.frame_id
        status.mode = self.servo.mode
        status.gain_n_per_m = float(np.ravel(self.servo.controller.gain_n_per_m)[0]) if self.servo.controller is not None else 0.0  # same on every axis
        fill_xyz(status.setpoint_m, reference)
        fill_xyz(status.error_m, command.error_m)
        fill_xyz(status.desired_force_n, command.desired_force_n)
        fill_xyz(status.applied_force_n, command.allocation.applied_force_n)
        status.force_scale = float(command.allocation.scale)
        status.saturated = bool(command.allocation.saturated)
        status.compute_time_s = time.perf_counter() - started
        status.measurement_age_s = msg_to_time(now) - msg_to_time(msg.header.stamp)
        status.rejected_setpoints = self.gate.rejected
        status.rejected_measurements = self.rejected_measurements
        status.stale_measurements = self.stale_measurements
        status.inverse_fallback = int(command.allocation.fallback)
        if status.inverse_fallback:
            self.inverse_fallbacks += 1
            self.get_logger().warning(f"inverse model fell back (code {status.inverse_fallback}, ControllerStatus.msg); {self.inverse_fallbacks} so far", throttle_duration_sec=1.0)
        status.inverse_fallbacks = self.inverse_fallbacks
        fill_xyz(status.disturbance_force_n, np.broadcast_to(command.disturbance_force_n, (3,)))
        self.status_pub.publish(status)


def main(args=None) -> None:
    run_node(ControllerNode, args)


if __name__ == "__main__":
    main()
