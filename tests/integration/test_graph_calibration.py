"""The z calibration through the ROS graph (issue 3, item 3; paper Sec. III-B).

A short graph calibration (+-2 um, 400 nm steps, 20 frames after a 0.1 s
settle, lock-step): simulator with the camera backend and the coverslip at
-bead_radius_m, tracker lateral-only, controller in 'lateral' mode. Its model,
loaded as the tracker node loads it, tracks freshly rendered frames of known
z, and is compared with the offline model of the same knots and frames.

Tolerances. The offline model's knots have the bead exactly at the stage
offset. In the graph the bead rests on the coverslip, its height above contact
exponential with mean k_B T / F (F = 0.5 pN pull-down + 0.045 pN buoyant
weight: 7.4 nm), and the knots are labelled with the stage offset, so the
graph model reads a bead at true z as z - 7.4 nm: that is the expected bias
BIAS. Spread: a single frame's z noise is about 1 nm here (Cramer-Rao 0.7-1.5
nm within +-2 um, docs/tracking.md); each graph knot averages 20 frames of a
bead whose exposure-averaged height spreads by about 5 nm (plant.py), so about
1.2 nm per knot, and the spline between 400 nm knots passes that on with a
gain up to about 1.5: about 2 nm rms (measured 2.3 nm; offline 0.9 nm). The 40
test frames sample 11 knots' errors, so their mean error has a standard error
of about 2 / sqrt(11) = 0.6 nm: the mean is allowed 3 nm (5 standard errors)
about BIAS, the rms about the mean 5 nm, any single frame 15 nm.
"""

from __future__ import annotations

import datetime
import json
import time
from pathlib import Path

import numpy as np
import pytest

from hexapole_control.bead import BeadProperties
from hexapole_control.servo import DEFAULT_PULL_DOWN_FORCE_N
from hexapole_sim.camera import BeadCamera
from hexapole_bringup.graph import graph_params_file
from hexapole_bringup.graph_calibration import calibrate_in_graph, summary
from hexapole_tracker.tracker import Tracker, TrackStatus
from hexapole_tracker.tracker_node import DEFAULTS, load_tracker
from hexapole_bringup.z_calibration_run import calibrate_offline, stage_steps_m, tracker_config_for
from hexapole_tracker.z_model import read_metadata


REPO = Path(__file__).resolve().parents[2]
HALF_RANGE_M, STEP_M, FRAMES, SETTLE_S = 2e-6, 400e-9, 20, 0.1
bead = BeadProperties()
REST_HEIGHT_M = bead.thermal_energy_j / (DEFAULT_PULL_DOWN_FORCE_N + bead.buoyant_weight_n)  # 7.4 nm
BIAS_M = -REST_HEIGHT_M


@pytest.fixture(scope="module")
def graph_model(tmp_path_factory):
    out = tmp_path_factory.mktemp("graph_calibration")
    path = out / "z_model_graph.npz"
    started = time.monotonic()
    model, meta = calibrate_in_graph(path, HALF_RANGE_M, STEP_M, FRAMES, SETTLE_S, "lockstep", graph_params_file(),
                                     out / "logs", seed=3, initial_settle_s=0.2, progress=False)
    wall = time.monotonic() - started
    print(f"\ngraph calibration: {wall:.1f} s wall (start-up included)\n{summary(meta)}")
    return path, model, meta


@pytest.fixture(scope="module")
def camera():
    return BeadCamera()


def test_saved_file_carries_the_metadata(graph_model):
    path, _, meta = graph_model
    saved = read_metadata(path)
    assert saved == json.loads(json.dumps(meta, default=str))
    assert saved["method"] == "graph" and saved["time_mode"] == "lockstep"
    assert saved["pixel_size_m"] == 100e-9 and saved["roi_px"] == [128, 128]
    assert saved["step_m"] == pytest.approx(STEP_M) and saved["range_m"] == pytest.approx([-HALF_RANGE_M, HALF_RANGE_M])
    assert saved["frames_per_step"] == FRAMES and saved["settle_s"] == SETTLE_S
    assert datetime.datetime.fromisoformat(saved["date"]).tzinfo is not None
    assert {"camera", "optics"} <= set(saved["image_model"]) and saved["image_model"]["camera"]["pixel_size_m"] == 100e-9
    assert saved["controller"]["mode"] == "lateral" and saved["coverslip_z_m"] == -bead.radius_m


def test_the_bead_stayed_on_the_coverslip_under_lateral_control(graph_model):
    stats = graph_model[2]["statistics"]
    assert stats["frames_used"] == FRAMES * stage_steps_m(HALF_RANGE_M, STEP_M).size and stats["frames_lost"] == 0
    assert all(40e-9 < s < 100e-9 for s in stats["lateral_std_m"])  # minimum-variance control: about 63 nm
    assert all(abs(m) < 60e-9 for m in stats["lateral_mean_m"])
    assert stats["z_frame_std_m"] < 15e-9  # wall motion (about 5 nm) plus tracking noise (about 1 nm)
    assert abs(stats["true_height_mean_m"] - REST_HEIGHT_M) < 3e-9  # exponential layer: standard error 0.5 nm over 220 ticks
    assert 4e-9 < stats["true_height_std_m"] < 12e-9


def test_graph_model_tracks_known_z_like_the_offline_one(graph_model, camera):
    path, model, _ = graph_model
    tracker = load_tracker(dict(DEFAULTS, z_model_file=str(path)))  # as the tracker node loads it
    stage = stage_steps_m(HALF_RANGE_M, STEP_M)
    assert np.allclose(tracker.z_model.z_m, stage, atol=1e-15) and np.array_equal(tracker.z_model.profiles_e, model.profiles_e)
    offline = Tracker(tracker_config_for(camera.config), calibrate_offline(camera, stage, frames_per_step=FRAMES, positions=4, seed=3))
    rng = np.random.default_rng(2013)
    errors = []
    for z in rng.uniform(-0.9 * HALF_RANGE_M, 0.9 * HALF_RANGE_M, 40):
        x, y = rng.uniform(-100e-9, 100e-9, 2)
        frame = camera.sample_frame(camera.expected_image_e([x, y, z]), rng)
        graph, reference = tracker.track(frame), offline.track(frame)
        assert graph.status is TrackStatus.TRACKING and reference.status is TrackStatus.TRACKING
        errors.append((graph.z_m - z, reference.z_m - z))
    graph_error, offline_error = np.array(errors).T
    difference = graph_error - offline_error
    nm = 1e9
    print(f"\nz error, graph model: mean {graph_error.mean() * nm:+.2f} nm (expected {BIAS_M * nm:+.2f}), rms about it "
          f"{graph_error.std() * nm:.2f} nm, max |e - bias| {np.abs(graph_error - BIAS_M).max() * nm:.2f} nm; offline: mean "
          f"{offline_error.mean() * nm:+.2f}, rms {offline_error.std() * nm:.2f} nm; graph - offline: mean "
          f"{difference.mean() * nm:+.2f}, rms about it {difference.std() * nm:.2f} nm")
    assert abs(offline_error.mean()) < 1.5e-9 and offline_error.std() < 3e-9  # the reference itself
    assert abs(graph_error.mean() - BIAS_M) < 3e-9
    assert graph_error.std() < 5e-9 and np.abs(graph_error - BIAS_M).max() < 15e-9
    assert abs(difference.mean() - BIAS_M) < 3e-9 and difference.std() < 5e-9  # the two models agree up to the rest height
