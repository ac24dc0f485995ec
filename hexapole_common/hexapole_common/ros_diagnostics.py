"""Heartbeat and counters of a node on /diagnostics (diagnostic_msgs/DiagnosticArray), once a second.

The timer runs on the steady clock, so diagnostics keep coming in lock-step
(where the ROS clock only moves with /clock) and show a stalled loop as a
rate of zero.
"""

from __future__ import annotations

import time
from typing import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

TOPIC_DIAGNOSTICS = "/diagnostics"
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


class NodeDiagnostics:
    """Counts loop iterations (call `tick()`) and publishes rate plus `values()` every period_s."""

    def __init__(self, node: Node, values: Callable[[], dict], level: Callable[[], tuple[int, str]] | None = None, period_s: float = 1.0) -> None:
        self.node, self.values, self.level = node, values, level or (lambda: (OK, "running"))
        self.ticks = 0
        self._last_ticks, self._last_time = 0, time.monotonic()
        self.publisher = node.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS, 10)
        node.create_timer(period_s, self._publish, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def tick(self) -> None:
        self.ticks += 1

    def _publish(self) -> None:
        now = time.monotonic()
        rate = (self.ticks - self._last_ticks) / max(now - self._last_time, 1e-9)
        self._last_ticks, self._last_time = self.ticks, now
        level, message = self.level()
        status = DiagnosticStatus(level=level, name=self.node.get_name(), message=message, hardware_id="hexapole")
        fields = {"loop_rate_hz": f"{rate:.1f}", "loop_iterations": str(self.ticks), **{k: str(v) for k, v in self.values().items()}}
        status.values = [KeyValue(key=k, value=v) for k, v in fields.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.node.get_clock().now().to_msg()
        self.publisher.publish(array)
