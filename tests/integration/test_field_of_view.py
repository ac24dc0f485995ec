"""Issue 10: the visual servo over the whole field of view, through images, in lock-step.

The bead is sent from the origin to (20, 0, 0), (-20, 15, 5) and (45, -45, -8) um
and held 2.5 s at each (the controller shapes the moves at half the force
capacity's speed). The simulated camera's 128 px ROI follows the tracked bead
on the 2048 x 2048 px sensor (hexapole_common.roi_follower) and the tracker maps
ROI pixels to the measurement frame through CameraInfo.roi. At every hold: every
frame TRACKING; the std per axis within 4 standard errors of the interval
between the exact theory without measurement noise and with the paper's
tracking resolution (as test_camera_loop_statistics.py); the measured positions
within 15 nm rms of the simulator's truth (the instantaneous truth at the
exposure centre, which differs from the exposure mean by sqrt(D t_s / 6) = 11 nm
rms per axis by itself, hence the comparison against the exposure mean estimated
from the truth at the centre and one tick either side).
"""

from __future__ import annotations

import numpy as np
import pytest

from hexapole_bringup.setpoint_publisher import SetpointRefused
from hexapole_bringup.graph_session import Action, Plan, SessionOptions, run_plan
from hexapole_experiments.run_data import load_run
from hexapole_experiments.segments import steady_segments
from hexapole_bringup.graph import CONTROLLER
from hexapole_sim.loop_theory import defaults, expected_loop
from hexapole_bringup.field_of_view_moves import FAR_TARGETS_UM, far_hold_actions, save_full_range_z_model

pytestmark = pytest.mark.graph

HOLD_S = 2.5
TARGETS_UM = FAR_TARGETS_UM


@pytest.fixture(scope="module")
def full_range_z_model(tmp_path_factory):
    """A z model over +-9.4 um (the workspace's axial range), 6 frames per 200 nm step, each at its own position and with
    the motion blur of a Brownian bead (as conftest.py's: the acceptance thresholds the calibration measures must have
    seen the loop's blurred frames)."""
    path = tmp_path_factory.mktemp("z_model_full") / "z_model.npz"
    return save_full_range_z_model(path, "test_field_of_view.py")


@pytest.mark.slow  # about 90 s: 2700 frames through images and a full-range z model
def test_the_bead_is_tracked_and_held_anywhere_in_the_field(tmp_path, full_range_z_model):
    actions, at = far_hold_actions(HOLD_S)  # the moves at half the force capacity's speed (about 40 um/s), as every experiment
    plan = Plan("field_of_view", at, actions, {CONTROLLER: {"mode": "minimum_variance"}})
    run = load_run(run_plan(plan, tmp_path / "run", SessionOptions(measurement="camera", z_model_file=str(full_range_z_model), seed=31)))
    lost = np.count_nonzero(run.positions["status"] != 0)
    print(f"\n{len(run.positions.time_s)} frames, {lost} not TRACKING")

    p_sim, p_ctrl = defaults()
    noiseless = expected_loop({**p_sim, "measurement_noise_m": (0.0, 0.0, 0.0)}, p_ctrl)
    resolution = expected_loop({**p_sim, "measurement_noise_m": (3e-9, 3e-9, 12e-9)}, p_ctrl)
    truth_t, truth = run.truth.time_s, run.truth["position_m"]
    measured_t, measured = run.positions.time_s, run.positions["position_m"]
    holds = {tuple(np.round(s.reference_m * 1e6, 3)): s for s in steady_segments(run, 0.5)}
    for target in TARGETS_UM:
        segment = holds[tuple(np.round(target, 3))]
        n = len(segment.time_s)
        assert n >= 0.7 * HOLD_S / 0.005
        held = (measured_t >= segment.time_s[0]) & (measured_t <= segment.time_s[-1])  # the hold after 0.5 s of settling
        assert np.all(run.positions["status"][held] == 0)  # every frame TRACKING
        std, se = segment.deviation_m.std(axis=0), resolution.std_standard_error_m(n)
        # truth at the exposure centre and one tick either side: the exposure mean (a 5 ms box) ~ (1/8, 3/4, 1/8)
        inside = (measured_t >= segment.time_s[0]) & (measured_t <= segment.time_s[-1])
        index = np.searchsorted(truth_t, measured_t[inside])
        ok = (index >= 1) & (index < len(truth_t) - 1)
        index = index[ok]
        assert np.allclose(truth_t[index], measured_t[inside][ok], atol=1e-6)
        exposure_mean = 0.125 * truth[index - 1] + 0.75 * truth[index] + 0.125 * truth[index + 1]
        rms = np.sqrt(np.mean((measured[inside][ok] - exposure_mean) ** 2, axis=0))
        print(f"\nhold at {target} um: {n} frames, std {std * 1e9} nm (theory {noiseless.measured_std_m * 1e9} .. "
              f"{resolution.measured_std_m * 1e9}, SE {se * 1e9:.2f} nm); rms vs truth {rms * 1e9} nm; "
              f"mean error {(segment.deviation_m.mean(axis=0)) * 1e9} nm")
        assert np.all(std > noiseless.measured_std_m - 4 * se) and np.all(std < resolution.measured_std_m + 4 * se)
        assert np.all(rms < 15e-9)


