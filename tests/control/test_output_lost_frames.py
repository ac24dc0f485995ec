"""The coil output node's answer to frames the controller does not answer (LOST, OUT_OF_RANGE): the last command held
while the bead has been unusable for less than tracking_lost_timeout_s, then the safe state; every such frame answered
(its measurement_stamp), so lock-step goes on at once. The node is built in process and its callbacks called directly."""

from __future__ import annotations

import numpy as np
import pytest
from published_messages import keep_published


def frame(status, t_s: float):
    from hexapole_msgs.msg import BeadPosition

    msg = BeadPosition()
    msg.header.frame_id = "hexapole_measurement"
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(t_s), int(round((t_s % 1) * 1e9))
    msg.status = status
    return msg


@pytest.mark.parametrize("timeout_s, held", [(0.0, 0), (0.010, 3)])
def test_unusable_frames_are_answered_with_the_held_command_then_the_safe_state(timeout_s, held):
    rclpy = pytest.importorskip("rclpy")
    from hexapole_msgs.msg import BeadPosition, CoilCurrents

    from hexapole_control.coil_output_node import CoilOutputNode

    rclpy.init(args=["--ros-args", "-p", "command_timeout_s:=1000.0", "-p", f"tracking_lost_timeout_s:={timeout_s}"])
    node = CoilOutputNode()
    sent = []
    node.applied_pub.publish = keep_published(sent)
    clock = [1000.0]
    node._now = lambda: clock[0]  # the node's clock, stepped by the test: one frame each 4 ms
    try:
        command = CoilCurrents()
        command.header.stamp.sec = 1000  # the node's clock now: fresh, not stale
        command.currents_a = [0.3, -0.2, 0.1, 0.0, 5.0, -0.4]  # 5 A: clamped to the limit
        node._on_command(command)
        applied = list(sent[-1].currents_a)
        assert max(abs(c) for c in applied) <= 1.2
        answers = []
        for k in range(5):
            lost = frame(BeadPosition.STATUS_LOST, 50.0 + 0.005 * k)
            node._on_position(lost)
            clock[0] += 0.004
            answers.append(sent[-1])
            assert (sent[-1].measurement_stamp.sec, sent[-1].measurement_stamp.nanosec) == (lost.header.stamp.sec, lost.header.stamp.nanosec)
        safe = [a.safe_state for a in answers]
        assert safe == [False] * held + [True] * (5 - held)
        for a in answers[:held]:
            assert list(a.currents_a) == applied  # held: exactly the last applied command, within the limit
        for a in answers[held:]:
            assert np.all(np.array(a.currents_a) == 0.0) and "tracking" in a.reason
        assert node.held_frames == held and node.safety.counters.tracking_lost_trips == 1
        count = len(sent)
        node._on_position(frame(BeadPosition.STATUS_TRACKING, 50.03))  # a usable frame: the controller answers it, not this node
        assert len(sent) == count
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
