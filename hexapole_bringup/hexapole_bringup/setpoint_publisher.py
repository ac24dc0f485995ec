"""Send setpoints to /hexapole/setpoint without ros2cli (the API under scripts/send-setpoint)."""

from __future__ import annotations

import threading
import time

import numpy as np
import rclpy
from geometry_msgs.msg import PointStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from hexapole_control.actuator_geometry import MEASUREMENT_FRAME_ID
from hexapole_common.ros_conventions import (
    CONTROL_QOS, LATCHED_QOS, TOPIC_ACTIVE_SETPOINT, TOPIC_SETPOINT, fill_xyz, point_to_array, stamp_key, time_to_msg,
)
import argparse


class SetpointRefused(RuntimeError):
    """The controller kept another setpoint than the one sent (outside the workspace, wrong frame, ...)."""


class SetpointPublisher:
    """A publisher of PointStamped setpoints (metres) on an existing node, and of the controller's acknowledgements.

    The controller answers every setpoint on /hexapole/controller/active_setpoint with the
    setpoint in force, stamped with the offered message's stamp; `wait_for_ack` waits for it
    (the node must be spun elsewhere).
    """

    def __init__(self, node: Node, frame_id: str = MEASUREMENT_FRAME_ID) -> None:
        self.node, self.frame_id = node, frame_id
        self.publisher = node.create_publisher(PointStamped, TOPIC_SETPOINT, CONTROL_QOS)
        self._acks: dict[tuple[int, int], np.ndarray] = {}
        self._acked = threading.Condition()
        node.create_subscription(PointStamped, TOPIC_ACTIVE_SETPOINT, self._on_active, LATCHED_QOS)

    def _on_active(self, msg: PointStamped) -> None:
        with self._acked:
            self._acks[stamp_key(msg.header.stamp)] = point_to_array(msg.point)
            self._acked.notify_all()

    def wait_for_controller(self, timeout_s: float = 10.0, subscribers: int = 1) -> bool:
        """Wait for discovery of the controller's subscription (and any others: a recorder), never a fixed sleep."""
        deadline = time.monotonic() + timeout_s
        while self.publisher.get_subscription_count() < subscribers:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        return True

    def send(self, point_m, stamp_s: float | None = None):
        """Publish one setpoint (m), stamped stamp_s (s; default: the node's clock now); returns the stamp message."""
        msg = PointStamped()
        msg.header.stamp = self.node.get_clock().now().to_msg() if stamp_s is None else time_to_msg(stamp_s)
        msg.header.frame_id = self.frame_id
        fill_xyz(msg.point, point_m)
        self.publisher.publish(msg)
        return msg.header.stamp

    def wait_for_ack(self, stamp, point_m, timeout_s: float) -> None:
        """Wait until the controller acknowledged the setpoint sent with `stamp`; SetpointRefused if it kept another one."""
        key = stamp_key(stamp)
        with self._acked:
            if not self._acked.wait_for(lambda: key in self._acks, timeout_s):
                raise TimeoutError(f"the controller did not acknowledge the setpoint {list(point_m)} m within {timeout_s} s")
            active = self._acks.pop(key)
        if not np.array_equal(active, np.asarray(point_m, dtype=float)):
            raise SetpointRefused(f"the controller refused the setpoint {list(point_m)} m and keeps {active.tolist()} m (see its log)")


def send_once(point_m, frame_id: str = MEASUREMENT_FRAME_ID, timeout_s: float = 10.0) -> None:
    """Start a short-lived node, publish one setpoint once the controller is matched, wait for the controller's
    acknowledgement (SetpointRefused if it kept another setpoint, TimeoutError if none came), and exit."""
    rclpy.init()
    node = Node("hexapole_setpoint_sender")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        sender = SetpointPublisher(node, frame_id)
        if not sender.wait_for_controller(timeout_s):
            raise TimeoutError(f"no subscriber on {TOPIC_SETPOINT} after {timeout_s} s: is the controller running (same ROS_DOMAIN_ID)?")
        sender.wait_for_ack(sender.send(point_m), point_m, timeout_s)
    finally:
        executor.shutdown()
        spinner.join(timeout=5.0)
        node.destroy_node()
        rclpy.try_shutdown()


def main(argv=None) -> int:
    """`scripts/send-setpoint X Y Z`: one setpoint, metres by default."""

    parser = argparse.ArgumentParser(description="Send one setpoint to /hexapole/setpoint (what `ros2 topic pub` would do).")
    parser.add_argument("x", type=float)
    parser.add_argument("y", type=float)
    parser.add_argument("z", type=float)
    parser.add_argument("--unit", choices=("m", "um", "nm"), default="m", help="unit of x, y, z (default m)")
    parser.add_argument("--frame-id", default=MEASUREMENT_FRAME_ID)
    parser.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the controller")
    args = parser.parse_args(argv)
    scale = {"m": 1.0, "um": 1e-6, "nm": 1e-9}[args.unit]
    point = [args.x * scale, args.y * scale, args.z * scale]
    try:
        send_once(point, args.frame_id, args.timeout)
    except (TimeoutError, SetpointRefused) as error:
        print(f"send-setpoint: {error}")
        return 1
    print(f"setpoint {point} m in {args.frame_id} acknowledged by the controller")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
