"""How hexapole speaks ROS: topic names, QoS, parameter declaration, conversions.

The only module of hexapole_control besides the nodes that imports rclpy.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy, DurabilityPolicy, qos_profile_sensor_data

TOPIC_BEAD_POSITION = "/hexapole/bead/position"
TOPIC_SETPOINT = "/hexapole/setpoint"
TOPIC_COMMAND = "/hexapole/coil_currents/command"
TOPIC_APPLIED = "/hexapole/coil_currents/applied"
TOPIC_CONTROLLER_STATUS = "/hexapole/controller/status"
TOPIC_STAGE_COMMAND = "/hexapole/stage/command"
TOPIC_STAGE_STATE = "/hexapole/stage/state"
"""The stage offset applied to a frame (PointStamped, metres), stamped with that frame's stamp."""
TOPIC_TRUE_POSITION = "/hexapole/sim/true_position"
TOPIC_IMAGE = "/hexapole/camera/image_raw"
TOPIC_CAMERA_INFO = "/hexapole/camera/camera_info"
TOPIC_ACTIVE_SETPOINT = "/hexapole/controller/active_setpoint"
"""The setpoint in force (PointStamped, metres), published by the controller on every setpoint it is offered,
stamped with the offered message's stamp: the acknowledgement a lock-step session waits for."""
TOPIC_LOCKSTEP_HOLD = "/hexapole/lockstep/hold"
"""hexapole_msgs/LockstepHold: a lock-step session's next action time, which the simulator does not pass unacknowledged."""
TOPIC_CLOCK = "/clock"
CONTROLLER_NODE_NAME = "hexapole_controller"
"""The controller node's name: the coil output node checks the command's publisher by it, the simulator leaves it out of the
applied currents' readers it waits for (the controller reads them for its law's history), the launcher addresses it."""
COIL_OUTPUT_NODE_NAME = "hexapole_coil_output"
"""The coil output node's name: in lock-step the controller waits for its command reader before it takes frames."""
SIMULATOR_NODE_NAME = "hexapole_simulator"
"""The simulator node's name: in lock-step the coil output waits for its applied-currents reader before it takes commands."""

CONTROL_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1000, durability=DurabilityPolicy.VOLATILE)
"""Loop topics: reliable, matches `ros2 topic pub` (reliable, volatile). The depth (5 s at 200 Hz) lets a
slow reader such as a recorder fall behind without losing samples; the loop's own readers never lag."""

LOOP_READER_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1, durability=DurabilityPolicy.VOLATILE)
"""In real time, the loop's own readers of the loop topics (controller: positions; coil output: commands;
simulator: applied currents): only the newest sample is kept, so a reader that fell behind answers the newest
data, never a backlog (issue 12). Compatible with CONTROL_QOS publishers, whose depth still serves a slow
recorder without loss. In lock-step there is no backlog by construction (the simulator waits for each answer)
and every message is handled (a burst of garbage is answered message by message): CONTROL_QOS."""


def loop_reader_qos(lockstep: bool) -> QoSProfile:
    """The QoS of the loop's own readers: CONTROL_QOS in lock-step, LOOP_READER_QOS (newest only) in real time."""
    return CONTROL_QOS if lockstep else LOOP_READER_QOS

LATCHED_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""State that a late joiner must see (the active setpoint, lock-step holds): reliable, the last samples kept for it."""

SENSOR_QOS = qos_profile_sensor_data
"""Images, subscriber side (best effort accepts reliable and best-effort publishers)."""


def declare_parameters(node: Node, defaults: dict[str, Any], descriptions: dict[str, str] | None = None,
                       ranges: dict[str, tuple] | None = None, read_only: Iterable[str] = ()) -> dict[str, Any]:
    """Declare parameters with defaults (tuples become arrays) and return their current values.

    ranges: {name: (lowest, highest)} as a FloatingPointRange (float defaults) or
    IntegerRange (int defaults, step 1), so `ros2 param describe` shows them and
    rcl refuses values outside; read_only: names that cannot change after start.
    """
    descriptions, ranges, read_only = descriptions or {}, ranges or {}, set(read_only)
    values = {}
    for name, default in defaults.items():
        value = list(default) if isinstance(default, tuple) else default
        descriptor = ParameterDescriptor(description=descriptions.get(name, ""), read_only=name in read_only)
        if name in ranges:
            low, high = ranges[name]
            if isinstance(default, bool) or not isinstance(default, (int, float)):
                raise TypeError(f"parameter {name}: a range needs a number default, got {default!r}")
            if isinstance(default, int):
                descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
            else:
                descriptor.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]
        node.declare_parameter(name, value, descriptor)
        got = node.get_parameter(name).value
        values[name] = tuple(got) if isinstance(default, tuple) else got
    return values


def time_to_msg(seconds: float) -> TimeMsg:
    """ROS time message for seconds (>= 0), rounded to the nanosecond."""
    return ns_to_msg(int(round(seconds * 1e9)))


def msg_to_ns(stamp: TimeMsg) -> int:
    """A stamp in integer nanoseconds (exact)."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_msg(nanoseconds: int) -> TimeMsg:
    return TimeMsg(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def msg_to_time(stamp: TimeMsg) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def stamp_key(stamp: TimeMsg) -> tuple[int, int]:
    """Exact identity of a stamp, for matching an answer to the frame it answers."""
    return (stamp.sec, stamp.nanosec)


def point_to_array(point) -> np.ndarray:
    return np.array([point.x, point.y, point.z], dtype=float)


def fill_xyz(target, values) -> None:
    """Write a 3-vector into a geometry_msgs Point or Vector3."""
    target.x, target.y, target.z = (float(v) for v in values)
