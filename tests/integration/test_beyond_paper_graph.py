"""Lock-step graph with the beyond-the-paper controller (exact inverse, disturbance observer) at a far corner
of the workspace: sample by sample the same as the offline loop, the status carrying the new fields."""

from __future__ import annotations

import numpy as np
import pytest
from hexapole_msgs.msg import ControllerStatus

from hexapole_control import controller_parameters
from hexapole_common.parameters_file import node_parameters
from hexapole_common.ros_conventions import CONTROL_QOS, TOPIC_CONTROLLER_STATUS, point_to_array
from hexapole_sim import simulator_parameters
from hexapole_sim.closed_loop import run_offline_loop
from hexapole_bringup.graph import CONTROLLER, SIMULATOR, Graph

CORNER_M = (45e-6, -45e-6, 8e-6)


@pytest.mark.graph
def test_exact_inverse_with_observer_at_a_far_corner_equals_offline_loop(probe, params_file, lockstep_answers):
    ticks = 400
    path = params_file({
        SIMULATOR: {"seed": 4321, "max_ticks": ticks, "min_position_subscribers": 3, "initial_position_m": list(CORNER_M)},
        CONTROLLER: {"inverse_model": "exact", "disturbance_rejection": True, "initial_setpoint_m": list(CORNER_M)},
    })
    status = probe.collect(ControllerStatus, TOPIC_CONTROLLER_STATUS, CONTROL_QOS)
    graph_measured, graph_currents = lockstep_answers(path, ticks)

    plant = simulator_parameters.make_plant(node_parameters(path, SIMULATOR, simulator_parameters.DEFAULTS))
    ctrl = node_parameters(path, CONTROLLER, controller_parameters.DEFAULTS)
    record = run_offline_loop(plant, controller_parameters.make_servo(ctrl), ticks, current_limit_a=1.2, setpoint=np.array(CORNER_M))
    np.testing.assert_array_equal(graph_measured, record.measured_m[:, 0])
    np.testing.assert_array_equal(graph_currents, record.currents_a[:, 0])
    ticked = list(status)
    assert ticked and all(s.inverse_fallback == ControllerStatus.INVERSE_OK for s in ticked) and ticked[-1].inverse_fallbacks == 0
    observed = np.array([point_to_array(s.disturbance_force_n) for s in ticked])
    assert np.all(np.isfinite(observed)) and np.any(observed != 0)  # the observer is on and reported


@pytest.mark.graph
def test_switching_eq9_to_exact_live_removes_the_far_corner_offset(probe, params_file, tmp_path):
    """The whole-box raster's far-corner point through the lock-step graph: under eq. 9 the bead sits at the
    offset the uncancelled bias force predicts; after `inverse_model` is set to exact while running, at zero.
    Tolerance: 4 standard errors of a 10 s mean from the exact theory (about 2.6 nm per axis)."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    from hexapole_control.inverse_force_model import InverseForceModel
    from hexapole_control.inverse_model_error import steady_offset_m
    from hexapole_experiments.whole_box_raster import GAIN_N_PER_M, expected

    corner = (-50e-6, -50e-6, 9e-6)  # of the raster's points, the one with eq. 9's largest predicted offset (27 nm)
    hold, settle = 2000, 300
    path = params_file({
        SIMULATOR: {"seed": 77, "buoyancy": False, "min_position_subscribers": 2, "initial_position_m": list(corner)},
        CONTROLLER: {"inverse_model": "linearised", "initial_setpoint_m": list(corner)},
    })
    status = probe.collect(ControllerStatus, TOPIC_CONTROLLER_STATUS, CONTROL_QOS)
    client = probe.node.create_client(SetParameters, f"/{CONTROLLER}/set_parameters")
    with Graph(path, tmp_path / "logs"):
        probe.wait_for(lambda: len(status) >= settle + hold, 300, "a 10 s hold under eq. 9")
        assert client.wait_for_service(timeout_sec=10)
        value = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="exact")
        future = client.call_async(SetParameters.Request(parameters=[Parameter(name="inverse_model", value=value)]))
        probe.wait_for(future.done, 10, "set_parameters answer")
        assert future.result().results[0].successful
        switched = len(status)  # every status from here on was computed with the exact inverse
        probe.wait_for(lambda: len(status) >= switched + settle + hold, 300, "a 10 s hold under the exact inverse")
    deviation = np.array([-point_to_array(s.error_m) for s in list(status)])
    under_eq9 = deviation[settle:settle + hold].mean(axis=0)
    under_exact = deviation[switched + settle:switched + settle + hold].mean(axis=0)
    _, _, mean_se = expected(InverseForceModel(), hold)
    predicted = steady_offset_m(InverseForceModel(), np.array(corner), GAIN_N_PER_M)
    assert np.all(np.abs(predicted) > 4 * mean_se)  # every axis: the prediction is far from zero
    assert np.all(np.abs(under_eq9 - predicted) <= 4 * mean_se), (under_eq9, predicted, mean_se)
    assert np.sum((under_eq9 / mean_se) ** 2) > 3 + 10 * np.sqrt(6)  # and the measured offset is not zero
    assert np.all(np.abs(under_exact) <= 4 * mean_se), (under_exact, mean_se)
