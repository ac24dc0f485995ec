"""The lock-step graph: the delay-aware law reads the coil output's applied currents through a lost-bead safe state."""

from __future__ import annotations

import numpy as np
import pytest

from hexapole_control import controller_parameters
from hexapole_common.parameters_file import node_parameters
from hexapole_sim import simulator_parameters
from hexapole_sim.closed_loop import run_offline_loop
from hexapole_sim.output_faults import OutputFaults
from hexapole_bringup.graph import COIL_OUTPUT, CONTROLLER, SIMULATOR

TICKS, LOST_FROM, LOST_COUNT = 400, 200, 8  # fewer than max_delay_steps (10) ticks without a frame: not a clock jump
ANSWER_TIMEOUT_S = 2.0  # lock-step waits this long for each answer (the default): at load 10-40 on 2 cores a node now and then stalls beyond 0.2 s
HELD_FRAMES = 3  # tracking_lost_timeout_s 0.0125 s: lost frames at 0, 5 and 10 ms are held, the one at 15 ms is the safe state


@pytest.mark.graph
def test_the_controller_counts_the_safe_state_the_output_applied(params_file, lockstep_answers):
    """The simulator publishes 8 frames LOST: the controller sends nothing, the output holds 3 frames and then applies
    zero current. The graph's currents equal, tick for tick, the offline loop whose law reads the applied currents, and
    differ from the one whose law assumes its last command held on (at the first command after the episode)."""
    path = params_file({SIMULATOR: {"seed": 23, "max_ticks": TICKS, "min_position_subscribers": 3,
                                    "lost_frames_start_tick": LOST_FROM, "lost_frames_count": LOST_COUNT,
                                    "answer_timeout_s": ANSWER_TIMEOUT_S},
                        CONTROLLER: {"delay_model": "measured"}, COIL_OUTPUT: {"tracking_lost_timeout_s": 0.0125}})
    measured, currents = lockstep_answers(path, TICKS)

    p_sim = node_parameters(path, SIMULATOR, simulator_parameters.DEFAULTS)
    p_ctrl = node_parameters(path, CONTROLLER, controller_parameters.DEFAULTS)
    assert p_ctrl["law_history"] == "applied"  # the default

    def offline(law_history: str):
        faults = OutputFaults(lost_ticks=range(LOST_FROM, LOST_FROM + LOST_COUNT), lost_hold_frames=HELD_FRAMES)
        servo = controller_parameters.make_servo({**p_ctrl, "law_history": law_history})
        return run_offline_loop(simulator_parameters.make_plant(p_sim), servo, TICKS, 1.2, output_faults=faults)

    applied, commanded = offline("applied"), offline("commanded")
    np.testing.assert_array_equal(measured, applied.measured_m[:, 0])
    np.testing.assert_array_equal(currents, applied.currents_a[:, 0])  # the lost frames' held and zero answers included
    assert np.all(currents[LOST_FROM + HELD_FRAMES:LOST_FROM + LOST_COUNT] == 0.0)
    recovery = LOST_FROM + LOST_COUNT
    assert np.array_equal(applied.currents_a[:recovery], commanded.currents_a[:recovery])
    assert not np.allclose(currents[recovery], commanded.currents_a[recovery, 0], rtol=1e-6, atol=0)
    assert np.abs(measured).max() < 0.5e-6  # trapped throughout: the 8 frames without control included
