"""Lock-step sessions act at exact ticks (the hold protocol), and a session that dies cannot stall the loop."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import numpy as np
import pytest
from hexapole_msgs.msg import ControllerStatus
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from hexapole_common.lockstep_actions import LockstepActions
from hexapole_bringup.parameter_client import set_parameter
from hexapole_common.ros_conventions import CONTROL_QOS, TOPIC_CONTROLLER_STATUS, msg_to_time, point_to_array
from hexapole_bringup.setpoint_publisher import SetpointPublisher
from hexapole_bringup.graph import CONTROLLER, SIMULATOR, Graph

pytestmark = pytest.mark.graph

TS = 0.005
START_S = 1.0  # the simulator's start_time_s default


def _status_at(status: list, t_s: float) -> ControllerStatus:
    matches = [s for s in list(status) if abs(msg_to_time(s.header.stamp) - t_s) < 1e-7]
    assert len(matches) == 1, f"{len(matches)} controller status messages stamped {t_s:.3f} s"
    return matches[0]


def test_actions_land_at_their_planned_tick(probe, params_file, tmp_path):
    path = params_file({SIMULATOR: {"seed": 5, "min_position_subscribers": 2, "lockstep_sessions": 1, "max_ticks": 400}})
    status = probe.collect(ControllerStatus, TOPIC_CONTROLLER_STATUS, CONTROL_QOS)
    holds = LockstepActions(probe.node, "test_session")
    sender = SetpointPublisher(probe.node)
    param_node = Node("test_session_parameters")  # spun by the parameter client itself
    first, second = START_S + 0.5, START_S + 1.0
    try:
        with Graph(path, tmp_path / "logs"):
            assert sender.wait_for_controller(60)
            probe.wait_for(lambda: probe.matched_publishers(TOPIC_CONTROLLER_STATUS) >= 1, 60, "the controller's status")
            holds.hold(first)  # the simulator starts only on this first hold (lockstep_sessions): no status is missed
            assert holds.wait_until(first, 60) == pytest.approx(first, abs=1e-9)  # held there, not beyond
            ok, reason, _ = set_parameter(param_node, CONTROLLER, "mode", "proportional")
            assert ok, reason
            sender.wait_for_ack(sender.send((1e-6, 0.0, 0.0), first), (1e-6, 0.0, 0.0), 10)
            holds.hold(second)
            assert holds.wait_until(second, 60) == pytest.approx(second, abs=1e-9)
            sender.wait_for_ack(sender.send((2e-6, 0.0, 0.0), second), (2e-6, 0.0, 0.0), 10)
            holds.done()
            probe.wait_for(lambda: len(status) >= 350, 60, f"the loop running on ({len(status)} status messages so far)")
    finally:
        param_node.destroy_node()
    before, at = _status_at(status, first - TS), _status_at(status, first)
    assert before.mode == "minimum_variance" and at.mode == "proportional"
    assert point_to_array(before.setpoint_m)[0] == 0.0 and point_to_array(at.setpoint_m)[0] == 1e-6
    assert point_to_array(_status_at(status, second - TS).setpoint_m)[0] == 1e-6
    assert point_to_array(_status_at(status, second).setpoint_m)[0] == 2e-6


SESSION = """
import sys, threading, rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from hexapole_common.lockstep_actions import LockstepActions
rclpy.init()
node = Node("doomed_session")
holds = LockstepActions(node)
executor = SingleThreadedExecutor(); executor.add_node(node)
threading.Thread(target=executor.spin, daemon=True).start()
holds.hold(float(sys.argv[1]))
holds.wait_until(float(sys.argv[1]), 120)
print("held", flush=True)
threading.Event().wait()
"""


def test_a_session_that_dies_while_holding_costs_one_missed_action(probe, params_file, tmp_path):
    hold_timeout_s = 2.0
    path = params_file({SIMULATOR: {"seed": 6, "min_position_subscribers": 2, "lockstep_sessions": 1, "hold_timeout_s": hold_timeout_s}})
    clock = probe.collect(Clock, "/clock", CONTROL_QOS)
    held_at = START_S + 0.25
    session = subprocess.Popen([sys.executable, "-c", SESSION, str(held_at)], stdout=subprocess.PIPE, text=True, start_new_session=True)
    graph = Graph(path, tmp_path / "logs")
    graph.start()
    try:
        assert session.stdout.readline().strip() == "held"  # the simulator waits at held_at for the session
        os.killpg(session.pid, signal.SIGKILL)  # the session dies holding the loop
        probe.wait_for(lambda: any(msg_to_time(c.clock) > held_at + 0.5 for c in list(clock)), 60, "the loop going on without the session")
    finally:
        if session.poll() is None:
            os.killpg(session.pid, signal.SIGKILL)
        session.wait(timeout=10)
        codes = graph.stop()
    log = (tmp_path / "logs" / f"{SIMULATOR}.log").read_text()
    assert f"session '/doomed_session' held t = {held_at:.3f} s for {hold_timeout_s} s without moving on: hold dropped, 1 missed actions so far" in log, log
    assert codes[SIMULATOR] == 0 and all(c is not None for c in codes.values()), codes  # no node left running
    times = np.array([msg_to_time(c.clock) for c in clock])
    assert np.all(np.diff(times) >= 0)
