"""Coil-current output node: the last gate before the amplifiers.

Subscribes /hexapole/coil_currents/command and /hexapole/bead/position (for
tracking status); publishes /hexapole/coil_currents/applied, which in the
simulator backend is what the simulated amplifiers drive. The safety rules
(limit clamp, NaN/infinity rejection, watchdog, safe state on LOST) are in
output_safety.py.
"""

from __future__ import annotations

import rclpy
from hexapole_msgs.msg import BeadPosition, CoilCurrents
from rclpy.node import Node

from .output_safety import CoilOutputSafety, OutputDecision
from .ros_conventions import CONTROL_QOS, TOPIC_APPLIED, TOPIC_BEAD_POSITION, TOPIC_COMMAND, declare_parameters, msg_to_time

BACKENDS = ("sim",)
DEFAULTS = {
    "backend": "sim",
    "current_limit_a": 1.2,
    "command_timeout_s": 0.05,
    "watchdog_period_s": 0.005,
    "safe_currents_a": (0.0,) * 6,
}
DESCRIPTIONS = {
    "backend": "where currents go: 'sim' (publish for the simulated amplifiers)",
    "current_limit_a": "no coil current beyond +-this, A",
    "command_timeout_s": "safe state when the newest command is older than this, s (ROS clock)",
    "watchdog_period_s": "how often the watchdog looks, s (ROS clock)",
    "safe_currents_a": "currents of the safe state, A (zero by default)",
}


class CoilOutputNode(Node):
    def __init__(self) -> None:
        super().__init__("hexapole_coil_output")
        p = declare_parameters(self, DEFAULTS, DESCRIPTIONS)
        if p["backend"] not in BACKENDS:
            raise ValueError(f"backend {p['backend']!r} is not available; known: {BACKENDS}")
        self.safety = CoilOutputSafety(p["current_limit_a"], p["command_timeout_s"], tuple(p["safe_currents_a"]))
        self.applied_pub = self.create_publisher(CoilCurrents, TOPIC_APPLIED, CONTROL_QOS)
        self.create_subscription(CoilCurrents, TOPIC_COMMAND, self._on_command, CONTROL_QOS)
        self.create_subscription(BeadPosition, TOPIC_BEAD_POSITION, self._on_position, CONTROL_QOS)
        self.create_timer(p["watchdog_period_s"], self._on_watchdog)
        self._publish(self.safety.output, None)

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _publish(self, decision: OutputDecision, answered: CoilCurrents | None) -> None:
        msg = CoilCurrents()
        msg.header.stamp = self.get_clock().now().to_msg()
        if answered is not None:
            msg.header.frame_id, msg.measurement_stamp = answered.header.frame_id, answered.measurement_stamp
        msg.currents_a = decision.currents_a.tolist()
        msg.clamped, msg.safe_state, msg.reason = decision.clamped, decision.safe_state, decision.reason
        self.applied_pub.publish(msg)

    def _on_command(self, msg: CoilCurrents) -> None:
        was_safe = self.safety.output.safe_state
        decision, rejected = self.safety.on_command(list(msg.currents_a), self._now())
        if rejected:
            self.get_logger().warning(f"command refused: {rejected} (counters {self.safety.counters})", throttle_duration_sec=1.0)
        elif decision.clamped:
            self.get_logger().warning(f"command {decision.reason}", throttle_duration_sec=1.0)
        if was_safe and not decision.safe_state:
            self.get_logger().info("commands arriving: leaving the safe state")
        self._publish(decision, msg)

    def _on_watchdog(self) -> None:
        was_safe = self.safety.output.safe_state
        decision = self.safety.on_tick(self._now())
        if decision.safe_state and not was_safe:
            self.get_logger().warning(f"SAFE STATE: {decision.reason}")
            self._publish(decision, None)

    def _on_position(self, msg: BeadPosition) -> None:
        if msg.status != BeadPosition.STATUS_TRACKING and not self.safety.output.safe_state:
            decision = self.safety.on_tracking_lost(f"bead position status {msg.status} at t = {msg_to_time(msg.header.stamp):.3f} s")
            self.get_logger().warning(f"SAFE STATE: {decision.reason}")
            self._publish(decision, None)


def main(args=None) -> None:
    from .node_runner import run_node
    run_node(CoilOutputNode, args)


if __name__ == "__main__":
    main()
