"""Issue 10: the visual servo over the whole field of view, through images, in lock-step.

The bead is sent from the origin to (20, 0, 0), (-20, 15, 5) and (45, -45, -8) um
and held 2.5 s at each (the controller shapes the moves at half the force
capacity's speed). The simulated camera's 128 px ROI follows the tracked bead
on the 2048 x 2048 px sensor (hexapole_tracker.roi_follower) and the tracker maps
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

from hexapole_experiments.experiment import shaped_speed_m_per_s
from hexapole_experiments.graph_session import Action, Plan, SessionOptions, run_plan
from hexapole_experiments.run_data import load_run
from hexapole_experiments.segments import steady_segments
from hexapole_sim.camera import BeadCamera
from hexapole_sim.graph import CONTROLLER
from hexapole_sim.loop_theory import defaults, expected_loop
from hexapole_tracker.z_calibration_run import calibrate_offline, stage_steps_m

pytestmark = pytest.mark.graph

HOLD_S = 2.5
TARGETS_UM = [(20.0, 0.0, 0.0), (-20.0, 15.0, 5.0), (45.0, -45.0, -8.0)]


@pytest.fixture(scope="module")
def full_range_z_model(tmp_path_factory):
    """A z model over +-9.4 um (the workspace's axial range), 6 frames per 200 nm step."""
    path = tmp_path_factory.mktemp("z_model_full") / "z_model.npz"
    calibrate_offline(BeadCamera(), stage_steps_m(9.4e-6), frames_per_step=6, positions=2, seed=5).save(path, {"source": "test_field_of_view.py"})
    return path


@pytest.mark.slow  # about 90 s: 2700 frames through images and a full-range z model
def test_the_bead_is_tracked_and_held_anywhere_in_the_field(tmp_path, full_range_z_model):
    speed = shaped_speed_m_per_s()  # the moves at half the force capacity's speed (about 40 um/s), as every experiment
    actions, at, previous = [Action(0.0, {"setpoint_max_speed_m_per_s": speed})], 0.3, np.zeros(3)
    for target in TARGETS_UM:
        target_m = np.array(target) * 1e-6
        actions.append(Action(at, setpoint_m=tuple(target_m)))
        at += np.linalg.norm(target_m - previous) / speed + 0.6 + HOLD_S
        previous = target_m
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
    at 4 um, inside the +-9 um workspace box, is refused and the bead stays held at the origin (every frame TRACKING)."""
    plan = Plan("beyond_the_z_model", 1.5, [Action(0.5, setpoint_m=(0.0, 0.0, z_m))])
    run = load_run(run_plan(plan, tmp_path / "run", SessionOptions(measurement="camera", z_model_file=str(z_model_file), seed=3)))
    assert np.all(run.status["reference_m"] == 0.0)
    assert np.all(run.positions["status"] == 0)
    log = (tmp_path / "run" / "logs" / "hexapole_controller.log").read_text()
    assert "outside the z model's range" in log
