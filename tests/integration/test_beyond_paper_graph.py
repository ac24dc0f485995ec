"""Lock-step graph with the beyond-the-paper controller (exact inverse, disturbance observer) at a far corner
of the workspace: sample by sample the same as the offline loop, the status carrying the new fields."""

from __future__ import annotations

import numpy as np
import pytest
from hexapole_msgs.msg import BeadPosition, CoilCurrents, ControllerStatus

from hexapole_control import controller_parameters
from hexapole_control.parameters_file import node_parameters
from hexapole_control.ros_conventions import CONTROL_QOS, TOPIC_APPLIED, TOPIC_BEAD_POSITION, TOPIC_CONTROLLER_STATUS, point_to_array, stamp_key
from hexapole_sim import simulator_parameters
from hexapole_sim.closed_loop import run_offline_loop
from hexapole_sim.graph import CONTROLLER, SIMULATOR, Graph

CORNER_M = (45e-6, -45e-6, 8e-6)


@pytest.mark.graph
def test_exact_inverse_with_observer_at_a_far_corner_equals_offline_loop(probe, params_file, tmp_path):
    ticks = 400
    path = params_file({
        SIMULATOR: {"seed": 4321, "max_ticks": ticks, "min_position_subscribers": 3, "initial_position_m": list(CORNER_M)},
        CONTROLLER: {"inverse_model": "exact", "disturbance_rejection": True, "initial_setpoint_m": list(CORNER_M)},
    })
    applied = probe.collect(CoilCurrents, TOPIC_APPLIED, CONTROL_QOS)
    status = probe.collect(ControllerStatus, TOPIC_CONTROLLER_STATUS, CONTROL_QOS)
    with Graph(path, tmp_path / "logs"):
        probe.wait_for(lambda: probe.matched_publishers(TOPIC_APPLIED) >= 1, 60, "the output node's applied currents")
        positions = probe.collect(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
        probe.wait_for(lambda: len(positions) >= ticks, 120, f"{ticks} bead positions")
        last = stamp_key(positions[ticks - 1].header.stamp)
        probe.wait_for(lambda: any(stamp_key(m.measurement_stamp) == last for m in list(applied)), 30, "the answer to the last frame")
    graph_measured = np.array([point_to_array(m.position) for m in positions[:ticks]])
    answers = {stamp_key(m.measurement_stamp): list(m.currents_a) for m in applied}
    graph_currents = np.array([answers[stamp_key(m.header.stamp)] for m in positions[:ticks]])

    plant = simulator_parameters.make_plant(node_parameters(path, SIMULATOR, simulator_parameters.DEFAULTS))
    ctrl = node_parameters(path, CONTROLLER, controller_parameters.DEFAULTS)
    record = run_offline_loop(plant, controller_parameters.make_servo(ctrl), ticks, current_limit_a=1.2, setpoint=np.array(CORNER_M))
    np.testing.assert_array_equal(graph_measured, record.measured_m[:, 0])
    np.testing.assert_array_equal(graph_currents, record.currents_a[:, 0])
    ticked = list(status)
    assert ticked and all(s.inverse_fallback == ControllerStatus.INVERSE_OK for s in ticked) and ticked[-1].inverse_fallbacks == 0
    observed = np.array([point_to_array(s.disturbance_force_n) for s in ticked])
    assert np.all(np.isfinite(observed)) and np.any(observed != 0)  # the observer is on and reported
