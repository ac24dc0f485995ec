"""Controller node: feedback linearisation plus P or minimum-variance control (or 'lateral': 2-D, z pulled down).

Subscribes /hexapole/bead/position and /hexapole/setpoint (PointStamped, metres);
publishes /hexapole/coil_currents/command and /hexapole/controller/status.
All control logic is in servo.py; this node converts messages and parameters.
"""

from __future__ import annotations

import time

import numpy as np
import rclpy
from geometry_msgs.msg import PointStamped
from hexapole_msgs.msg import BeadPosition, CoilCurrents, ControllerStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node

from . import controller_parameters as cp
from .ros_conventions import (
    CONTROL_QOS, TOPIC_BEAD_POSITION, TOPIC_COMMAND, TOPIC_CONTROLLER_STATUS, TOPIC_SETPOINT,
    declare_parameters, fill_xyz, msg_to_time, point_to_array,
)
from .reference_shaper import ReferenceShaper
from .ros_diagnostics import NodeDiagnostics
from .setpoint_gate import SetpointGate
from .stability import PROPORTIONAL

class ControllerNode(Node):
    def __init__(self) -> None:
        super().__init__("hexapole_controller")
        self.params = declare_parameters(self, cp.DEFAULTS, cp.DESCRIPTIONS, cp.RANGES, cp.READ_ONLY)
        self.inverse_model = cp.make_inverse_model(self.params)
        self.servo = cp.make_servo(self.params, self.inverse_model)
        self.gate = SetpointGate(tuple(self.params["workspace_half_width_m"]), self.params["frame_id"])
        if self.gate.offer(self.params["initial_setpoint_m"], self.params["frame_id"]) is not None:
            raise ValueError(f"initial_setpoint_m {self.params['initial_setpoint_m']} is outside the workspace")
        self.shaper = ReferenceShaper(self.params["setpoint_max_speed_m_per_s"], self.params["sample_time_s"], self.gate.setpoint_m)
        self.rejected_measurements = 0
        self.stale_measurements = 0
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.command_pub = self.create_publisher(CoilCurrents, TOPIC_COMMAND, CONTROL_QOS)
        self.status_pub = self.create_publisher(ControllerStatus, TOPIC_CONTROLLER_STATUS, CONTROL_QOS)
        self.create_subscription(BeadPosition, TOPIC_BEAD_POSITION, self._on_position, CONTROL_QOS)
        self.create_subscription(PointStamped, TOPIC_SETPOINT, self._on_setpoint, CONTROL_QOS)
        self.diagnostics = NodeDiagnostics(self, lambda: {
            "mode": self.servo.mode, "rejected_setpoints": self.gate.rejected, "rejected_measurements": self.rejected_measurements,
            "stale_measurements": self.stale_measurements,
            "setpoint_m": self.gate.setpoint_m.tolist(),
        })
        self.get_logger().info(f"mode {self.servo.mode}, P stability bound {cp.stability_bound(PROPORTIONAL, self.params) * 1e6:.3f} uN/m")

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
        self.servo = cp.make_servo(proposed, self.inverse_model)
        self.shaper.set_speed(proposed["setpoint_max_speed_m_per_s"])
        self.get_logger().info(f"now mode {proposed['mode']}, gains P {proposed['proportional_gain_n_per_m']:.4g}, MV {proposed['minimum_variance_gain_n_per_m']:.4g} N/m")
        return SetParametersResult(successful=True)

    def _on_setpoint(self, msg: PointStamped) -> None:
        reason = self.gate.offer(point_to_array(msg.point), msg.header.frame_id)
        if reason:
            self.get_logger().warning(f"setpoint refused ({self.gate.rejected} so far): {reason}")

    def _on_position(self, msg: BeadPosition) -> None:
        started = time.perf_counter()
        measured = point_to_array(msg.position)
        # LATERAL_ONLY (no z measured) only for the 'lateral' mode, which feeds back no z; any other mode takes it as LOST
        usable = msg.status == BeadPosition.STATUS_TRACKING or (msg.status == BeadPosition.STATUS_LATERAL_ONLY and not self.servo.needs_z)
        if not usable or not np.all(np.isfinite(measured)) or msg.header.frame_id not in (self.params["frame_id"], ""):
            self.rejected_measurements += 1
            self.get_logger().warning(f"measurement refused (status {msg.status}, frame {msg.header.frame_id!r}); {self.rejected_measurements} so far", throttle_duration_sec=1.0)
            return
        clock_now = self.get_clock().now()
        age_s = clock_now.nanoseconds * 1e-9 - msg_to_time(msg.header.stamp)
        if 0 < self.params["max_measurement_age_s"] < age_s:  # a backlog (the node fell behind): answer only fresh frames
            self.stale_measurements += 1
            self.get_logger().warning(f"stale measurement dropped ({age_s:.3f} s old); {self.stale_measurements} so far", throttle_duration_sec=1.0)
            return
        reference = self.shaper.step(self.gate.setpoint_m)
        command = self.servo.update(measured, reference)
        self.diagnostics.tick()
        now = clock_now.to_msg()
        out = CoilCurrents()
        out.header.stamp, out.header.frame_id = now, msg.header.frame_id
        out.measurement_stamp = msg.header.stamp
        out.currents_a = command.allocation.currents_a.tolist()
        self.command_pub.publish(out)
        status = ControllerStatus()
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
        self.status_pub.publish(status)


def main(args=None) -> None:
    from .node_runner import run_node
    run_node(ControllerNode, args)


if __name__ == "__main__":
    main()