@pytest.mark.parametrize("z_m", [4e-6])
def test_a_setpoint_beyond_the_z_model_is_refused_through_images(tmp_path, z_model_file, z_m):
    """With the +-3 um z model of conftest.py the launcher limits the controller's z setpoints to +-2.7 um: a setpoint
    at 4 um, inside the +-9 um workspace box, is refused (the session stops on the controller's answer, which keeps the
    old setpoint) and the bead stays held at the origin (every frame TRACKING)."""
    plan = Plan("beyond_the_z_model", 1.5, [Action(0.5, setpoint_m=(0.0, 0.0, z_m))])
    with pytest.raises(SetpointRefused, match=r"keeps \[0.0, 0.0, 0.0\] m"):
        run_plan(plan, tmp_path / "run", SessionOptions(measurement="camera", z_model_file=str(z_model_file), seed=3))
    run = load_run(tmp_path / "run")
    assert len(run.status) >= 90  # the half second before the refused action
    assert np.all(run.status["reference_m"] == 0.0)
    assert np.all(run.positions["status"] == 0)
    log = (tmp_path / "run" / "logs" / "hexapole_controller.log").read_text()
    assert "outside the z model's range" in log


def test_a_bead_that_jumps_out_of_the_roi_is_searched_for_and_found(probe, params_file, tmp_path, z_model_file):
    """A piezo-stage step of 9 um along x moves the bead's image by 9 um between two frames, out of the 12.8 um ROI:
    the frame is LOST (never a wrong TRACKING position), the simulator's camera widens its ROI after 2 such frames
    (logged), the tracker finds the bead in the search frame and the ROI follows it again within a few frames (the
    output node's input timeout is 10 frames; for each LOST frame it applies its safe state at once). The controller then
    pulls the bead back to its setpoint at up to the force capacity's speed (about 80 um/s); the motion blur of that
    pull makes some frames LOST (the tracker's z match, not the ROI), and every frame published as TRACKING is
    where the bead is: within 300 nm of the true position plus the stage offset (the instantaneous truth differs
    from the exposure mean by up to v t_s / 4 = 100 nm at that speed)."""
    from geometry_msgs.msg import PointStamped
    from hexapole_msgs.msg import BeadPosition, CoilCurrents

    from hexapole_common.ros_conventions import (
        CONTROL_QOS, TOPIC_APPLIED, TOPIC_BEAD_POSITION, TOPIC_STAGE_COMMAND, TOPIC_STAGE_STATE, TOPIC_TRUE_POSITION, point_to_array, stamp_key,
    )
    from hexapole_bringup.graph import SIMULATOR, TRACKER, Graph

    path = params_file({SIMULATOR: {"seed": 8, "min_position_subscribers": 3, "min_applied_subscribers": 2},
                        TRACKER: {"z_model_file": str(z_model_file), "min_position_subscribers": 3}})
    positions = probe.collect(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
    applied = probe.collect(CoilCurrents, TOPIC_APPLIED, CONTROL_QOS)
    truth = probe.collect(PointStamped, TOPIC_TRUE_POSITION, CONTROL_QOS)
    stage_state = probe.collect(PointStamped, TOPIC_STAGE_STATE, CONTROL_QOS)
    stage = probe.node.create_publisher(PointStamped, TOPIC_STAGE_COMMAND, CONTROL_QOS)
    with Graph(path, tmp_path / "logs", with_tracker=True):
        probe.wait_for(lambda: len(positions) >= 100, 60, "100 tracked frames")
        mark = len(positions)
        command = PointStamped()
        command.header.frame_id, command.point.x = "hexapole_measurement", 9e-6
        stage.publish(command)
        probe.wait_for(lambda: len(positions) >= mark + 300, 60, "300 frames after the stage step")
    log = (tmp_path / "logs" / "hexapole_simulator.log").read_text()
    assert "searching a (384, 384) px ROI" in log and "bead found again" in log
    after = positions[mark:]
    status = np.array([m.status for m in after])
    offset_at = {stamp_key(m.header.stamp): point_to_array(m.point) for m in stage_state}
    true_at = {stamp_key(m.header.stamp): point_to_array(m.point) for m in truth}
    first_lost = int(np.argmax(status != BeadPosition.STATUS_TRACKING))
    found = first_lost + int(np.argmax(status[first_lost:] == BeadPosition.STATUS_TRACKING))
    offsets = np.array([offset_at[stamp_key(m.header.stamp)][0] for m in after])
    print(f"\nafter the stage step: frames {first_lost} .. {found - 1} LOST, then tracked; "
          f"{np.count_nonzero(status[found:] != BeadPosition.STATUS_TRACKING)} more LOST during the pull back")
    assert offsets[first_lost] == 9e-6 and np.all(offsets[:first_lost] == 0.0)  # LOST from the first frame after the step
    assert 1 <= found - first_lost <= 4  # the search found it within a few frames (the safe-state timeout is 10)
    checked = 0
    for m, s in zip(after, status):
        key = stamp_key(m.header.stamp)
        if s == BeadPosition.STATUS_TRACKING and key in true_at and key in offset_at:
            assert np.all(np.abs(point_to_array(m.position) - true_at[key] - offset_at[key]) < 300e-9)
            checked += 1
    # Not vacuous: the pull-back's blurred, LOST frames vary from run to run (31 and 115 of these 300 seen), as the step
    # lands at whatever tick the wall clock gives, so at least a third of the frames must have been checked.
    assert checked >= 100, (checked, np.count_nonzero(status == BeadPosition.STATUS_TRACKING))
    # The output node answers each LOST frame with its safe state at once (zero current for that frame); the
    # trap survives: after the pull the bead is held at the setpoint again, every frame TRACKING.
    tail = np.array([point_to_array(m.position) for m in after[-100:]])
    assert np.all(status[-100:] == BeadPosition.STATUS_TRACKING) and np.all(np.abs(tail.mean(axis=0)) < 200e-9)
    print(f"{sum(m.safe_state for m in applied[mark:])} applied currents in the safe state")
