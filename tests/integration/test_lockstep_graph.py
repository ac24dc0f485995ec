"""The node graph in lock-step: same trajectory as the offline loop, trapping, moving, safety."""

from __future__ import annotations


import numpy as np
import pytest
from geometry_msgs.msg import PointStamped
from hexapole_msgs.msg import BeadPosition, CoilCurrents, ControllerStatus

from hexapole_control import controller_parameters
from hexapole_common.parameters_file import node_parameters
from hexapole_common.ros_conventions import (
    CONTROL_QOS, TOPIC_APPLIED, TOPIC_BEAD_POSITION, TOPIC_CONTROLLER_STATUS, TOPIC_TRUE_POSITION, msg_to_time, point_to_array,
)
from hexapole_bringup.setpoint_publisher import SetpointPublisher
from hexapole_sim import simulator_parameters
from hexapole_sim.closed_loop import run_offline_loop
from hexapole_bringup.graph import CONTROLLER, SIMULATOR, Graph

TS = 0.005


@pytest.mark.parametrize("executor", ["events", "single"])
def test_lockstep_graph_equals_offline_loop(params_file, lockstep_answers, executor):
    """Message for message, with either executor (node_runner.EXECUTORS): the executor changes when a callback runs,
    never what the loop computes."""
    ticks = 400
    path = params_file({SIMULATOR: {"seed": 1234, "max_ticks": ticks, "min_position_subscribers": 3}})
    graph_measured, graph_currents = lockstep_answers(path, ticks, executor)

    plant = simulator_parameters.make_plant(node_parameters(path, SIMULATOR, simulator_parameters.DEFAULTS))
    ctrl = node_parameters(path, CONTROLLER, controller_parameters.DEFAULTS)
    record = run_offline_loop(plant, controller_parameters.make_servo(ctrl), ticks, current_limit_a=1.2)
    np.testing.assert_array_equal(graph_measured, record.measured_m[:, 0])
    np.testing.assert_array_equal(graph_currents, record.currents_a[:, 0])


def test_graph_traps_moves_and_fails_safe(probe, params_file, tmp_path):
    path = params_file({SIMULATOR: {"seed": 7, "min_position_subscribers": 3, "min_applied_subscribers": 2}})
    positions = probe.collect(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
    truth = probe.collect(PointStamped, TOPIC_TRUE_POSITION, CONTROL_QOS)
    applied = probe.collect(CoilCurrents, TOPIC_APPLIED, CONTROL_QOS)
    status = probe.collect(ControllerStatus, TOPIC_CONTROLLER_STATUS, CONTROL_QOS)
    sender = SetpointPublisher(probe.node)
    target = np.array([2e-6, -1e-6, 1e-6])
    sigma = 63e-9  # the minimum-variance spread per axis (exact theory 62-66 nm)
    graph = Graph(path, tmp_path / "logs")
    graph.start()
    try:
        probe.wait_for(lambda: len(positions) >= 400, 120, "400 frames trapped at the origin")
        trapped = np.array([point_to_array(m.position) for m in positions[100:400]])
        assert np.all(np.abs(trapped[:, :2].mean(axis=0)) < 3 * sigma)  # lateral: at the origin
        assert -26e-9 - 3 * sigma < trapped[:, 2].mean() < -26e-9 + 3 * sigma  # axial: buoyancy offset
        assert sender.wait_for_controller(10)
        sender.send(target)
        probe.wait_for(lambda: any(np.allclose(point_to_array(s.setpoint_m), target) for s in status[-50:]), 30, "the setpoint taken")
        start = next(i for i, s in enumerate(status) if np.allclose(point_to_array(s.setpoint_m), target))
        probe.wait_for(lambda: len(status) >= start + 500, 120, "500 ticks after the setpoint")
        # The move is force-limited: 2.6 um at the 2.1 pN capacity takes ~40 ms; MV then settles in 3 ticks.
        after = np.array([point_to_array(s.setpoint_m) - point_to_array(s.error_m) for s in status[start + 100: start + 500]])
        offset = np.array([0, 0, -26e-9])
        assert np.all(np.abs(after.mean(axis=0) - target - offset) < 3 * sigma)
        assert np.all(np.abs(after - target).max(axis=0) < 6 * sigma)  # every sample within the Brownian spread
        settled_at = next(i for i, s in enumerate(status[start:]) if np.linalg.norm(point_to_array(s.error_m)) < 3 * sigma * np.sqrt(3))
        assert settled_at * TS < 0.1

        # kill the controller: the output node must reach its safe state within its timeout (simulated time)
        graph.kill(CONTROLLER)
        probe.wait_for(lambda: any(m.safe_state for m in applied[-20:]), 60, "the safe state")
        first_safe = next(i for i, m in enumerate(applied) if m.safe_state and i > 0 and not applied[i - 1].safe_state)
        safe = applied[first_safe]
        last_command_time = msg_to_time(applied[first_safe - 1].header.stamp)  # the controller's last answered command
        assert "watchdog" in safe.reason
        assert msg_to_time(safe.header.stamp) - last_command_time <= 0.05 + 2 * TS
        assert all(c == 0.0 for c in safe.currents_a)
    finally:
        graph.stop()
    currents = np.array([list(m.currents_a) for m in applied])
    assert np.all(np.isfinite(currents)) and np.abs(currents).max() <= 1.2
    assert len(truth) > 0


def test_bad_setpoints_and_parameters_are_refused(probe, params_file, tmp_path):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    path = params_file({SIMULATOR: {"seed": 3, "min_position_subscribers": 3}})
    positions = probe.collect(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
    status = probe.collect(ControllerStatus, TOPIC_CONTROLLER_STATUS, CONTROL_QOS)
    sender = SetpointPublisher(probe.node)
    client = probe.node.create_client(SetParameters, f"/{CONTROLLER}/set_parameters")
    with Graph(path, tmp_path / "logs"):
        probe.wait_for(lambda: len(positions) >= 50, 120, "the loop running")
        assert sender.wait_for_controller(10)
        good = np.array([1e-6, 0.0, 0.0])
        sender.send(good)
        probe.wait_for(lambda: status and np.allclose(point_to_array(status[-1].setpoint_m), good), 30, "good setpoint")
        for bad in ([np.nan, 0, 0], [np.inf, 0, 0], [60e-6, 0, 0], [0, 0, -10e-6]):
            sender.send(bad)
        wrong_frame = SetpointPublisher(probe.node, frame_id="map")
        wrong_frame.send([0.0, 0.0, 0.0])
        probe.wait_for(lambda: status and status[-1].rejected_setpoints == 5, 30, "5 rejected setpoints")
        assert np.allclose(point_to_array(status[-1].setpoint_m), good)

        assert client.wait_for_service(timeout_sec=10)

        def set_double(name, value):
            param = Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value))
            future = client.call_async(SetParameters.Request(parameters=[param]))
            probe.wait_for(future.done, 10, "set_parameters answer")
            return future.result().results[0]

        negative = set_double("proportional_gain_n_per_m", -1e-6)
        assert not negative.successful and "out of range Min: 0.0" in negative.reason  # the descriptor's FloatingPointRange
        unstable = set_double("minimum_variance_gain_n_per_m", 5e-6)
        assert not unstable.successful and "stability bound" in unstable.reason
        fine = set_double("minimum_variance_gain_n_per_m", 1.5e-6)
        assert fine.successful
