"""Garbage on the graph's inputs while the lock-step loop runs: nothing dies, nothing unsafe is applied, all is counted.

The fake positions and commands disturb the loop (a 1e9 A command is clamped and
applied for a tick); the assertions are on what each input must cause, each
garbage command being matched to its own answer by its measurement_stamp.
"""

from __future__ import annotations

import re
import time

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import PointStamped
from hexapole_msgs.msg import BeadPosition, CoilCurrents, ControllerStatus

from hexapole_common.ros_conventions import (
    CONTROL_QOS, TOPIC_APPLIED, TOPIC_BEAD_POSITION, TOPIC_COMMAND, TOPIC_CONTROLLER_STATUS, TOPIC_SETPOINT,
    fill_xyz, msg_to_time, point_to_array, stamp_key,
)
from hexapole_bringup.graph import COIL_OUTPUT, SIMULATOR, Graph

LIMIT_A = 1.2  # the coil output node's default current_limit_a
FRAME = "hexapole_measurement"
BURST = 100  # messages per burst
BURST_PERIOD_S = 0.0005  # 2 kHz: ten times the 200 Hz loop rate (pacing of the burst, not a wait)
NAN, INF = float("nan"), float("inf")
REFUSED = re.compile(r"command refused \((\d+) so far\)")


def wait_matched(probe, publisher, count: int) -> None:
    probe.wait_for(lambda: publisher.get_subscription_count() >= count, 30, f"{count} subscribers on {publisher.topic_name}")


