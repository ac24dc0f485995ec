"""The lock-step graph with late frames (the simulator's late_frame_probabilities) under the delay-aware law."""

from __future__ import annotations

import numpy as np
import pytest
from hexapole_msgs.msg import BeadPosition, CoilCurrents

from hexapole_control import controller_parameters
from hexapole_common.parameters_file import node_parameters
from hexapole_common.ros_conventions import CONTROL_QOS, TOPIC_APPLIED, TOPIC_BEAD_POSITION, point_to_array
from hexapole_sim import simulator_parameters
from hexapole_sim.closed_loop import run_offline_loop
from hexapole_bringup.graph import CONTROLLER, SIMULATOR, Graph
from hexapole_sim.loop_theory import expected_random_delay_loop

TICKS, WARMUP = 2400, 200
LATE = (0.08, 0.02)  # one tick late with 0.08, two with 0.02: delays 2, 3, 4 with 0.9, 0.08, 0.02
ANSWER_TIMEOUT_S = 2.0  # lock-step waits this long for each answer (the default): at load 10-40 on 2 cores a node now and then stalls beyond 0.2 s


@pytest.mark.slow
def test_late_frames_graph_equals_offline_loop_and_its_theory(probe, params_file, tmp_path):
    path = params_file({SIMULATOR: {"seed": 21, "max_ticks": TICKS, "min_position_subscribers": 3, "late_frame_probabilities": list(LATE),
                                    "answer_timeout_s": ANSWER_TIMEOUT_S},
                        CONTROLLER: {"delay_model": "measured"}})
    applied = probe.collect(CoilCurrents, TOPIC_APPLIED, CONTROL_QOS)
    with Graph(path, tmp_path / "logs"):
        probe.wait_for(lambda: probe.matched_publishers(TOPIC_APPLIED) >= 1, 60, "the output node's applied currents")
        positions = probe.collect(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
        answers = lambda: [m for m in list(applied) if m.measurement_stamp.sec or m.measurement_stamp.nanosec]  # noqa: E731
        probe.wait_for(lambda: len(answers()) >= TICKS, 300, f"{TICKS} answered frames")
    measured = np.array([point_to_array(m.position) for m in positions[:TICKS]])
    currents = np.array([list(m.currents_a) for m in answers()[:TICKS]])

    p_sim = node_parameters(path, SIMULATOR, simulator_parameters.DEFAULTS)
    p_ctrl = node_parameters(path, CONTROLLER, controller_parameters.DEFAULTS)
    record = run_offline_loop(simulator_parameters.make_plant(p_sim), controller_parameters.make_servo(p_ctrl), TICKS,
                              current_limit_a=1.2, late_frames=simulator_parameters.make_late_frames(p_sim))
    np.testing.assert_array_equal(measured, record.measured_m[:, 0])  # the same frames, late ones included, tick for tick
    np.testing.assert_array_equal(currents, record.currents_a[:, 0])  # and the same answers: the delays measured from the stamps

    expected = expected_random_delay_loop(p_sim, p_ctrl, {2: 1 - sum(LATE), 3: LATE[0], 4: LATE[1]})
    se = expected.std_standard_error_m(TICKS - WARMUP)
    std = measured[WARMUP:].std(axis=0)
    assert np.all(np.abs(std - expected.measured_std_m) < 4 * se), (std, expected.measured_std_m, se)
    assert np.abs(measured).max() < 0.5e-6  # trapped: never beyond 8 std of the origin