def test_garbage_is_refused_counted_and_never_applied(probe, params_file, tmp_path):
    # command_timeout_s 1 s: the probe stamps its commands with the newest frame it has seen, which in lock-step
    # may trail the loop by many ticks; the stale cases below are 10 s off. tracking_lost_timeout_s 0: the one LOST
    # position sent below puts the output in its safe state at once (the graph's default holds the last command 3 frames)
    path = params_file({SIMULATOR: {"seed": 17, "min_position_subscribers": 3, "min_applied_subscribers": 2},
                        COIL_OUTPUT: {"command_timeout_s": 1.0, "tracking_lost_timeout_s": 0.0}})
    positions = probe.collect(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
    applied = probe.collect(CoilCurrents, TOPIC_APPLIED, CONTROL_QOS)
    status = probe.collect(ControllerStatus, TOPIC_CONTROLLER_STATUS, CONTROL_QOS)
    setpoint_pub = probe.node.create_publisher(PointStamped, TOPIC_SETPOINT, CONTROL_QOS)
    command_pub = probe.node.create_publisher(CoilCurrents, TOPIC_COMMAND, CONTROL_QOS)
    position_pub = probe.node.create_publisher(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)

    def setpoint(point, frame_id=FRAME):
        msg = PointStamped()
        msg.header.frame_id = frame_id
        fill_xyz(msg.point, point)
        setpoint_pub.publish(msg)

    sent_commands: dict[tuple[int, int], list[float]] = {}

    def command(currents, age_s=0.0):
        msg = CoilCurrents()
        msg.header.frame_id = "garbage"
        # stamped at the loop's time (the newest frame, lock-step clock) minus age_s: fresh unless age_s says otherwise
        msg.header.stamp = TimeMsg(**dict(zip(("sec", "nanosec"), divmod(int((msg_to_time(positions[-1].header.stamp) - age_s) * 1e9), 10**9))))
        msg.measurement_stamp = TimeMsg(sec=1_000_000 + len(sent_commands))  # no simulated frame has this stamp
        msg.currents_a = [float(c) for c in currents]
        sent_commands[stamp_key(msg.measurement_stamp)] = list(currents)
        command_pub.publish(msg)

    def position(point, status=BeadPosition.STATUS_TRACKING, frame_id=FRAME):
        msg = BeadPosition()
        msg.header.frame_id, msg.status = frame_id, status
        fill_xyz(msg.position, point)
        position_pub.publish(msg)

    with Graph(path, tmp_path / "logs") as graph:
        probe.wait_for(lambda: len(status) >= 50, 120, "the loop running")
        assert status[-1].rejected_setpoints == 0 and status[-1].rejected_measurements == 0
        wait_matched(probe, setpoint_pub, 1)  # the controller
        wait_matched(probe, command_pub, 1)  # the output node
        wait_matched(probe, position_pub, 3)  # the controller, the output node and this probe

        # setpoints: non-finite, huge, wrong frame, then a burst mixing tiny valid ones and NaN, then the origin
        bad_setpoints = [[NAN, 0, 0], [0, INF, 0], [0, 0, -INF], [1e300, 0, 0], [0, 0, 1e300]]
        for point in bad_setpoints:
            setpoint(point)
        for frame_id in ("map", "world"):
            setpoint([0.0, 0.0, 0.0], frame_id)
        for i in range(BURST):
            setpoint([NAN, 0, 0] if i % 2 else [1e-9 * i, 0, 0])
            time.sleep(BURST_PERIOD_S)
        setpoint([0.0, 0.0, 0.0])
        refused_setpoints = len(bad_setpoints) + 2 + BURST // 2

        # commands: non-finite, far beyond the limit, then a burst of both
        for currents in ([NAN, 0, 0, 0, 0, 0], [NAN] * 6, [INF, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, -INF], [1e9] * 6, [1e9, -1e9] * 3):
            command(currents)
        for i in range(BURST):
            command([NAN] * 6 if i % 2 else [-1e9, 1e9, 0.0, 1e300, -1e300, 0.5])
            time.sleep(BURST_PERIOD_S)
        non_finite = [key for key, c in sent_commands.items() if not np.all(np.isfinite(c))]
        command([0.1] * 6, age_s=10.0)  # finite and within the limit, but 10 s old: stale
        command([0.1] * 6, age_s=-10.0)  # from 10 s in the future: not the loop's clock
        stale = list(sent_commands)[-2:]

        # measurements: lost, out of range, NaN, infinite, wrong frame
        position([0.0, 0.0, 0.0], BeadPosition.STATUS_LOST)
        position([0.0, 0.0, 0.0], BeadPosition.STATUS_OUT_OF_RANGE)
        position([NAN, 0.0, 0.0])
        position([0.0, INF, 0.0])
        position([0.0, 0.0, 0.0], frame_id="map")
        refused_measurements = 5

        probe.wait_for(lambda: status[-1].rejected_setpoints == refused_setpoints and status[-1].rejected_measurements == refused_measurements
                       and np.all(point_to_array(status[-1].setpoint_m) == 0.0), 60, "the controller's refusals counted")
        answered = lambda: {stamp_key(m.measurement_stamp) for m in applied if m.header.frame_id == "garbage"}
        probe.wait_for(lambda: set(sent_commands) <= answered(), 60, "an answer to every garbage command")
        probe.wait_for(lambda: any("tracking: bead position status 1" in m.reason for m in applied), 30, "the safe state on LOST")
        ticks = len(positions)
        probe.wait_for(lambda: len(positions) >= ticks + 50 and not applied[-1].safe_state, 60, "the loop running on")
        assert all(graph.running().values()), graph.running()

    assert max(s.rejected_setpoints for s in status) == refused_setpoints
    assert max(s.rejected_measurements for s in status) == refused_measurements
    answers = {stamp_key(m.measurement_stamp): m for m in applied if m.header.frame_id == "garbage"}
    counts = []
    for key, currents in sent_commands.items():
        answer = answers[key]
        if key in non_finite or key in stale:
            match = REFUSED.match(answer.reason)
            assert match, answer.reason
            assert ("stale" in answer.reason) is (key in stale), answer.reason
            counts.append(int(match.group(1)))
        else:  # finite but beyond the limit: applied clamped, sign kept
            assert answer.clamped and "clamped" in answer.reason, answer.reason
            np.testing.assert_array_equal(answer.currents_a, np.clip(currents, -LIMIT_A, LIMIT_A))
    assert counts == list(range(1, len(non_finite) + len(stale) + 1))  # every refusal counted once, in order, none other
    currents = np.array([list(m.currents_a) for m in applied])
    assert np.all(np.isfinite(currents)) and np.abs(currents).max() <= LIMIT_A  # exact: clamping is np.clip
